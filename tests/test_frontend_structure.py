"""The frontend's one-owner rules (plain ES modules, no build step).

* every HTTP request goes through ``frontend/js/api.js`` (no ``fetch(``, no
  ``XMLHttpRequest``, no ``"/api/..."`` address built anywhere else);
* the live WebSocket is opened in one place (``api.js`` ``openLiveSocket``: the
  address and the credentials) and only ``live-socket.js`` (the reconnecting helper)
  calls it;
* standard gravity and the unit factors are defined once (``constants.js``);
* pages keep no timers of their own: polling is ``poll.js``, reconnecting is
  ``live-socket.js`` (views/ and widgets/ call no ``setTimeout``/``setInterval``);
* shared widgets live in ``widgets/`` and never import a page.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

JS = Path(__file__).resolve().parents[1] / "frontend" / "js"


def _code(text: str) -> str:
    """The source without comments (block, whole-line and trailing ``// ...``)."""
    text = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    lines = []
    for line in text.splitlines():
        if line.lstrip().startswith("//"):
            lines.append("")
            continue
        lines.append(re.sub(r"\s//\s.*$", "", line))
    return "\n".join(lines)


def _modules() -> dict[str, str]:
    return {p.relative_to(JS).as_posix(): _code(p.read_text()) for p in sorted(JS.rglob("*.js"))}


MODULES = _modules()


def _where(pattern: str) -> dict[str, int]:
    rx = re.compile(pattern)
    return {name: len(rx.findall(code)) for name, code in MODULES.items() if rx.search(code)}


def test_the_modules_are_found():
    assert {"api.js", "constants.js", "poll.js", "live-socket.js"} <= set(MODULES)
    assert any(name.startswith("views/") for name in MODULES)
    assert any(name.startswith("widgets/") for name in MODULES)


@pytest.mark.parametrize("pattern, what", [
    (r"\bfetch\(", "fetch("),
    (r"\bXMLHttpRequest\b", "XMLHttpRequest"),
    (r"[\"'`]/api/", 'an "/api/..." address'),
])
def test_every_request_goes_through_api_js(pattern, what):
    assert set(_where(pattern)) <= {"api.js"}, f"{what} outside api.js: {_where(pattern)}; add a method to api.js"


def test_pages_call_api_methods_not_request():
    importing = {name for name, code in MODULES.items()
                 if re.search(r"import\s*\{[^}]*\brequest\b[^}]*\}\s*from\s*\"[./]*api\.js\"", code)}
    assert importing == set(), f"{sorted(importing)} import request(); use (or add) an api.* method"


def test_one_websocket_helper():
    assert set(_where(r"\bnew\s+WebSocket\b")) == {"api.js"}
    assert _where(r"\bnew\s+WebSocket\b")["api.js"] == 1
    callers = set(_where(r"\bopenLiveSocket\(")) - {"api.js"}
    assert callers == {"live-socket.js"}, f"open the live feed with live-socket.js liveSocket(), not {callers}"
    assert set(_where(r"wss?://|location\.host")) <= {"api.js"}, "the WebSocket address is built in api.js only"


def test_constants_are_defined_once():
    assert _where(r"9\.80665") == {"constants.js": 1}, "G0 is defined in constants.js only"
    for name in ("G0", "RAD_TO_DEG", "RAD_TO_DEG_H", "AXIS_COLORS", "INK", "MUTED", "OMEGA_IE", "CSV_HEADER"):
        defined = _where(rf"\b(?:const|let|var)\s+{name}\s*=")
        assert defined == {"constants.js": 1}, f"{name} defined in {defined}"
    degrees = set(_where(r"180\s*/\s*Math\.PI|Math\.PI\s*/\s*180|1000\s*/\s*G0")) - {"constants.js"}
    assert not degrees, f"unit factors computed again in {sorted(degrees)}: import them from constants.js"


def test_no_timers_outside_the_helpers():
    # Polling: poll.js; reconnecting: live-socket.js; api.js frees a download's object
    # URL; plots throttle their redraws. Pages and widgets keep no timers of their own.
    allowed = {"poll.js", "live-socket.js", "api.js"}
    timers = _where(r"\bset(?:Timeout|Interval)\(")
    stray = {name for name in timers if name not in allowed and not name.startswith("plots/")}
    assert not stray, f"timers in {sorted(stray)}: poll with poll.js poll()/every(), reconnect with live-socket.js"


def test_widgets_are_shared_and_import_no_page():
    widgets = {name: code for name, code in MODULES.items() if name.startswith("widgets/")}
    assert len(widgets) >= 5
    for name, code in widgets.items():
        assert "/views/" not in code and "\"./views" not in code, f"{name} imports a page"
    # Each widget module is used by at least two modules (pages or other widgets).
    for name in widgets:
        file = name.split("/", 1)[1]
        users = [other for other, code in MODULES.items()
                 if other != name and re.search(rf"from\s+\"[./]*(?:widgets/)?{re.escape(file)}\"", code)]
        assert len(users) >= 2 or any(u.startswith("widgets/") for u in users), f"{name} is used by {users} only"
