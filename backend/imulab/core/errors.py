"""Errors the core raises for input a user can fix.

The service turns an :class:`InputError` into a 422 whose detail names the
field and the fix, so the message must be written for a technician.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: ``field`` names where (e.g. ``"faces.+y"``), ``message`` what to do.

    Parameters
    ----------
    field : str
        Dotted path of the offending input, as the API spells it.
    message : str
        What is wrong and how to fix it ("hold it still and retake").
    """

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message

    def to_dict(self) -> dict:
        return {"field": self.field, "message": self.message}
