"""Exports: every format applied the way its consumer applies it recovers the simulated truth
(within what the format can carry), the signatures catch tampering, `imulab verify` agrees.

Tolerances. The correction error of a full-model format on a noise-free input t is
e = -C (db + dM t) to first order (db, dM: the estimation errors of bias and matrix). With
the stated 1-sigma uncertainties, std(e_i) <= sb_i + sum_j sM_ij |t_j| whatever the
correlations between the estimates (the std of a sum is at most the sum of the stds), so
5 times that bound holds with p > 0.999 per component (as the lead's accuracy tests use).
Formats that drop terms are compared with what they can carry (PX4 and ArduPilot keep the
misalignment: their output is M_true t), and the dropped part must stay within the
worst case the file itself states.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import uuid

import numpy as np
import pytest
import yaml

from imulab.core import earth, sim

FS, SECONDS = 100.0, 2.0


# --------------------------------------------------------------------------- helpers
def new_unit(client, auth, model="3DM-GX3-25"):
    serial = f"EX-{uuid.uuid4().hex[:8]}"
    assert client.post("/api/units", json={"serial": serial, "model": model}, headers=auth("fixture")).status_code == 201
    return serial


def accel_calibration(client, auth, serial, seed=3):
    model = sim.ImuModel.gx3_25(seed)
    caps = sim.six_face_captures(model, fs=FS, seconds=SECONDS, rng=np.random.default_rng(seed))
    r = client.post(f"/api/units/{serial}/accel-calibrations",
                    json={"rate_hz": FS, "units": "m/s^2", "faces": {k: v.tolist() for k, v in caps.items()}},
                    headers=auth("fixture"))
    assert r.status_code == 201, r.text
    return r.json(), model


GYRO_MOUNTS = [(0.0, 0.0), (85.0, 0.0), (0.0, 85.0)]


def gyro_calibration(client, auth, serial, seed=2):
    model = sim.ImuModel.gx3_25(seed)
    rng = np.random.default_rng(seed)
    cases = []
    for roll, pitch in GYRO_MOUNTS:
        for rpm in (1, 6, 12, 18):
            for direction in ("cw", "ccw"):
                _, g = sim.rate_table_capture(model, roll, pitch, rpm, direction, fs=FS, seconds=SECONDS, rng=rng)
                cases.append({"roll_deg": roll, "pitch_deg": pitch, "rpm": rpm, "direction": direction,
                              "samples": g.tolist()})
    r = client.post(f"/api/units/{serial}/gyro-calibrations", json={"rate_hz": FS, "units": "rad/s", "cases": cases},
                    headers=auth("fixture"))
    assert r.status_code == 201, r.text
    return r.json(), model


@pytest.fixture()
def accel(client, auth):
    serial = new_unit(client, auth)
    cal, model = accel_calibration(client, auth, serial)
    return cal, model


@pytest.fixture()
def gyro(client, auth):
    serial = new_unit(client, auth)
    cal, model = gyro_calibration(client, auth, serial)
    return cal, model


def export(client, auth, cal_id, fmt, role="technician"):
    r = client.get(f"/api/calibrations/{cal_id}/export", params={"format": fmt}, headers=auth(role))
    assert r.status_code == 200, (fmt, r.text)
    return r.content


def accel_inputs(n=200, seed=11):
    """True specific forces: random directions at |f| = g (what a static unit can see)."""
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return earth.G0 * v / np.linalg.norm(v, axis=1, keepdims=True)


def gyro_inputs(n=200, seed=12):
    """True rates up to +-2 rad/s and the specific force (random gravity directions) beside them."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(-2.0, 2.0, (n, 3))
    f = rng.normal(size=(n, 3))
    return w, earth.G0 * f / np.linalg.norm(f, axis=1, keepdims=True)


def tolerance(cal, t, with_matrix=True):
    """5 x (sb + sum_j sM_ij |t_j|): see the module docstring."""
    sb = np.asarray(cal["uncertainty"]["bias"])
    tol = sb[None, :] * np.ones_like(t)
    if with_matrix:
        tol = tol + np.abs(t) @ np.asarray(cal["uncertainty"]["matrix"]).T
    return 5.0 * tol


def apply_full(bias, corr, raw):
    return (raw - np.asarray(bias)) @ np.asarray(corr).T


def stated_worst_case(text: str) -> float:
    m = re.search(r"worst-case error ([0-9.eE+-]+) (m/s\^2 at 1 g|% of the rate)", text)
    assert m, "the file must state what dropping the off-diagonal terms costs"
    return float(m.group(1)) / (100.0 if "%" in m.group(2) else 1.0)


# --------------------------------------------------------------------------- the reference JSON / YAML
def test_export_formats_listed(client, auth):
    r = client.get("/api/export-formats", headers=auth("fixture"))
    names = {f["format"] for f in r.json()}
    assert {"json", "yaml", "px4", "ardupilot", "kalibr", "c", "microstrain", "imucal"} <= names


