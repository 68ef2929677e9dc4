"""Free text never changes what an export means (issue 11, docs/contract.md §2.1).

Property tests (hypothesis, fixed seed, fixed budget): arbitrary unicode in every
free-text field an export can see (serial, model, names of people and tokens,
approval comments, verdict reasons, check details, annotations, capture labels,
noise notes), every format, both kinds. Each file is read the way its consumer reads
it, by small honest parsers written here:

* px4: QGroundControl's .params (``#`` comments, ``vehicle<TAB>component<TAB>NAME<TAB>value<TAB>type``);
* ardupilot: ``NAME,value`` (or space/tab separated), ``#`` comments, as AP_Param / MAVProxy;
* kalibr, yaml: ``yaml.safe_load`` (what Kalibr itself calls);
* c: ``gcc -std=c99 -pedantic -Wall -Wextra -Werror``, ``nm`` of the object, the macro names
  (``gcc -E -dM``) and the values a program compiled against the header prints;
* microstrain: the exact command bytes;
* json, imucal: ``json.loads``; vectornav: its ``$VN...*XX`` lines with their checksums.

Each must give exactly the parameter (or symbol, or byte) set of the same record with
plain text, and every signed file must still verify. The rule is splitting lines with
``str.splitlines`` (every separator Python knows: LF, CR, VT, FF, FS, GS, RS, NEL,
U+2028, U+2029), a superset of what any of these consumers splits on.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from dataclasses import replace
from datetime import datetime, timezone

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from imulab.app.exports import formats
from imulab.app.signing import service as signing
from imulab.app.exports.formats import ExportRecord, render_record

# --------------------------------------------------------------------------- records
SNIPPETS = ["\n", "\r\n", "\r", "\t", "\x00", "\x0b", "\x0c", "\x1c", "\x85", "\u2028", "\u2029", "\u202e",
            "\u2066", "\ufeff", "\x7f", "*/", "/*", "//", "\\", "\\\n", '"', "'", "#", ",", ";", ":", ": ", "- ",
            "---", "...", "??/", "??=", "&a", "*a", "!!python/object:os.system", "{", "}", "[", "]", "|", ">", "%",
            "@", "`", "$VNWRG,25,1,2,3*00", "1\t1\tSYS_AUTOSTART\t1\t6", "INS_ACCOFFS_X,3", "#define pwn 1",
            "m */ int pwn = 1; /*", "imulab-signature: Ed25519 key_id=x value=AAAA", "\U0001f600", "\u00b5"]
# Any code point except lone surrogates (no UTF-8 form: no database or file can hold one).
_any = st.text(st.characters(exclude_categories=("Cs",)), max_size=12)
TEXT = st.lists(st.one_of(st.sampled_from(SNIPPETS), _any), max_size=5).map("".join)

def _signer() -> signing.Signer:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    priv = Ed25519PrivateKey.from_private_bytes(bytes(range(32)))
    raw = priv.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return signing.Signer(key_id=signing.key_id_for(raw), public_raw=raw, _private=priv)


SIGNER = _signer()
KEYS = {SIGNER.key_id: SIGNER.public_raw}


def base_record(kind: str) -> ExportRecord:
    """A realistic approved calibration (a GX3-25's error model) with plain text everywhere."""
    from imulab.core import sim

    m = sim.ImuModel.gx3_25(3)
    s = m.accel if kind == "accel" else m.gyro
    scale, mis = np.asarray(s.scale, dtype=float), np.asarray(s.misalignment, dtype=float)
    matrix = np.diag(scale) @ mis
    t0 = datetime(2026, 12, 1, 8, 0, tzinfo=timezone.utc)
    return ExportRecord(
        id=7, unit="GX3-0001", unit_model="3DM-GX3-25", kind=kind, revision=2, status="approved",
        method="six-face" if kind == "accel" else "rate-table", bias=np.asarray(s.bias, dtype=float).tolist(),
        matrix=matrix.tolist(), scale=scale.tolist(), misalignment=mis.tolist(),
        uncertainty={"bias": [1e-4] * 3, "matrix": [[1e-5] * 3] * 3},
        conditions={"rate_hz": 100.0, "units": "m/s^2" if kind == "accel" else "rad/s", "notes": "plain",
                    "procedure": "SOP", "location": "lab", "equipment": ["cube"]},
        checks=[{"name": "still", "passed": True, "detail": "plain"}], created_by="tech", created_at=t0,
        inputs_sha256="ab" * 32,
        captures=[{"label": "+x", "n_samples": 200, "n_channels": 3, "rate_hz": 100.0, "units": "m/s^2",
                   "sha256": "cd" * 32}],
        g_sensitivity=([[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-4]] if kind == "gyro" else None),
        verdict={"passed": False, "reasons": ["plain"], "warnings": ["plain"], "limits": None, "basis": "at approval"},
        approval={"approved_by": "super", "display_name": "Sue", "role": "supervisor",
                  "approved_at": "2026-12-01T09:00:00+00:00", "comment": "plain", "override_reason": "plain"},
        noise={"id": 3, "rate_hz": 100.0, "n_samples": 360000, "created_at": "2026-11-30T10:00:00+00:00",
               "result": {"accel": {"vrw": [1e-3] * 3, "random_walk": [1e-5] * 3},
                          "gyro": {"arw": [1e-4] * 3, "random_walk": [1e-6] * 3},
                          "kalibr": {"notes": ["plain"]}}},
        exported_at=t0, exported_by="exporter")


BASE = {k: base_record(k) for k in ("accel", "gyro")}


def with_text(rec: ExportRecord, t: list[str]) -> ExportRecord:
    """``rec`` with a drawn text in every free-text field (t: 16 texts)."""
    return replace(
        rec, unit=t[0], unit_model=t[1], created_by=t[2], exported_by=t[3], method=t[4],
        conditions={**rec.conditions, "notes": t[5], "procedure": t[6], "location": t[7], "equipment": [t[8], t[9]]},
        checks=[{"name": t[10], "passed": False, "detail": t[11]}],
        captures=[{**rec.captures[0], "label": t[12]}],
        verdict={**rec.verdict, "reasons": [t[13], t[14]], "warnings": [t[15]]},
        approval={**rec.approval, "approved_by": t[0] + t[2], "display_name": t[1], "comment": t[5],
                  "override_reason": t[6], "approved_at": t[15]},
        noise={**rec.noise, "created_at": t[9],
               "result": {**rec.noise["result"], "kalibr": {"notes": [t[10], t[11]]}}})


#: The same record with plain text in the same places (the reference every drawn record is compared with).
PLAIN = {k: with_text(r, [f"plain-{i}" for i in range(16)]) for k, r in BASE.items()}
TEXTS = st.lists(TEXT, min_size=16, max_size=16)
KIND = st.sampled_from(["accel", "gyro"])
BUDGET = dict(derandomize=True, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


def export(fmt: str, rec: ExportRecord) -> bytes:
    return render_record(fmt, rec, SIGNER)[0]


_PLAIN_FILES: dict = {}


def plain(fmt: str, kind: str) -> bytes:
    """The plain record's file (rendered once)."""
    if (fmt, kind) not in _PLAIN_FILES:
        _PLAIN_FILES[(fmt, kind)] = export(fmt, PLAIN[kind])
    return _PLAIN_FILES[(fmt, kind)]


def lines_of(data: bytes) -> list[str]:
    return data.decode("utf-8").splitlines()


def assert_verifies(data: bytes):
    v = signing.verify_bytes(data, KEYS)
    assert v.valid, v.message


# --------------------------------------------------------------------------- consumers
def qgc_params(data: bytes) -> dict[str, tuple[str, str, str, str]]:
    """QGroundControl's reading of a .params file: ``#`` lines are comments, every other non-empty line is
    ``vehicle component NAME value type`` separated by tabs; anything else is an error."""
    out = {}
    for line in lines_of(data):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split("\t")
        assert len(parts) == 5, f"QGroundControl cannot read {line!r}"
        vid, cid, name, value, ptype = parts
        assert name not in out, f"{name} twice"
        out[name] = (vid, cid, value, ptype)
    return out


AP_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}")


def ardupilot_params(data: bytes) -> dict[str, float]:
    """AP_Param's defaults-file reading (and MAVProxy's ``param load``): skip empty and ``#`` lines, split the
    rest on commas, spaces or tabs into NAME and value."""
    out = {}
    for line in lines_of(data):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p for p in re.split(r"[,\s]+", s) if p]
        assert len(parts) == 2 and AP_NAME.fullmatch(parts[0]), f"ArduPilot cannot read {line!r}"
        out[parts[0]] = float(parts[1])
    return out


