"""imulab.core.detect without the app: the rules, in plain labels or in the words given."""

from __future__ import annotations

import numpy as np

from imulab.core import detect


def _still(up, n=400, seed=0):
    rng = np.random.default_rng(seed)
    return np.tile(up, (n, 1)) + rng.normal(0, 0.01, (n, 3)), rng.normal(0, 0.001, (n, 3))


def test_face_rules_with_plain_and_given_words():
    a, g = _still([0.0, 9.8, 0.0])  # +y up
    assert detect.status("six-face", {"face": "+y", "label": "+y up"}, a, g).ok
    st = detect.status("six-face", {"face": "+x", "label": "+x up"}, a, g)
    assert not st.ok and "The data show +y up (+y up)" in st.message
    words = detect.Wording(faces={"+y": "on its left side", "+x": "nose up"})
    st = detect.status("six-face", {"face": "+x", "label": "+x up"}, a, g, wording=words)
    assert "(on its left side); this step needs +x up (nose up)" in st.message


def test_table_rule_names_the_direction():
    a, _ = _still([0.0, 0.0, -9.8])
    omega = 2 * np.pi * 6.0 / 60.0  # 6 rpm; level: up is -z in the sensor frame, ccw = +Omega u
    g = np.tile([0.0, 0.0, omega], (400, 1))  # turning cw
    case = {"roll_deg": 0.0, "pitch_deg": 0.0, "rpm": 6.0, "direction": "ccw"}
    st = detect.status("rate-table", {"case": case, "label": "c"}, a, g)
    assert not st.ok and "turns cw" in st.message
    st = detect.status("rate-table", {"case": case, "label": "c"}, a, g,
                       wording=detect.Wording(directions={"cw": "clockwise", "ccw": "counter-clockwise"}))
    assert "turns clockwise" in st.message and "counter-clockwise" in st.message
    checks, _ = detect.step_checks("rate-table", {"case": case, "label": "c"}, a, -g)
    assert detect.passed(checks), checks
