"""Named pass/fail checks that travel with every result."""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Check:
    """One automatic check.

    Attributes
    ----------
    name : str
        Stable identifier, e.g. ``"stillness"`` or ``"face_label"``.
    passed : bool
    detail : str
        Plain-language explanation with the measured value and the limit.
    subject : str or None
        What was checked (a face label, a case, an axis), None for the whole result.
    value, limit : float or None
        The measured figure and the threshold it was held to, when numeric.
    severity : str
        ``"error"`` (a failed check rejects the input) or ``"warning"``.
    """

    name: str
    passed: bool
    detail: str
    subject: str | None = None
    value: float | None = None
    limit: float | None = None
    severity: str = "error"

    def to_dict(self) -> dict:
        # the fields are plain values: asdict's deep copy of each cost ~0.1 ms a check (30 a calibration)
        d = {f: getattr(self, f) for f in _FIELDS}
        for k in ("value", "limit"):
            if d[k] is not None:
                d[k] = float(d[k])
        d["passed"] = bool(d["passed"])
        return d


_FIELDS = tuple(f.name for f in fields(Check))