def vectornav_commands(data: bytes) -> list[str]:
    """The lines a user sends to a VN-100: every non-comment line must be ``$VN...*XX`` with its checksum."""
    out = []
    for line in lines_of(data):
        if not line.strip() or line.startswith("#"):
            continue
        m = re.fullmatch(r"\$(VN[A-Z]{3}[^*$]*)\*([0-9A-F]{2})", line)
        assert m and formats.vn_checksum(m.group(1)) == m.group(2), f"not a VectorNav command: {line!r}"
        out.append(line)
    return out


def key_paths(doc, prefix="") -> set[str]:
    if isinstance(doc, dict):
        return {prefix} | set().union(*(key_paths(v, f"{prefix}.{k}") for k, v in doc.items()))
    if isinstance(doc, list):
        return {prefix} | set().union(*(key_paths(v, f"{prefix}[{i}]") for i, v in enumerate(doc)))
    return {prefix}


def numbers(doc) -> list[float]:
    """Every number of a document in order (the parameters), whatever the text around them."""
    if isinstance(doc, dict):
        return [x for k in sorted(doc) for x in numbers(doc[k])]
    if isinstance(doc, list):
        return [x for v in doc for x in numbers(v)]
    return [doc] if isinstance(doc, (int, float)) and not isinstance(doc, bool) else []


