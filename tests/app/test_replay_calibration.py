"""Replays of raw data with the unit's approved calibration applied (issue 15)."""

from __future__ import annotations

import numpy as np

from tests.app.test_records import approve, calibrate, new_unit
from tests.app.test_replays_api import drive  # noqa: F401  (the simulated drive fixture)


def test_apply_inverts_the_error_models():
    """measured = b + M true (+ G f for the gyro) is undone exactly (docs/conventions.md)."""
    from imulab.app.replays.calibration import apply

    rng = np.random.default_rng(7)
    n = 500
    f, w = rng.normal(0, 9.8, (n, 3)), rng.normal(0, 0.5, (n, 3))
    ba, bg = rng.normal(0, 0.05, 3), rng.normal(0, 1e-3, 3)
    ma, mg = np.eye(3) + rng.normal(0, 2e-3, (3, 3)), np.eye(3) + rng.normal(0, 2e-3, (3, 3))
    gs = rng.normal(0, 1e-4, (3, 3))
    raw = np.column_stack([np.arange(n) / 100.0, ba + f @ ma.T, bg + w @ mg.T + f @ gs.T])
    cal = {"accel": {"bias": ba.tolist(), "matrix": ma.tolist()},
           "gyro": {"bias": bg.tolist(), "matrix": mg.tolist(), "g_sensitivity": gs.tolist()}}
    out = apply(raw, cal)
    assert np.allclose(out[:, 1:4], f, atol=1e-12) and np.allclose(out[:, 4:7], w, atol=1e-12)
    assert np.array_equal(out[:, 0], raw[:, 0]) and apply(raw, None) is raw


def test_a_replay_applies_the_units_approved_calibration(client, auth, drive):  # noqa: F811
    serial = new_unit(client, auth)
    body = drive.to_request(with_yaw=True)
    r = client.post("/api/replays", json={**body, "unit": serial, "apply_calibration": True}, headers=auth())
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "apply_calibration", r.text
    assert "no approved" in r.text

    cal = calibrate(client, auth, serial)
    assert approve(client, auth, cal["id"], "admin").status_code == 200
    # The drive as this unit's accelerometers would have reported it: measured = b + M f.
    true = np.array(body["imu"]["samples"])
    raw = true.copy()
    raw[:, 1:4] = np.asarray(cal["bias"]) + true[:, 1:4] @ np.asarray(cal["matrix"]).T
    raw_body = {**body, "imu": {**body["imu"], "samples": raw.tolist()}, "unit": serial}

    fixed = client.post("/api/replays", json={**raw_body, "apply_calibration": True}, headers=auth())
    assert fixed.status_code == 201, fixed.text
    assert fixed.json()["params"]["calibration"]["accel"]["id"] == cal["id"]
    ref = client.post("/api/replays", json=body, headers=auth()).json()  # the true samples
    plain = client.post("/api/replays", json=raw_body, headers=auth()).json()  # raw, uncorrected
    end = lambda res: np.array([res["solutions"]["ins"][k][-1] for k in ("lat_deg", "lon_deg")])  # noqa: E731
    assert np.allclose(end(fixed.json()), end(ref), rtol=0, atol=1e-9)
    assert not np.allclose(end(plain), end(ref), rtol=0, atol=1e-6)  # the bias alone drifts it away