def test_json_is_versioned_self_describing_and_round_trips(client, auth, accel):
    cal, model = accel
    doc = json.loads(export(client, auth, cal["id"], "json"))
    assert doc["format"] == "imulab-calibration" and doc["schema_version"] == 1 and doc["kind"] == "accel"
    assert doc["unit"] == {"serial": cal["unit"], "model": "3DM-GX3-25"}
    for key in ("sensor_frame", "specific_force", "model", "correction", "uncertainty"):
        assert key in doc["conventions"]
    assert doc["units"]["bias"] == "m/s^2" and "1 sigma" in doc["uncertainty"]["coverage"]
    assert doc["provenance"]["inputs_sha256"] == cal["inputs_sha256"]
    assert [c["sha256"] for c in doc["provenance"]["captures"]] == [c["sha256"] for c in cal["captures"]]
    assert doc["verdict"]["passed"] is True and doc["status"] == "draft"
    assert doc["signature"]["algorithm"] == "Ed25519"
    t = accel_inputs()
    raw = model.accel.deterministic(t)
    got = apply_full(doc["model"]["bias"], doc["model"]["correction_matrix"], raw)
    assert np.all(np.abs(got - t) <= tolerance(cal, t)), np.abs(got - t).max()


def test_yaml_carries_the_same_signed_document(client, auth, accel):
    cal, model = accel
    doc_y = yaml.safe_load(export(client, auth, cal["id"], "yaml"))
    from imulab.app.signing import service as signing

    key = client.get("/api/signing-key", headers=auth()).json()
    keys = {key["key_id"]: bytes.fromhex(key["public_key_hex"])}
    assert signing.verify_document(doc_y, keys).valid
    t = accel_inputs()
    got = apply_full(doc_y["model"]["bias"], doc_y["model"]["correction_matrix"], model.accel.deterministic(t))
    assert np.all(np.abs(got - t) <= tolerance(cal, t))


# --------------------------------------------------------------------------- PX4 and ArduPilot
def parse_px4(text: str) -> dict[str, float]:
    """What QGroundControl reads: non-comment lines 'vehicle<TAB>component<TAB>name<TAB>value<TAB>type'."""
    out = {}
    for line in text.splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        vehicle, comp, name, value, typ = line.split("\t")
        assert (vehicle, comp, typ) == ("1", "1", "9")  # REAL32
        out[name] = float(np.float32(value))  # PX4 stores float32
    return out


def parse_ardupilot(text: str) -> dict[str, float]:
    out = {}
    for line in text.splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        name, value = line.split(",")
        out[name] = float(np.float32(value))
    return out


def test_px4_accel_round_trip(client, auth, accel):
    cal, model = accel
    text = export(client, auth, cal["id"], "px4").decode()
    assert "NOT CARRIED" in text and "off-diagonal" in text
    p = parse_px4(text)
    off = np.array([p[f"CAL_ACC0_{a}OFF"] for a in "XYZ"])
    scl = np.array([p[f"CAL_ACC0_{a}SCALE"] for a in "XYZ"])
    assert np.allclose(off, cal["bias"], rtol=1e-7, atol=1e-9)  # offsets equal our bias
    assert np.allclose(scl, 1 / np.asarray(cal["scale"]), rtol=1e-7)  # scales equal 1/scale
    t = accel_inputs()
    raw = model.accel.deterministic(t)
    corrected = (raw - off) * scl  # PX4: corrected = (raw - offset) * scale, per axis
    carried = t @ model.accel.misalignment.T  # what a diagonal-only correction leaves: M_true t
    assert np.all(np.abs(corrected - carried) <= tolerance(cal, t)), np.abs(corrected - carried).max()
    assert np.abs(corrected - t).max() <= stated_worst_case(text) + tolerance(cal, t).max()


def test_px4_gyro_offsets_only(client, auth, gyro):
    cal, model = gyro
    text = export(client, auth, cal["id"], "px4").decode()
    p = parse_px4(text)
    assert set(p) == {"CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF", "CAL_GYRO0_ZOFF"}
    assert "scale" in text.split("NOT CARRIED")[1].splitlines()[0]
    w, f = gyro_inputs()
    raw = model.gyro.deterministic(w, f)
    corrected = raw - np.array([p[f"CAL_GYRO0_{a}OFF"] for a in "XYZ"])
    carried = w @ model.gyro.matrix.T + f @ model.gyro.g_sensitivity.T  # an offset leaves scale, misalignment, G
    assert np.all(np.abs(corrected - carried) <= tolerance(cal, w, with_matrix=False)), np.abs(corrected - carried).max()


def test_ardupilot_accel_round_trip(client, auth, accel):
    cal, model = accel
    text = export(client, auth, cal["id"], "ardupilot").decode()
    p = parse_ardupilot(text)
    off = np.array([p[f"INS_ACCOFFS_{a}"] for a in "XYZ"])
    scl = np.array([p[f"INS_ACCSCAL_{a}"] for a in "XYZ"])
    assert np.allclose(off, cal["bias"], rtol=1e-7) and np.allclose(scl, 1 / np.asarray(cal["scale"]), rtol=1e-7)
    t = accel_inputs()
    corrected = (model.accel.deterministic(t) - off) * scl  # subtract the offset, then scale
    carried = t @ model.accel.misalignment.T
    assert np.all(np.abs(corrected - carried) <= tolerance(cal, t))
    assert np.abs(corrected - t).max() <= stated_worst_case(text) + tolerance(cal, t).max()


def test_ardupilot_gyro(client, auth, gyro):
    cal, _ = gyro
    p = parse_ardupilot(export(client, auth, cal["id"], "ardupilot").decode())
    assert set(p) == {"INS_GYROFFS_X", "INS_GYROFFS_Y", "INS_GYROFFS_Z"}
    assert np.allclose([p[f"INS_GYROFFS_{a}"] for a in "XYZ"], cal["bias"], rtol=1e-7, atol=1e-12)