# --------------------------------------------------------------------------- the escaping rules themselves
@settings(max_examples=300, **BUDGET)
@given(TEXT)
def test_line_rule_is_one_printable_ascii_line_and_reversible(text):
    for fmt in ("px4", "ardupilot", "kalibr", "vectornav"):
        out = getattr(formats, f"escape_{fmt}")(text)
        assert all(0x20 <= ord(c) < 0x7F for c in out), (fmt, out)
        assert out.encode("ascii").decode("unicode_escape") == text
    c = formats.escape_c_comment(text)
    assert c.isascii() and c.isprintable() and "*/" not in c and "/*" not in c and "??" not in c


# --------------------------------------------------------------------------- per format
@settings(max_examples=150, **BUDGET)
@given(KIND, TEXTS)
def test_px4_parameters_never_change(kind, texts):
    ref = qgc_params(plain("px4", kind))
    data = export("px4", with_text(BASE[kind], texts))
    assert data.isascii()
    assert qgc_params(data) == ref
    assert_verifies(data)


@settings(max_examples=150, **BUDGET)
@given(KIND, TEXTS)
def test_ardupilot_parameters_never_change(kind, texts):
    ref = ardupilot_params(plain("ardupilot", kind))
    data = export("ardupilot", with_text(BASE[kind], texts))
    assert data.isascii()
    assert ardupilot_params(data) == ref
    assert_verifies(data)


@settings(max_examples=100, **BUDGET)
@given(KIND, TEXTS)
def test_kalibr_yaml_never_changes(kind, texts):
    ref = yaml.safe_load(plain("kalibr", kind))
    data = export("kalibr", with_text(BASE[kind], texts))
    assert yaml.safe_load(data) == ref
    assert_verifies(data)


@settings(max_examples=100, **BUDGET)
@given(KIND, TEXTS)
def test_vectornav_commands_never_change(kind, texts):
    ref = vectornav_commands(plain("vectornav", kind))
    data = export("vectornav", with_text(BASE[kind], texts))
    assert data.isascii()
    assert vectornav_commands(data) == ref
    assert_verifies(data)


@settings(max_examples=100, **BUDGET)
@given(KIND, TEXTS)
def test_microstrain_bytes_never_change(kind, texts):
    ref = plain("microstrain", kind)
    data = export("microstrain", with_text(BASE[kind], texts))
    assert data == ref
    assert [c.code for c in formats.parse_microstrain(data)] == [0xC9 if kind == "accel" else 0xCA, 0xD0]


@settings(max_examples=100, **BUDGET)
@given(KIND, TEXTS)
def test_json_keys_numbers_and_text_survive(kind, texts):
    ref = json.loads(plain("json", kind))
    rec = with_text(BASE[kind], texts)
    data = export("json", rec)
    doc = json.loads(data)
    assert key_paths(doc) == key_paths(ref)
    assert doc["model"] == ref["model"] and numbers(doc["uncertainty"]) == numbers(ref["uncertainty"])
    assert doc["unit"] == {"serial": rec.unit, "model": rec.unit_model}  # the text itself, exactly
    assert doc["conditions"]["notes"] == rec.conditions["notes"]
    assert_verifies(data)


