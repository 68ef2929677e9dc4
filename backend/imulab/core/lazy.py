"""Heavy libraries loaded at their first use instead of at import.

``sps = lazy("scipy.signal")`` binds a stand-in whose first attribute access
imports the module (``importlib.import_module``: thread-safe, once) and
hands every access on to it, so ``sps.lfilter(...)`` reads as before. Why: a
server imports the whole core, and scipy.signal alone (with the scipy.stats,
scipy.interpolate and scipy.spatial it pulls in) took ~1.3 s of a 3.3 s start
on a quiet machine, 5.6 s of 20 s under load, for functions a start never
calls. The server's warm-up thread loads them after the start (:data:`HEAVY`,
:func:`load_all`), so the first request seldom pays either.
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: The libraries the core loads lazily (what the warm-up loads after a server's start).
HEAVY = ("scipy.signal", "scipy.stats", "scipy.optimize", "scipy.special", "scipy.fft", "pywt")


class Lazy:
    """A module, imported at the first attribute access (``load`` imports it now)."""

    __slots__ = ("_name", "_module")

    def __init__(self, name: str):
        self._name = name
        self._module: ModuleType | None = None

    def load(self) -> ModuleType:
        if self._module is None:
            self._module = importlib.import_module(self._name)
        return self._module

    def __getattr__(self, attr: str):
        return getattr(self.load(), attr)

    def __repr__(self) -> str:
        state = "loaded" if self._module is not None else "not loaded yet"
        return f"<lazy module {self._name!r} ({state})>"


def lazy(name: str) -> Lazy:
    """The module ``name`` (e.g. ``"scipy.signal"``), imported at its first use."""
    return Lazy(name)


def load_all(names=HEAVY) -> None:
    """Import the heavy libraries now (the server's warm-up thread, after the start)."""
    for name in names:
        importlib.import_module(name)