def test_ardupilot_gyro_warns_that_ins_gyro_cal_rezeroes_the_offsets(client, auth, gyro, accel):
    text = export(client, auth, gyro[0]["id"], "ardupilot").decode()
    warning = [line for line in text.splitlines() if "INS_GYRO_CAL" in line]
    assert warning and all(line.startswith("#") for line in warning), warning  # a comment, not a parameter
    assert "every boot" in " ".join(warning) and "INS_GYRO_CAL = 0" in " ".join(warning)
    assert "INS_GYRO_CAL" not in export(client, auth, accel[0]["id"], "ardupilot").decode()


# --------------------------------------------------------------------------- C header
C_MAIN_ACCEL = r"""
#include <stdio.h>
#include "cal.h"
int main(void) {
    double m[3], out[3];
    while (scanf("%lf %lf %lf", &m[0], &m[1], &m[2]) == 3) {
        imulab_accel_correct(m, out);
        printf("%.17g %.17g %.17g\n", out[0], out[1], out[2]);
    }
    return 0;
}
"""
C_MAIN_GYRO = r"""
#include <stdio.h>
#include "cal.h"
int main(void) {
    double m[3], f[3], out[3];
    while (scanf("%lf %lf %lf %lf %lf %lf", &m[0], &m[1], &m[2], &f[0], &f[1], &f[2]) == 6) {
        imulab_gyro_correct(m, %s, out);
        printf("%.17g %.17g %.17g\n", out[0], out[1], out[2]);
    }
    return 0;
}
"""


def compile_and_run(tmp_path, header: bytes, main: str, stdin: str) -> np.ndarray:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed: the C header cannot be compiled here")
    (tmp_path / "cal.h").write_bytes(header)
    (tmp_path / "main.c").write_text(main)
    # Strict C99: the header must compile warning-free in a firmware build.
    subprocess.run([gcc, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(tmp_path / "apply"),
                    str(tmp_path / "main.c")], check=True, capture_output=True, text=True)
    out = subprocess.run([str(tmp_path / "apply")], input=stdin, capture_output=True, text=True, check=True).stdout
    return np.array([[float(x) for x in line.split()] for line in out.splitlines()])


def test_c_header_compiles_and_corrects_accel(client, auth, accel, tmp_path):
    cal, model = accel
    header = export(client, auth, cal["id"], "c")
    t = accel_inputs()
    raw = model.accel.deterministic(t)
    got = compile_and_run(tmp_path, header, C_MAIN_ACCEL, "\n".join(" ".join(repr(float(v)) for v in r) for r in raw))
    assert got.shape == t.shape
    assert np.all(np.abs(got - t) <= tolerance(cal, t)), np.abs(got - t).max()
    # The compiled correction is the JSON's, to double precision.
    doc = json.loads(export(client, auth, cal["id"], "json"))
    assert np.allclose(got, apply_full(doc["model"]["bias"], doc["model"]["correction_matrix"], raw), rtol=0, atol=1e-12)


def test_c_header_gyro(client, auth, gyro, tmp_path):
    cal, model = gyro
    header = export(client, auth, cal["id"], "c")
    w, f = gyro_inputs()
    has_g = cal.get("g_sensitivity") is not None
    raw = model.gyro.deterministic(w, f)
    main = C_MAIN_GYRO.replace("%s", "f") if has_g else C_MAIN_GYRO.replace("imulab_gyro_correct(m, %s, out)",
                                                                             "imulab_gyro_correct(m, out)")
    stdin = "\n".join(" ".join(repr(float(v)) for v in (*a, *b)) for a, b in zip(raw, f))
    got = compile_and_run(tmp_path, header, main, stdin)
    tol = tolerance(cal, w)
    if has_g:
        tol = tol + 5 * np.abs(f) @ np.asarray(cal["uncertainty"].get("g_sensitivity", np.zeros((3, 3)))).T
        expected = w
    else:  # no g-sensitivity estimated: the correction leaves G f in
        expected = w + np.linalg.solve(np.asarray(cal["matrix"]), (f @ model.gyro.g_sensitivity.T).T).T
    assert np.all(np.abs(got - expected) <= tol), np.abs(got - expected).max()


# --------------------------------------------------------------------------- MicroStrain
def test_microstrain_bytes_parse_back(client, auth, accel):
    from imulab.app.exports.formats import GX3_G, parse_microstrain
    from imulab.devices import gx3

    cal, model = accel
    data = export(client, auth, cal["id"], "microstrain")
    cmds = parse_microstrain(data)
    assert [c.code for c in cmds] == [0xC9, 0xD0]
    for c in cmds:  # the driver's own table agrees on length and confirm bytes
        length, confirm = gx3.COMMANDS[c.code]
        assert len(c.packet) == length and tuple(c.packet[1:3]) == confirm
    assert cmds[1].values == (1,)  # store the accel bias
    assert cmds[0].packet == gx3.cmd_accel_bias(np.asarray(cal["bias"]) / gx3.G)
    bias = np.array(cmds[0].values) * GX3_G  # float32 g -> m/s^2
    assert np.allclose(bias, cal["bias"], rtol=1e-6)
    # The unit subtracts the bias from its output: what is left is the matrix part, M_true t.
    t = accel_inputs()
    out = model.accel.deterministic(t) - bias
    assert np.all(np.abs(out - t @ model.accel.matrix.T) <= tolerance(cal, t, with_matrix=False) + 1e-6)