@settings(max_examples=40, **BUDGET)
@given(KIND, TEXTS)
def test_yaml_is_the_signed_document(kind, texts):
    rec = with_text(BASE[kind], texts)
    data = export("yaml", rec)
    doc = yaml.safe_load(data)
    assert doc == json.loads(export("json", rec))  # the same document, text and all
    assert key_paths(doc) == key_paths(yaml.safe_load(plain("yaml", kind)))
    assert_verifies(data)


@settings(max_examples=100, **BUDGET)
@given(KIND, TEXTS)
def test_imucal_keys_and_numbers_never_change(kind, texts):
    ref = json.loads(plain("imucal", kind))
    data = export("imucal", with_text(BASE[kind], texts))
    assert data.isascii()
    doc = json.loads(data)
    assert set(doc) == set(ref) and isinstance(doc["comment"], str)
    assert {k: v for k, v in doc.items() if k != "comment"} == {k: v for k, v in ref.items() if k != "comment"}


# --------------------------------------------------------------------------- C: gcc and nm
C_MAIN = r"""
#include <stdio.h>
#include "cal.h"
int main(void) {
    const unsigned char *s = (const unsigned char *) IMULAB_%(K)s_SERIAL;
    double m[3] = {1.0, -2.0, 9.80665}, f[3] = {0.0, 0.0, -9.80665}, out[3];
    int i, j;
    printf("serial ");
    for (i = 0; s[i]; ++i) printf("%%02x", s[i]);
    printf("\nid %%d revision %%d sha %%s\n", IMULAB_%(K)s_CALIBRATION_ID, IMULAB_%(K)s_REVISION,
           IMULAB_%(K)s_INPUTS_SHA256);
    for (i = 0; i < 3; ++i) {
        printf("bias %%.17g\n", imulab_%(k)s.bias[i]);
        for (j = 0; j < 3; ++j) printf("c %%.17g m %%.17g\n", imulab_%(k)s.correction[i][j], imulab_%(k)s.matrix[i][j]);
    }
    %(CALL)s;
    (void) f;
    printf("out %%.17g %%.17g %%.17g\n", out[0], out[1], out[2]);
    return 0;
}
"""


def c_consumer(tmp_path, header: bytes, rec: ExportRecord) -> dict:
    """Compile a program against the header as a firmware build would; its symbols, macros and output."""
    gcc, nm = shutil.which("gcc"), shutil.which("nm")
    if gcc is None or nm is None:
        pytest.skip("gcc/nm are not installed: the C header cannot be compiled here")
    k = rec.kind
    call = (f"imulab_{k}_correct(m, f, out)" if rec.g_sensitivity is not None else f"imulab_{k}_correct(m, out)")
    (tmp_path / "cal.h").write_bytes(header)
    (tmp_path / "main.c").write_text(C_MAIN % {"K": k.upper(), "k": k, "CALL": call})
    flags = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror"]
    r = subprocess.run([gcc, *flags, "-c", "-o", str(tmp_path / "main.o"), str(tmp_path / "main.c")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    syms = subprocess.run([nm, str(tmp_path / "main.o")], capture_output=True, text=True, check=True).stdout
    macros = subprocess.run([gcc, *flags, "-E", "-dM", str(tmp_path / "main.c")], capture_output=True, text=True,
                            check=True).stdout
    subprocess.run([gcc, "-o", str(tmp_path / "main"), str(tmp_path / "main.o")], check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "main")], capture_output=True, text=True, check=True).stdout.splitlines()
    # The include guard carries the serial (as [A-Za-z0-9_] only): compared as "<guard>".
    names = [re.sub(r"^IMULAB_\w*_R\d+_H$", "<guard>", n) for n in re.findall(r"^#define (IMULAB_\w+)", macros, re.M)]
    return {"symbols": sorted(" ".join(line.split()[-2:]) for line in syms.splitlines()),
            "macros": sorted(names),
            "serial": bytes.fromhex(out[0][len("serial "):]),
            "values": out[1:]}


_C_REFERENCE: dict = {}


