"""Messages a technician reads: words first, the API detail only where the page can drop it (issue 15).

The server's messages serve fixtures and scripts too, so they may name a route, a file or a
field path, but only where ``frontend/js/plain.js`` ``plainText`` takes it out for the page
(inside parentheses, or in a clause after "; " or ", "), the whole text going behind the
"Technical details" disclosure (``js/widgets/notice.js``). This test reads the message
sources with :mod:`ast` (the strings given to the errors and checks of the domains a
technician meets: procedures, calibrations, exports, vehicles, replays, records, and the
core's checks and input errors) and holds every one to two rules, with a port of
``plainText`` below (the same regular expressions as ``plain.js`` ``JARGON`` and the day's
browser journey, ``tests/e2e/test_technician_day.py``):

* the words left after dropping the jargon are a message: at least three words, and the
  first clause of the message is among them (the technician learns what is wrong);
* check details (``Check(...)``), which the pages show as they are, hold no jargon outside
  parentheses at all.

``X`` stands for an f-string's replacement fields.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "backend" / "imulab"
SOURCES = ["app/procedures", "app/calibrations", "app/exports", "app/vehicles", "app/replays", "app/records",
           "app/devices", "core", "devices/mavlink.py"]

JARGON = [
    re.compile(r"\b(GET|POST|PUT|PATCH|DELETE)\s+/\S*"),
    re.compile(r"/api/\S*"),
    re.compile(r"\b[\w-]+\.(md|py|js|json|yaml|yml|toml|ts)\b", re.I),
    re.compile(r"\b[a-z][a-z0-9]*(?:_[a-z0-9]+)+\b"),
    re.compile(r"\b[a-z][a-z0-9_]+\.[a-z_+\-][a-z0-9_]*(?:\[\d+\])?"),
    re.compile(r"\b[a-z_]+\[\d+\]"),
    re.compile(r'[{}]|"\w+"\s*:'),
]
#: Calls whose string arguments reach a technician (errors answered by the API, checks, live notes).
MESSAGE_CALLS = re.compile(r"^(InputError|FieldError|Conflict|Refused|NotFound|Unavailable|Forbidden|BadRequest|"
                           r"HTTPException|Check|DeviceError|DeviceTimeout|DeviceDisconnected|PortNotFound|_set_live)$")


def has_jargon(text: str) -> bool:
    return any(rx.search(text) for rx in JARGON)


def plain_text(text: str) -> str:
    """``plainText`` of frontend/js/plain.js: the sentences without jargon."""
    s = re.sub(r"\s+", " ", str(text or "")).strip()
    if not has_jargon(s):
        return s
    kept = []
    for sentence in re.split(r"(?<=[.;!?])\s+(?=[A-Z0-9\"(])|;\s+", s):
        sentence = re.sub(r"\s*\([^()]*\)", lambda m: "" if has_jargon(m.group(0)) else m.group(0), sentence).strip()
        if has_jargon(sentence):
            cut = [c for c in re.split(r",\s+|\s+-\s+|:\s+", sentence) if not has_jargon(c)]
            sentence = cut[0] if cut and sentence.startswith(cut[0]) else ""
        if sentence:
            kept.append(sentence if re.search(r"[.!?]$", sentence) else f"{sentence}.")
    out = " ".join(kept)
    return out[:1].upper() + out[1:]


def _text(node) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else "X" for v in node.values)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        a, b = _text(node.left), _text(node.right)
        return None if a is None or b is None else a + b
    return None


def _name(func) -> str:
    return func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""


def messages():
    """(where, call name, text) of every message string given to a MESSAGE_CALLS call in SOURCES."""
    files = []
    for src in SOURCES:
        p = PACKAGE / src
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    out = []
    for f in files:
        for node in ast.walk(ast.parse(f.read_text())):
            if not (isinstance(node, ast.Call) and MESSAGE_CALLS.match(_name(node.func))):
                continue
            args = list(node.args) + [k.value for k in node.keywords if k.arg in ("message", "detail", "device")]
            for a in args:
                t = _text(a)
                if t and len(t.split()) >= 3:  # a sentence, not a field name or a check's name
                    out.append((f"{f.relative_to(PACKAGE)}:{a.lineno}", _name(node.func), t))
    return out


def _first_clause(text: str) -> str:
    return re.split(r"[;:(]|, |\. ", re.sub(r"\s+", " ", text).strip(), maxsplit=1)[0].strip()


def test_the_port_of_plain_text_drops_what_the_page_drops():
    assert plain_text("no device 'imu-9' is connected (connected: imu-1); GET /api/devices lists them") == (
        "No device 'imu-9' is connected (connected: imu-1).")
    assert plain_text("X is in use by procedure 4; finish or abort it first (POST /api/procedures/4/actions)") == (
        "X is in use by procedure 4. finish or abort it first.")
    assert plain_text("drive straight, or give initial.yaw_deg") == "Drive straight."


def test_the_scan_finds_the_messages():
    found = messages()
    assert len(found) > 300, len(found)
    assert any(w.startswith("app/procedures/service.py") for w, _, _ in found)
    assert any(n == "Check" for _, n, _ in found)


def test_every_message_keeps_its_words_without_the_jargon():
    bad = []
    for where, _, text in messages():
        if not has_jargon(text):
            continue
        plain = plain_text(text)
        first = _first_clause(text)
        if len(plain.split()) < 3 or (not has_jargon(first) and first.lower() not in plain.lower()):
            bad.append(f"{where}: {text[:140]!r}\n    the page shows: {plain!r}")
    assert not bad, ("messages that lose their sense when the page drops their jargon; put the route, file or "
                     "field in parentheses after the words:\n" + "\n".join(bad))


@pytest.mark.parametrize("call", ["Check"])
def test_check_details_hold_no_jargon_outside_parentheses(call):
    bad = [f"{w}: {t[:140]!r}" for w, n, t in messages() if n == call
           and has_jargon(re.sub(r"\([^()]*\)", "", t))]
    assert not bad, "check details the pages show as they are, with jargon:\n" + "\n".join(bad)