def test_microstrain_gyro(client, auth, gyro):
    from imulab.app.exports.formats import parse_microstrain

    cal, _ = gyro
    cmds = parse_microstrain(export(client, auth, cal["id"], "microstrain"))
    assert [c.code for c in cmds] == [0xCA, 0xD0] and cmds[1].values == (2,)
    assert np.allclose(cmds[0].values, cal["bias"], rtol=1e-6)


def test_microstrain_applied_by_the_driver_to_a_simulated_gx3(client, auth):
    """The driver sends the file to a simulated GX3-25 (real protocol on a pty); the unit's bias is then gone."""
    pytest.importorskip("serial")
    from imulab.app.exports.formats import parse_microstrain
    from imulab.devices.gx3 import GX3Driver
    from imulab.devices.simulators import SimulatedGX3

    serial = new_unit(client, auth)
    model = sim.ImuModel.gx3_25(21)
    cal, _ = _accel_with_model(client, auth, serial, model)
    data = export(client, auth, cal["id"], "microstrain")
    try:
        gx = SimulatedGX3(model=model).start()
    except OSError as exc:  # no pseudo-terminals in this sandbox
        pytest.skip(f"cannot open a pty for the simulated unit: {exc}")
    try:
        with GX3Driver(gx.port) as drv:
            for c in parse_microstrain(data):
                reply = drv._transact(c.packet, c.code, c.what)
                if c.code == 0xD0:
                    assert int(reply["quantity"]) == 1
        residual = np.asarray(gx.truth()["accel"]["bias"])
    finally:
        gx.close()
    # Left on the unit: bias - written bias = -(estimation error) (+ float32 rounding).
    assert np.all(np.abs(residual) <= 5 * np.asarray(cal["uncertainty"]["bias"]) + 1e-6), residual


def _accel_with_model(client, auth, serial, model, seed=21):
    caps = sim.six_face_captures(model, fs=FS, seconds=SECONDS, rng=np.random.default_rng(seed))
    r = client.post(f"/api/units/{serial}/accel-calibrations",
                    json={"rate_hz": FS, "units": "m/s^2", "faces": {k: v.tolist() for k, v in caps.items()}},
                    headers=auth("fixture"))
    assert r.status_code == 201, r.text
    return r.json(), model


# --------------------------------------------------------------------------- imucal
IMUCAL_KEYS = {"acc_unit", "gyr_unit", "from_acc_unit", "from_gyr_unit", "comment", "K_a", "R_a", "b_a", "K_g", "R_g",
               "K_ga", "b_g", "cal_type", "_format_version"}


def imucal_apply(doc, acc, gyr):
    """imucal's FerrarisCalibrationInfo.calibrate: acc = R_a^-1 K_a^-1 (acc - b_a);
    gyr = R_g^-1 K_g^-1 (gyr - K_ga @ acc_calibrated - b_g)."""
    a = {k: np.asarray(v) for k, v in doc.items() if k.startswith(("K_", "R_", "b_"))}
    acc_c = (np.linalg.inv(a["R_a"]) @ np.linalg.inv(a["K_a"]) @ (acc - a["b_a"]).T).T
    gyr_c = (np.linalg.inv(a["R_g"]) @ np.linalg.inv(a["K_g"]) @ (gyr - acc_c @ a["K_ga"].T - a["b_g"]).T).T
    return acc_c, gyr_c


def test_imucal_accel_round_trip(client, auth, accel):
    cal, model = accel
    doc = json.loads(export(client, auth, cal["id"], "imucal"))
    assert set(doc) == IMUCAL_KEYS and doc["cal_type"] == "Ferraris" and doc["_format_version"] == "2.0.0"
    assert np.allclose(np.linalg.norm(doc["R_a"], axis=1), 1.0)  # Ferraris: R has unit rows, K is diagonal
    assert np.allclose(np.asarray(doc["K_a"]), np.diag(np.diag(doc["K_a"])))
    t = accel_inputs()
    w = np.zeros_like(t)
    acc_c, gyr_c = imucal_apply(doc, model.accel.deterministic(t), w)
    assert np.all(np.abs(acc_c - t) <= tolerance(cal, t)), np.abs(acc_c - t).max()
    assert np.array_equal(gyr_c, w)  # the gyro terms are identity


def test_imucal_gyro_round_trip(client, auth, gyro):
    cal, model = gyro
    doc = json.loads(export(client, auth, cal["id"], "imucal"))
    w, f = gyro_inputs()
    _, gyr_c = imucal_apply(doc, f, model.gyro.deterministic(w, f))
    if cal.get("g_sensitivity") is not None:
        expected = w
        tol = tolerance(cal, w) + 5 * np.abs(f) @ np.asarray(cal["uncertainty"]["g_sensitivity"]).T
    else:
        expected = w + np.linalg.solve(np.asarray(cal["matrix"]), (f @ model.gyro.g_sensitivity.T).T).T
        tol = tolerance(cal, w)
    assert np.all(np.abs(gyr_c - expected) <= tol), np.abs(gyr_c - expected).max()


# --------------------------------------------------------------------------- VectorNav
def parse_vn(text: str):
    regs = {}
    for line in text.splitlines():
        if not line.startswith("$"):
            continue
        body, star, cks = line[1:].partition("*")
        c = 0
        for ch in body.encode():
            c ^= ch
        assert star and int(cks, 16) == c, f"bad checksum in {line}"
        f = body.split(",")
        if f[0] == "VNWRG":
            regs[int(f[1])] = np.array([float(np.float32(x)) for x in f[2:]])
    return regs