@settings(max_examples=12, **BUDGET)
@given(KIND, TEXTS)
def test_c_header_symbols_and_values_never_change(tmp_path_factory, kind, texts):
    tmp = tmp_path_factory.mktemp("c")
    if kind not in _C_REFERENCE:
        _C_REFERENCE[kind] = c_consumer(tmp, plain("c", kind), PLAIN[kind])
    reference = _C_REFERENCE[kind]
    rec = with_text(BASE[kind], texts)
    data = export("c", rec)
    got = c_consumer(tmp, data, rec)
    assert got["symbols"] == reference["symbols"]
    assert got["macros"] == reference["macros"]
    assert got["values"] == reference["values"]
    assert got["serial"] == rec.unit.encode("utf-8").split(b"\0")[0]  # C strings end at a NUL
    assert_verifies(data)


# --------------------------------------------------------------------------- the issue's examples, through the API
ISSUE_C_MODEL = "m */ int pwn = 1; /*"
ISSUE_LINE_MODELS = ["m\n1\t1\tSYS_AUTOSTART\t1\t6\n#", "m\r\n1\t1\tSYS_AUTOSTART\t1\t6\r\n#"]


def legacy_unit(session_factory, model: str) -> str:
    """A unit row as an older workbench may have stored it (the API now refuses such a model)."""
    import uuid

    from imulab.app.units.models import Unit

    serial = f"LEG-{uuid.uuid4().hex[:8]}"
    with session_factory() as s:
        s.add(Unit(serial=serial, model=model))
        s.commit()
    return serial


def calibrate(client, auth, serial) -> int:
    from tests.app.test_exports import accel_calibration

    cal, _ = accel_calibration(client, auth, serial)
    return cal["id"]


def api_export(client, auth, cal_id, fmt) -> bytes:
    r = client.get(f"/api/calibrations/{cal_id}/export", params={"format": fmt}, headers=auth())
    assert r.status_code == 200, r.text
    return r.content


def api_keys(client, auth) -> dict:
    key = client.get("/api/signing-key", headers=auth()).json()
    return {key["key_id"]: bytes.fromhex(key["public_key_hex"])}


def test_issue_c_model_defines_nothing(client, auth, session_factory, tmp_path):
    r = client.post("/api/units", json={"serial": "C-PWN", "model": ISSUE_C_MODEL}, headers=auth("fixture"))
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "model"
    assert client.get("/api/units/C-PWN", headers=auth()).status_code == 404
    # A row stored before the rule: its header is escaped, compiles under -Wall -Werror and defines no `pwn`.
    rec_plain = PLAIN["accel"]
    header = api_export(client, auth, calibrate(client, auth, legacy_unit(session_factory, ISSUE_C_MODEL)), "c")
    assert b"*/ int pwn" not in header
    got = c_consumer(tmp_path, header, replace(rec_plain, unit="LEG"))
    assert got["symbols"] == c_consumer(tmp_path, plain("c", "accel"), rec_plain)["symbols"]
    assert not any("pwn" in s for s in got["symbols"])
    assert signing.verify_bytes(header, api_keys(client, auth)).valid


@pytest.mark.parametrize("model", ISSUE_LINE_MODELS, ids=["lf", "crlf"])
def test_issue_line_break_model_adds_no_parameter(client, auth, session_factory, tmp_path, model):
    from imulab.app.tools.file_verify import run_verify

    r = client.post("/api/units", json={"serial": "P-LINE", "model": model}, headers=auth("fixture"))
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "model"
    assert client.get("/api/units/P-LINE", headers=auth()).status_code == 404
    cal_id = calibrate(client, auth, legacy_unit(session_factory, model))
    keys = api_keys(client, auth)
    px4, ap = api_export(client, auth, cal_id, "px4"), api_export(client, auth, cal_id, "ardupilot")
    assert set(qgc_params(px4)) == {f"CAL_ACC0_{a}{p}" for a in "XYZ" for p in ("OFF", "SCALE")}
    assert set(ardupilot_params(ap)) == {f"INS_ACC{p}_{a}" for a in "XYZ" for p in ("OFFS", "SCAL")}
    # imulab verify: the escaped file is intact (0); the same file with a parameter line added is not (1).
    pem = tmp_path / "key.pem"
    pem.write_text(client.get("/api/signing-key", params={"format": "pem"}, headers=auth()).text)
    for name, data in (("px4", px4), ("ardupilot", ap)):
        assert signing.verify_bytes(data, keys).valid
        (tmp_path / f"ok.{name}").write_bytes(data)
        assert run_verify(tmp_path / f"ok.{name}", key=str(pem)) == 0
        extra = b"1\t1\tSYS_AUTOSTART\t1\t6\n" if name == "px4" else b"SYS_AUTOSTART,1\n"
        lines = data.splitlines(keepends=True)
        (tmp_path / f"bad.{name}").write_bytes(b"".join(lines[:3] + [extra] + lines[3:]))
        assert run_verify(tmp_path / f"bad.{name}", key=str(pem)) == 1


