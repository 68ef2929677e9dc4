"""``Server-Timing`` headers: where a request's time went, readable by the page (Resource Timing) and benches.

Only durations go out (no names of files or tables): e.g. ``parse;dur=212.4, store;dur=80.1``
(W3C Server Timing, https://www.w3.org/TR/server-timing/).
"""

from __future__ import annotations


def server_timing(marks, names) -> str:
    """The header value of consecutive stages: ``marks`` are perf_counter() times (the first may be None:
    that stage is left out), ``names`` one per interval between two marks."""
    parts = []
    for name, a, b in zip(names, marks, marks[1:]):
        if a is not None and b is not None:
            parts.append(f"{name};dur={(b - a) * 1e3:.1f}")
    return ", ".join(parts)