def test_vectornav_round_trip(client, auth, accel):
    cal, model = accel
    regs = parse_vn(export(client, auth, cal["id"], "vectornav").decode())
    v = regs[25]
    C, B = v[:9].reshape(3, 3), v[9:]
    t = accel_inputs()
    out = (model.accel.deterministic(t) - B) @ C.T  # VN-100: out = C (meas - B)
    # float32 register values: relative 6e-8 of g on top of the estimation error.
    assert np.all(np.abs(out - t) <= tolerance(cal, t) + 1e-6), np.abs(out - t).max()


# --------------------------------------------------------------------------- Kalibr
def test_kalibr_needs_a_noise_analysis(client, auth, accel):
    cal, _ = accel
    r = client.get(f"/api/calibrations/{cal['id']}/export", params={"format": "kalibr"}, headers=auth())
    assert r.status_code == 422 and "noise" in r.text


def test_kalibr_units_round_trip(client, auth, accel, session_factory):
    """Densities from a noise analysis come out in Kalibr's continuous-time units: simulating
    white noise of the exported density at update_rate gives per-sample sigma density * sqrt(rate),
    and a bias random walk of the exported density gives steps of random_walk / sqrt(rate)."""
    import sqlalchemy as sa

    from imulab.app.analyses.models import NoiseAnalysis
    from imulab.app.units.models import Unit

    cal, _ = accel
    truth = {"accel": {"vrw": [7.8e-4, 8.1e-4, 7.9e-4], "bias_instability": [4e-4] * 3, "random_walk": [3e-5] * 3},
             "gyro": {"arw": [5.2e-4, 5.0e-4, 5.4e-4], "bias_instability": [8.7e-5] * 3, "random_walk": [2e-6] * 3}}
    with session_factory() as s:
        unit_id = s.scalar(sa.select(Unit.id).where(Unit.serial == cal["unit"]))
        s.add(NoiseAnalysis(unit_id=unit_id, status="done", progress=1.0, rate_hz=FS, n_samples=360000, params={},
                            result=truth, created_by="test"))
        s.commit()
    text = export(client, auth, cal["id"], "kalibr").decode()
    k = yaml.safe_load(text)
    assert "CONTINUOUS-TIME" in text and "NOT CARRIED" in text
    assert k["update_rate"] == FS and k["rostopic"]
    assert k["accelerometer_noise_density"] == pytest.approx(max(truth["accel"]["vrw"]), rel=1e-5)
    assert k["gyroscope_noise_density"] == pytest.approx(max(truth["gyro"]["arw"]), rel=1e-5)
    assert k["accelerometer_random_walk"] == pytest.approx(3e-5, rel=1e-5)
    assert k["gyroscope_random_walk"] == pytest.approx(2e-6, rel=1e-5)
    rng = np.random.default_rng(5)
    n = 20000
    for density_key, rw_key in (("accelerometer_noise_density", "accelerometer_random_walk"),
                                ("gyroscope_noise_density", "gyroscope_random_walk")):
        white = sim.SensorModel(white=k[density_key]).measure(np.zeros((n, 3)), k["update_rate"], rng)
        # std of n normal samples: relative spread 1/sqrt(2n) = 0.5 %; 5 of those.
        assert np.std(white) == pytest.approx(k[density_key] * np.sqrt(k["update_rate"]), rel=5 / np.sqrt(2 * n * 3))
        walk = sim.SensorModel(random_walk=k[rw_key]).measure(np.zeros((n, 3)), k["update_rate"], rng)
        steps = np.diff(walk, axis=0)
        assert np.std(steps) == pytest.approx(k[rw_key] / np.sqrt(k["update_rate"]), rel=5 / np.sqrt(2 * n * 3))


# --------------------------------------------------------------------------- signatures
def test_rfc8785_numbers_and_order():
    """RFC 8785 appendix B sample numbers (IEEE-754 hex -> text), and key order by UTF-16 units."""
    import struct

    from imulab.app.signing.service import _jcs_number, canonical_json

    samples = {"0000000000000000": "0", "8000000000000000": "0", "0000000000000001": "5e-324",
               "8000000000000001": "-5e-324", "7fefffffffffffff": "1.7976931348623157e+308",
               "ffefffffffffffff": "-1.7976931348623157e+308", "4340000000000000": "9007199254740992",
               "c340000000000000": "-9007199254740992", "4430000000000000": "295147905179352830000",
               "44b52d02c7e14af5": "9.999999999999997e+22", "44b52d02c7e14af6": "1e+23",
               "44b52d02c7e14af7": "1.0000000000000001e+23", "444b1ae4d6e2ef4e": "999999999999999700000",
               "444b1ae4d6e2ef4f": "999999999999999900000", "444b1ae4d6e2ef50": "1e+21",
               "3eb0c6f7a0b5ed8c": "9.999999999999997e-7", "3eb0c6f7a0b5ed8d": "0.000001",
               "41b3de4355555553": "333333333.3333332", "41b3de4355555554": "333333333.33333325",
               "41b3de4355555555": "333333333.3333333", "41b3de4355555556": "333333333.3333334",
               "41b3de4355555557": "333333333.33333343", "becbf647612f3696": "-0.0000033333333333333333",
               "43143ff3c1cb0959": "1424953923781206.2"}
    for hx, want in samples.items():
        assert _jcs_number(struct.unpack(">d", bytes.fromhex(hx))[0]) == want, hx
    doc = {"\u20ac": 1, "\r": 2, "\U0001f600": 3, "\ufb01": 4, "1": 5, "a": [1.0, None, True, "x\u2028\n"]}
    assert canonical_json(doc).decode() == '{"\\r":2,"1":5,"a":[1,null,true,"x\u2028\\n"],"\u20ac":1,"\U0001f600":3,"\ufb01":4}'
    with pytest.raises(ValueError):
        canonical_json({"x": float("nan")})