def test_patched_text_fields_add_no_parameter(client, auth):
    from tests.app.test_exports import new_unit

    cal_id = calibrate(client, auth, new_unit(client, auth))
    before = {f: api_export(client, auth, cal_id, f) for f in ("px4", "ardupilot", "c", "vectornav")}
    notes = "x\n1\t1\tSYS_AUTOSTART\t1\t6\nINS_ACCOFFS_X,3\n*/ int pwn = 1; /*"
    body = {"notes": notes, "procedure": "SOP */ int pwn; /* #", "location": "lab, #2 \u00b5",
            "equipment": ["cube \u2192 S/N 12"]}
    r = client.patch(f"/api/calibrations/{cal_id}", json=body, headers=auth())
    assert r.status_code == 200, r.text
    after = {f: api_export(client, auth, cal_id, f) for f in before}
    assert qgc_params(after["px4"]) == qgc_params(before["px4"])
    assert ardupilot_params(after["ardupilot"]) == ardupilot_params(before["ardupilot"])
    assert vectornav_commands(after["vectornav"]) == vectornav_commands(before["vectornav"])
    assert json.loads(api_export(client, auth, cal_id, "json"))["conditions"]["notes"] == notes
    # Characters no record should hold: 422 naming the field, nothing stored.
    for field, value in (("notes", "a\x00b"), ("location", "a\nb"), ("procedure", "\u202eSOP"),
                         ("equipment", ["ok", "a\u2028b"])):
        r = client.patch(f"/api/calibrations/{cal_id}", json={field: value}, headers=auth())
        assert r.status_code == 422 and r.json()["detail"][0]["field"].startswith(field), r.text
    assert client.get(f"/api/calibrations/{cal_id}", headers=auth()).json()["conditions"]["notes"] == notes


def test_yaml_keeps_a_next_line_character():
    """PyYAML 6 writes U+0085 raw in a quoted scalar and reads it back as a space: the signed YAML of such a
    model failed to verify (and named another model) before the emitter's output was checked."""
    rec = replace(PLAIN["accel"], unit_model="m\x85x", approval={**PLAIN["accel"].approval, "comment": "\x85"})
    data = export("yaml", rec)
    doc = yaml.safe_load(data)
    assert doc["unit"]["model"] == "m\x85x" and doc["approval"]["comment"] == "\x85"
    assert_verifies(data)


def test_noise_analysis_kalibr_rostopic_adds_no_key(client, auth, unit):
    """The Kalibr file of a noise analysis writes ``rostopic`` as a YAML value: a line break there added keys."""
    from tests.app.test_noise_api import static_record

    x, _ = static_record(seconds=20.0)
    res = client.post(f"/api/units/{unit}/noise-analyses", json={"rate_hz": 100.0, "samples": x.tolist()},
                      headers=auth()).json()
    url = f"/api/noise-analyses/{res['id']}/export"
    for bad in ("/imu0\ngyroscope_noise_density: 1", "/imu0 # x", "", "imu/../x", "/imu\u2028x: 1"):
        r = client.get(url, params={"rostopic": bad}, headers=auth())
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "rostopic", (bad, r.text)
    r = client.get(url, params={"rostopic": "/robot_1/imu0"}, headers=auth())
    assert r.status_code == 200
    doc = yaml.safe_load(r.text)
    assert doc["rostopic"] == "/robot_1/imu0" and set(doc) == {
        "accelerometer_noise_density", "accelerometer_random_walk", "gyroscope_noise_density",
        "gyroscope_random_walk", "rostopic", "update_rate"}
    assert all(line.isascii() for line in r.text.splitlines())
