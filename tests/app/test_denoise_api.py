"""POST /api/denoise against scipy and with bad input."""

import numpy as np
import pytest
from scipy import signal as sps


def noisy(n=2000, fs=200.0, seed=0):
    t = np.arange(n) / fs
    clean = np.sin(2 * np.pi * 1.0 * t) + 0.5 * np.sin(2 * np.pi * 3.0 * t)
    return clean, clean + np.random.default_rng(seed).normal(0, 0.5, n)


def test_butterworth_causal_equals_lfilter(client, auth):
    clean, x = noisy()
    r = client.post("/api/denoise", json={"rate_hz": 200.0, "signal": x.tolist(), "method": "butterworth", "order": 2,
                                          "cutoff_hz": 10.0, "zero_phase": False}, headers=auth())
    assert r.status_code == 200, r.text
    b, a = sps.butter(2, 10.0, fs=200.0)
    assert np.allclose(r.json()["filtered"], sps.lfilter(b, a, x), atol=1e-12)
    assert r.json()["delay_s"] > 0


def test_zero_phase_equals_filtfilt_and_clean_snr(client, auth):
    clean, x = noisy()
    r = client.post("/api/denoise", json={"rate_hz": 200.0, "signal": x.tolist(), "method": "butterworth", "order": 2,
                                          "cutoff_hz": 10.0, "zero_phase": True, "clean": clean.tolist()},
                    headers=auth()).json()
    b, a = sps.butter(2, 10.0, fs=200.0)
    assert np.allclose(r["filtered"], sps.filtfilt(b, a, x), atol=1e-9)
    assert r["snr_out_db"] > r["snr_in_db"] + 5


def test_wavelet(client, auth):
    clean, x = noisy()
    r = client.post("/api/denoise", json={"rate_hz": 200.0, "signal": x.tolist(), "method": "wavelet", "wavelet": "sym8",
                                          "threshold": "soft", "clean": clean.tolist()}, headers=auth())
    assert r.status_code == 200, r.text
    assert r.json()["snr_out_db"] > r.json()["snr_in_db"]


@pytest.mark.parametrize("extra, field", [
    ({"method": "butterworth", "order": 2, "cutoff_hz": 150.0}, "cutoff_hz"),
    ({"method": "butterworth", "order": 99, "cutoff_hz": 10.0}, "order"),
    ({"method": "wavelet", "wavelet": "nope7"}, "wavelet"),
    ({"method": "wavelet", "wavelet": "db4", "threshold": "medium"}, "threshold"),
    ({"method": "median"}, "method"),
])
def test_bad_input(client, auth, extra, field):
    _, x = noisy(400)
    r = client.post("/api/denoise", json={"rate_hz": 200.0, "signal": x.tolist(), **extra}, headers=auth())
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["field"] == field


def test_compare_wavelets_with_and_without_reference(client, auth):
    clean, x = noisy(2048)
    r = client.post("/api/denoise/compare-wavelets", json={"rate_hz": 200.0, "signal": x.tolist(),
                                                           "clean": clean.tolist(), "families": ["db4", "sym8"]},
                    headers=auth())
    assert r.status_code == 200, r.text
    rows = r.json()["rows"]
    assert [row["wavelet"] for row in rows] == ["db4", "sym8"]
    assert all(row["snr_db"] > r.json()["input_snr_db"] for row in rows)
    r = client.post("/api/denoise/compare-wavelets", json={"rate_hz": 200.0, "signal": x.tolist(),
                                                           "families": ["db4", "nope"]}, headers=auth())
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "wavelet"
    r = client.post("/api/denoise/compare-wavelets", json={"rate_hz": 200.0, "signal": x.tolist(),
                                                           "families": ["sym8"]}, headers=auth())
    assert r.status_code == 200 and r.json()["rows"][0]["noise_reduction_db"] > 0.5