def test_canonical_form_matches_javascript():
    """Against an independent implementation: node's JSON.stringify (ECMAScript number format)."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: no ECMAScript reference here (the RFC samples above still ran)")
    import struct

    from imulab.app.signing.service import _jcs_number

    rng = np.random.default_rng(8)
    xs = [struct.unpack(">d", rng.bytes(8))[0] for _ in range(3000)]
    xs += list(rng.uniform(-1, 1, 3000) * 10.0 ** rng.integers(-30, 30, 3000))
    xs = [float(x) for x in xs if np.isfinite(x)]
    js = subprocess.run([node, "-e", "const a=JSON.parse(require('fs').readFileSync(0,'utf8'));"
                                     "process.stdout.write(JSON.stringify(a.map(x=>JSON.stringify(x))))"],
                        input=json.dumps(xs), capture_output=True, text=True, check=True).stdout
    assert [_jcs_number(x) for x in xs] == json.loads(js)


def signing_keys(client, auth):
    key = client.get("/api/signing-key", headers=auth()).json()
    return key, {key["key_id"]: bytes.fromhex(key["public_key_hex"])}


def test_signing_key_is_generated_once(client, auth):
    a = client.get("/api/signing-key", headers=auth("fixture")).json()
    b = client.get("/api/signing-key", headers=auth("admin")).json()
    assert a["key_id"] == b["key_id"] and a["algorithm"] == "Ed25519"
    pem = client.get("/api/signing-key", params={"format": "pem"}, headers=auth()).text
    from imulab.app.signing.service import load_public_key

    assert load_public_key(pem).hex() == a["public_key_hex"]


@pytest.mark.parametrize("fmt", ["json", "yaml", "px4", "ardupilot", "c", "vectornav"])
def test_tampering_is_detected(client, auth, accel, fmt):
    from imulab.app.signing.service import verify_bytes

    cal, _ = accel
    data = export(client, auth, cal["id"], fmt)
    _, keys = signing_keys(client, auth)
    assert verify_bytes(data, keys).valid
    # Change one digit of the first bias value, as someone editing the file would.
    b0 = repr(cal["bias"][0])
    text = data.decode()
    target = next(s for s in (b0, f"{cal['bias'][0]:.9g}") if s in text)
    i = text.index(target) + len(target) - 2
    tampered = text[:i] + ("1" if text[i] != "1" else "2") + text[i + 1:]
    v = verify_bytes(tampered.encode(), keys)
    assert not v.valid and v.code == "tampered", v
    # A signature line cut off is "no signature", not valid.
    if fmt not in ("json", "yaml"):
        cut = text[:text.rindex("imulab-signature")].rsplit("\n", 1)[0] + "\n"
        assert not verify_bytes(cut.encode(), keys).valid


def test_json_signature_is_over_the_canonical_form(client, auth, accel):
    """Re-indenting or reordering a JSON file keeps it valid; changing a value does not."""
    from imulab.app.signing.service import verify_bytes

    cal, _ = accel
    doc = json.loads(export(client, auth, cal["id"], "json"))
    _, keys = signing_keys(client, auth)
    reordered = json.dumps(dict(reversed(list(doc.items()))), separators=(",", ":")).encode()
    assert verify_bytes(reordered, keys).valid
    doc["status"] = "approved"
    assert verify_bytes(json.dumps(doc).encode(), keys).code == "tampered"


def test_verify_endpoint(client, auth, accel):
    cal, _ = accel
    data = export(client, auth, cal["id"], "json")
    r = client.post("/api/exports/verify", content=data, headers={**auth("fixture"),
                                                                   "Content-Type": "application/octet-stream"})
    assert r.status_code == 200 and r.json()["valid"] is True and r.json()["unit"] == cal["unit"]
    bad = data.replace(b'"revision": 1', b'"revision": 7')
    assert bad != data
    r = client.post("/api/exports/verify", content=bad, headers=auth("fixture"))
    assert r.json()["valid"] is False and r.json()["code"] == "tampered"
    r = client.post("/api/exports/verify", content=export(client, auth, cal["id"], "microstrain"), headers=auth())
    assert r.json()["valid"] is False and "no signature" in r.json()["message"]


def test_every_export_is_audited_with_the_file_hash(client, auth, accel):
    import hashlib

    cal, _ = accel
    data = export(client, auth, cal["id"], "px4", role="technician")
    events = client.get("/api/audit", params={"unit": cal["unit"]}, headers=auth("supervisor")).json()
    ev = next(e for e in events if e["action"] == "calibration.export")
    assert ev["detail"]["format"] == "px4" and ev["detail"]["sha256"] == hashlib.sha256(data).hexdigest()
    assert ev["actor"] == "test-technician" and ev["inputs_sha256"] == cal["inputs_sha256"]


def test_draft_exports_say_draft(client, auth, accel):
    cal, _ = accel
    assert "DRAFT" in export(client, auth, cal["id"], "px4").decode()
    client.post(f"/api/calibrations/{cal['id']}/approve", headers=auth("supervisor"))
    text = export(client, auth, cal["id"], "px4").decode()
    assert "DRAFT" not in text and "approved by test-supervisor" in text


def test_unknown_format_is_422(client, auth, accel):
    cal, _ = accel
    r = client.get(f"/api/calibrations/{cal['id']}/export", params={"format": "px5"}, headers=auth())
    assert r.status_code == 422 and "px4" in r.text


# --------------------------------------------------------------------------- imulab verify (CLI)
def _cli_verify(*args):
    return subprocess.run([sys.executable, "-m", "imulab.cli", "verify", *args], capture_output=True, text=True)


def test_imulab_verify_with_key_and_database(fresh_database, tmp_path, capsys):
    from fastapi.testclient import TestClient

    from imulab.app.auth.cli import create_token_cli
    from imulab.app.config import Settings
    from imulab.app.db import upgrade
    from imulab.app.tools.file_verify import run_verify
    from imulab.app.main import create_app

    upgrade(fresh_database)
    token = create_token_cli(fresh_database, role="admin", name="cli-test")
    h = {"Authorization": f"Bearer {token}"}
    with TestClient(create_app(Settings(database_url=fresh_database, jobs_mode="inline"))) as c:
        assert c.post("/api/units", json={"serial": "V-1", "model": "3DM-GX3-25"}, headers=h).status_code == 201
        model = sim.ImuModel.gx3_25(4)
        caps = sim.six_face_captures(model, fs=FS, seconds=SECONDS, rng=np.random.default_rng(4))
        cal = c.post("/api/units/V-1/accel-calibrations", json={"rate_hz": FS, "units": "m/s^2",
                     "faces": {k: v.tolist() for k, v in caps.items()}}, headers=h).json()
        files = {fmt: c.get(f"/api/calibrations/{cal['id']}/export", params={"format": fmt}, headers=h).content
                 for fmt in ("json", "px4", "microstrain")}
        pem = c.get("/api/signing-key", params={"format": "pem"}, headers=h).text
    key = tmp_path / "key.pem"
    key.write_text(pem)
    for fmt, data in files.items():
        (tmp_path / f"f.{fmt}").write_bytes(data)
    (tmp_path / "t.json").write_bytes(files["json"].replace(b'"kind": "accel"', b'"kind": "gyro"'))
    # The console command itself (the CLI calls run_verify) ...
    # (the file is intact but a draft: 3, and it says so)
    r = _cli_verify(str(tmp_path / "f.json"), "--key", str(key))
    assert r.returncode == 3 and "DRAFT" in r.stderr, (r.stdout, r.stderr)
    r = _cli_verify(str(tmp_path / "t.json"), "--database", fresh_database)
    assert r.returncode == 1 and "does NOT match" in r.stderr
    # ... and the other cases in-process.
    assert run_verify(tmp_path / "f.px4", database=fresh_database) == 3
    assert run_verify(tmp_path / "t.json", key=str(key)) == 1
    assert run_verify(tmp_path / "f.microstrain", key=str(key)) == 2
    assert "no signature" in capsys.readouterr().err
    assert run_verify(tmp_path / "missing.json", key=str(key)) == 2
    nowhere = tmp_path / "none" / "imulab.db"
    assert run_verify(tmp_path / "f.json", database=f"sqlite:///{nowhere}") == 2
    assert "no database" in capsys.readouterr().err and not nowhere.parent.exists()


def test_verify_tells_current_from_draft_and_superseded(fresh_database, tmp_path, capsys):
    """Intact is not enough: 0 only for the approved revision in force, 3 for a draft or a superseded one."""
    from fastapi.testclient import TestClient

    from imulab.app.auth.cli import create_token_cli
    from imulab.app.config import Settings
    from imulab.app.db import upgrade
    from imulab.app.tools.file_verify import run_verify
    from imulab.app.main import create_app

    upgrade(fresh_database)
    h = {"Authorization": f"Bearer {create_token_cli(fresh_database, role='admin', name='cli-test')}"}
    files = {}
    with TestClient(create_app(Settings(database_url=fresh_database, jobs_mode="inline"))) as c:
        assert c.post("/api/units", json={"serial": "V-2", "model": "3DM-GX3-25"}, headers=h).status_code == 201
        ids = []
        for seed in (5, 6):
            caps = sim.six_face_captures(sim.ImuModel.gx3_25(seed), fs=FS, seconds=SECONDS,
                                         rng=np.random.default_rng(seed))
            cal = c.post("/api/units/V-2/accel-calibrations", json={"rate_hz": FS, "units": "m/s^2",
                         "faces": {k: v.tolist() for k, v in caps.items()}}, headers=h).json()
            ids.append(cal["id"])
            for fmt in ("json", "px4"):
                files[(len(ids), "draft", fmt)] = c.get(f"/api/calibrations/{cal['id']}/export",
                                                        params={"format": fmt}, headers=h).content
            assert c.post(f"/api/calibrations/{cal['id']}/approve", headers=h).status_code == 200
            for fmt in ("json", "px4"):
                files[(len(ids), "approved", fmt)] = c.get(f"/api/calibrations/{cal['id']}/export",
                                                           params={"format": fmt}, headers=h).content
        web = {k: c.post("/api/exports/verify", content=v, headers=h).json()["standing"] for k, v in files.items()}
    for k, data in files.items():
        (tmp_path / f"{k[0]}-{k[1]}.{k[2]}").write_bytes(data)
    want = {(1, "draft"): 3, (1, "approved"): 3, (2, "draft"): 0, (2, "approved"): 0}
    for (rev, exported_as, fmt), _ in files.items():
        code = run_verify(tmp_path / f"{rev}-{exported_as}.{fmt}", database=fresh_database)
        out = capsys.readouterr()
        # Revision 1 is superseded by 2; a draft export of revision 2 is now the approved one in force.
        assert code == want[(rev, exported_as)], (rev, exported_as, fmt, out)
        assert ("SUPERSEDED" in out.err) == (rev == 1)
        assert web[(rev, exported_as, fmt)]["verdict"] == ("superseded" if rev == 1 else "current")
        assert web[(rev, exported_as, fmt)]["calibration_id"] == ids[rev - 1]
        # A superseded file names the revision in force (the Verify page links it).
        in_force = (ids[1], 2) if rev == 1 else (None, None)
        assert (web[(rev, exported_as, fmt)]["in_force_id"], web[(rev, exported_as, fmt)]["in_force_revision"]) == in_force
        assert (f"revision 2 (calibration #{ids[1]}) is approved and in force" in out.err) == (rev == 1), out.err


def test_kalibr_from_a_real_noise_analysis(client, auth, accel):
    """Through the noise-analysis API: the calibration's Kalibr file carries the analysis's own reading."""
    cal, model = accel
    fs, n = 20.0, 6000  # 5 minutes: white noise resolved, random walks as upper bounds (noted in the file)
    a, g = sim.static_capture(model, np.eye(3), fs, n / fs, np.random.default_rng(9))
    r = client.post(f"/api/units/{cal['unit']}/noise-analyses",
                    json={"rate_hz": fs, "accel_units": "m/s^2", "gyro_units": "rad/s",
                          "samples": np.hstack([a, g]).tolist()}, headers=auth("fixture"))
    assert r.status_code == 201, r.text
    text = export(client, auth, cal["id"], "kalibr").decode()
    k = yaml.safe_load(text)
    ref = client.get(f"/api/noise-analyses/{r.json()['id']}/export", params={"format": "kalibr"}, headers=auth())
    if ref.status_code == 200:  # the noise helper's own export, when present: the same numbers
        mine = yaml.safe_load(ref.text)
        for key in ("accelerometer_noise_density", "gyroscope_noise_density"):
            assert k[key] == pytest.approx(mine[key], rel=1e-5)
    # The Allan deviation at tau = 1 s from 300 s has ~300 clusters: relative sigma ~ 1/sqrt(2 * 300) = 4 %;
    # 5 sigma is 20 %, and taking the worst of three axes adds about one sigma: 25 %.
    assert k["accelerometer_noise_density"] == pytest.approx(80e-6 * earth.G0, rel=0.25)
    assert k["update_rate"] == fs


def test_signing_key_encrypted_with_a_passphrase(monkeypatch, session_factory):
    """IMULAB_SIGNING_KEY_PASSPHRASE at generation encrypts the stored private key; without it the
    server refuses to sign (503 with the fix) rather than failing obscurely."""
    from imulab.app.signing import service as signing
    from imulab.app.signing.models import SigningKey

    monkeypatch.setenv(signing.PASSPHRASE_ENV, "lab vault passphrase")
    row = signing.generate_key_row()
    assert row.encrypted and "ENCRYPTED PRIVATE KEY" in row.private_key_pem
    with session_factory() as s:
        for old in s.query(SigningKey).all():  # the test transaction's keys, retired for this test
            old.retired_at = old.created_at
        s.add(row)
        s.flush()
        signer = signing.get_signer(s)
        assert signer.key_id == row.key_id
        doc = signing.sign_document({"a": 1}, signer)
        assert signing.verify_document(doc, {row.key_id: bytes(row.public_key)}).valid
        monkeypatch.delenv(signing.PASSPHRASE_ENV)
        with pytest.raises(signing.SigningKeyUnavailable, match="PASSPHRASE"):
            signing.get_signer(s)
        s.rollback()


def test_kalibr_update_rate_is_the_nominal_rate(client, auth, accel):
    """A 200 Hz stream measured at 199.681 Hz (a clock 0.16 % off) is exported as update_rate 200, the
    measured rate kept in a comment; a rate far from a whole Hz stays as measured."""
    cal, model = accel
    fs = 199.681
    a, g = sim.static_capture(model, np.eye(3), fs, 6000 / fs, np.random.default_rng(5))
    r = client.post(f"/api/units/{cal['unit']}/noise-analyses",
                    json={"rate_hz": fs, "accel_units": "m/s^2", "gyro_units": "rad/s",
                          "samples": np.hstack([a, g]).tolist()}, headers=auth("fixture"))
    assert r.status_code == 201, r.text
    text = export(client, auth, cal["id"], "kalibr").decode()
    assert yaml.safe_load(text)["update_rate"] == 200 and "measured 199.681 Hz" in text
    ref = client.get(f"/api/noise-analyses/{r.json()['id']}/export", params={"format": "kalibr"}, headers=auth())
    assert ref.status_code == 200 and yaml.safe_load(ref.text)["update_rate"] == 200


def test_kalibr_without_a_noise_analysis_says_any_static_record_will_do(client, auth, accel):
    cal, _ = accel
    r = client.get(f"/api/calibrations/{cal['id']}/export", params={"format": "kalibr"}, headers=auth())
    assert r.status_code == 422 and "Any static record gives the file" in r.text, r.text
