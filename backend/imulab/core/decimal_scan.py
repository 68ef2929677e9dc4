"""The exponent part of a decimal number in ASCII bytes, for the compiled readers.

One owner for the grammar ``[eE][+-]?digit+`` that the capture CSV reader
(:mod:`imulab.core.fastcsv`) and the calibration bodies' JSON reader
(:mod:`imulab.core.fastjson`) both scan. Each reader keeps its own fast paths
and its own fallback to ``float()``; only the scan is shared.

Numba's on-disk cache does not see a change here from its callers' files:
after editing this module, delete ``backend/imulab/core/__pycache__/*.nbi``
(``make setup`` re-warms them).
"""

from __future__ import annotations

import numba

#: An exponent is read up to this magnitude and then held there: a number with
#: |exponent| that large is outside every fast path, so ``float()`` reads it.
EXP_LIMIT = 100000


@numba.njit(cache=True, nogil=True, inline="always")
def exponent(buf, i, n):  # pragma: no cover - compiled
    """Scan an optional exponent at ``buf[i]`` (uint8 bytes, ``n`` of them).

    Returns
    -------
    (offset, value, ok)
        ``offset`` after the exponent; ``value`` its signed value (held at
        +-:data:`EXP_LIMIT`); ``ok`` False when an ``e``/``E`` has no digit
        after it. No ``e``/``E`` at ``buf[i]``: ``(i, 0, True)``.
    """
    if i >= n or not (buf[i] == 101 or buf[i] == 69):  # e E
        return i, 0, True
    i += 1
    neg = False
    if i < n and (buf[i] == 45 or buf[i] == 43):  # - +
        neg = buf[i] == 45
        i += 1
    if i >= n or not 48 <= buf[i] <= 57:
        return i, 0, False
    x = 0
    while i < n and 48 <= buf[i] <= 57:
        if x < EXP_LIMIT:
            x = x * 10 + (buf[i] - 48)
        i += 1
    return i, -x if neg else x, True
