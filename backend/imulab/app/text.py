"""Limits of identifiers and free text accepted by the API (pydantic types).

Serial numbers are identifiers of a path segment (``/api/units/{serial}/...``),
so docs/contract.md §2.1 fixes their alphabet: 1-64 characters from ``A-Z a-z 0-9 . _ -``,
starting with a letter or a digit. Everything else is free text, which the
exporters escape per format (:mod:`imulab.app.exports.formats`, on
:func:`escape_line`); the API still
refuses, with a 422 naming the field, the characters no record should hold:

* one-line text (unit model, procedure, location, equipment):
  no control characters at all (C0, DEL, C1: tab, line feed, NUL, NEL ...),
  no line or paragraph separator (U+2028, U+2029), no bidirectional control
  (U+061C, U+200E, U+200F, U+202A..U+202E, U+2066..U+2069: they make a text
  display in another order than it reads, "Trojan Source", CVE-2021-42574),
  no lone surrogate (no UTF-8 form; PostgreSQL cannot store it);
* multi-line text (notes, approval comments): the same, except that tab,
  line feed and carriage return are allowed.

Lengths are per field (``max_length`` in the schema, shown in OpenAPI).
"""

from __future__ import annotations

import re
import unicodedata
from typing import Annotated

from pydantic import AfterValidator, Field, StringConstraints

SERIAL_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
SERIAL_RULE = "1-64 characters from A-Z a-z 0-9 . _ -, starting with a letter or a digit"
_SERIAL = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")

_BIDI = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
_MULTILINE_OK = frozenset("\t\n\r")


def _describe(ch: str) -> str:
    name = unicodedata.name(ch, None)
    return f"U+{ord(ch):04X}" + (f" ({name})" if name else "")


def first_refused(text: str, *, multiline: bool = False) -> str | None:
    """The first character of ``text`` that free text may not hold (described), or None."""
    for ch in text:
        if multiline and ch in _MULTILINE_OK:
            continue
        cat = unicodedata.category(ch)
        if cat in ("Cc", "Cs", "Zl", "Zp") or ch in _BIDI:
            return _describe(ch)
    return None


def check_serial(value: str) -> str:
    """``value`` when it is a serial by docs/contract.md §2.1, else a ValueError that says what is wrong and the rule."""
    if _SERIAL.fullmatch(value):
        return value
    bad = next((c for c in value if not (c.isascii() and (c.isalnum() or c in "._-"))), None)
    if not value:
        why = "it is empty"
    elif len(value) > 64:
        why = f"it has {len(value)} characters"
    elif bad is not None:
        why = f"{bad!r} is not allowed" if bad.isascii() and bad.isprintable() else f"{_describe(bad)} is not allowed"
    else:
        why = f"it starts with {value[0]!r}"
    raise ValueError(f"serial {value[:80]!r}: {why}; use {SERIAL_RULE}")


def _one_line(value: str) -> str:
    bad = first_refused(value)
    if bad is not None:
        raise ValueError(f"{bad} is not allowed here: use one line of printable text (no control characters, "
                         "line breaks or bidirectional controls)")
    return value


def _multi_line(value: str) -> str:
    bad = first_refused(value, multiline=True)
    if bad is not None:
        raise ValueError(f"{bad} is not allowed here: use printable text (tab and line breaks are fine; no other "
                         "control characters and no bidirectional controls)")
    return value


#: A unit's serial number in a request body (docs/contract.md §2.1); anything else is a 422.
Serial = Annotated[str, AfterValidator(check_serial),
                   Field(description=f"Serial number printed on the unit: {SERIAL_RULE}",
                         json_schema_extra={"pattern": SERIAL_PATTERN, "minLength": 1, "maxLength": 64},
                         examples=["6225-01234"])]

def one_line(max_length: int, min_length: int = 0):
    """The type of one line of free text (names, models, places) of ``min_length``..``max_length`` characters."""
    return Annotated[str, StringConstraints(min_length=min_length, max_length=max_length), AfterValidator(_one_line)]


def multi_line(max_length: int, min_length: int = 0):
    """The type of free text that may span lines (notes, comments) of ``min_length``..``max_length`` characters."""
    return Annotated[str, StringConstraints(min_length=min_length, max_length=max_length),
                     AfterValidator(_multi_line)]

ONE_LINE_RULE = ("one line of printable text: no control characters (tab, line breaks, NUL), no U+2028/U+2029, "
                 "no bidirectional controls")
MULTI_LINE_RULE = ("printable text; tab and line breaks allowed, no other control characters and no bidirectional "
                   "controls")


def could_be_serial(value: str) -> bool:
    """True when ``value`` may name a stored unit: the contract's alphabet, or the older one (it also allowed
    ``:`` and ``/``) that rows registered before the contract may carry. Anything else (NUL, other control
    characters, non-ASCII, more than 64 characters) names no unit and is never sent to the database."""
    return re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._:/-]{0,63}", value) is not None


def escape_line(text) -> str:
    r"""Free text as one line of printable ASCII (U+0020..U+007E), reversibly.

    Python's ``unicode_escape`` codec: printable ASCII stays, a backslash
    becomes ``\\``, tab/LF/CR become ``\t \n \r`` and every other character
    ``\xNN``, ``\uNNNN`` or ``\UNNNNNNNN``. Nothing that any reader takes for a
    line break (LF, CR, VT, FF, NEL, U+2028, U+2029), a NUL or a bidi control
    survives; ``text.encode("ascii").decode("unicode_escape")`` gives it back.
    """
    return str(text).encode("unicode_escape").decode("ascii")
