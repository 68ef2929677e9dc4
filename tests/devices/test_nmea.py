"""NMEA GPS: sentence decoding, bad lines, log parsing, the simulated receiver over a pty."""

from __future__ import annotations

import datetime as dt
import math
import time

import numpy as np
import pytest

from imulab.core.errors import InputError
from imulab.devices import nmea

GOOD = "$GPRMC,225446,A,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E*68"  # formats.md


def test_known_good_sentence():
    f = nmea.NmeaDecoder().decode(GOOD, t=3.5)
    assert f.valid and f.status == "A" and f.sentence == "RMC"
    assert f.utc == dt.datetime(1994, 11, 19, 22, 54, 46, tzinfo=dt.timezone.utc)
    assert f.lat_deg == pytest.approx(49 + 16.45 / 60, abs=1e-12)
    assert f.lon_deg == pytest.approx(-(123 + 11.12 / 60), abs=1e-12)
    assert f.speed_m_s == pytest.approx(0.5 * 1852 / 3600, abs=1e-12)
    assert f.course_deg == 54.7
    c = math.radians(54.7)
    np.testing.assert_allclose(f.velocity_ne, (f.speed_m_s * math.cos(c), f.speed_m_s * math.sin(c)))
    assert f.t == 3.5 and math.isnan(f.alt_m)


def test_bad_lines_never_become_fixes_and_are_counted():
    d = nmea.NmeaDecoder()
    bad_checksum = GOOD[:-2] + "69"
    status_v = nmea.format_sentence("GPRMC,225446,V,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E")
    mode_n = nmea.format_sentence("GPRMC,225446,A,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E,N")
    cut = GOOD[:30]
    no_checksum = GOOD[:-3]
    garbled = "$GPR\xffMC,12"
    for line in (bad_checksum, status_v, mode_n, cut, no_checksum, garbled, "", "hello"):
        assert d.decode(line) is None
    c = d.counts
    assert (c.bad_checksum, c.invalid, c.fixes) == (1, 2, 0)
    assert c.malformed == 5  # cut, no checksum, garbled, empty, no '$'
    assert c.lines == 8
    # A cut line that runs into the next sentence: the next one still decodes.
    f = d.decode(cut + GOOD)
    assert f is not None and f.valid and d.counts.malformed == 6
    # On request, invalid fixes come out flagged.
    f = nmea.NmeaDecoder(include_invalid=True).decode(status_v)
    assert f is not None and not f.valid and f.status == "V"


def test_gga_altitude_joins_the_rmc_of_the_same_second():
    g = nmea.SimulatedGps(nmea.straight_line(46.0, 7.0, 400.0, (3.0, 4.0, -1.0)),
                          start_utc=dt.datetime(2024, 5, 1, 12, 0, 0, tzinfo=dt.timezone.utc))
    gga, rmc = g.sentences(10.0)
    d = nmea.NmeaDecoder()
    assert d.decode(gga) is None and d.decode(rmc) is not None
    f = nmea.NmeaDecoder()
    f.decode(gga)
    fix = f.decode(rmc)
    assert fix.alt_m == pytest.approx(410.0, abs=0.05)
    assert (fix.quality, fix.satellites) == (1, 9)
    assert fix.utc == dt.datetime(2024, 5, 1, 12, 0, 10, tzinfo=dt.timezone.utc)
    np.testing.assert_allclose(fix.velocity_ne, (3.0, 4.0), atol=0.01)  # knots to 3 decimals
    exp = nmea.straight_line(46.0, 7.0, 400.0, (3.0, 4.0, -1.0))(10.0)
    assert fix.lat_deg == pytest.approx(exp[0], abs=1e-4 / 60) and fix.lon_deg == pytest.approx(exp[1], abs=1e-4 / 60)


def test_parse_log():
    g = nmea.SimulatedGps(nmea.stationary(10.0, 20.0, 5.0))
    pairs = []
    for k in range(5):
        for s in g.sentences(float(k)):
            pairs.append([k + 0.25, s])
    pairs.insert(3, [1.3, GOOD[:-2] + "00"])
    pairs.append([9.0, GOOD[:25]])
    log = nmea.parse_log(pairs)
    assert len(log) == 5
    np.testing.assert_allclose(log.t, np.arange(5) + 0.25)
    np.testing.assert_allclose(log.lat_deg, 10.0)
    np.testing.assert_allclose(log.alt_m, 5.0)
    assert log.counts.bad_checksum == 1 and log.counts.malformed == 1
    assert log.to_dict()["counts"]["fixes"] == 5
    with pytest.raises(InputError, match=r"nmea\[1\]"):
        nmea.parse_log([[0.0, GOOD], ["x"]])


def test_simulated_gps_on_a_pty(tmp_path):
    link = str(tmp_path / "gps")
    with nmea.SimulatedGps(nmea.stationary(46.5, 6.6, 400.0), link=link, rate_hz=10.0, noise_m=2.0, seed=4) as g:
        with nmea.NmeaReader(link) as r:
            fixes = []
            end = time.monotonic() + 0.45
            g.corrupt_next(1)
            g.cut_next(1)
            while time.monotonic() < end:
                fixes += r.read_fixes(0.05)
            g.unplug()
            with pytest.raises(Exception):
                for _ in range(20):
                    r.read_fixes(0.05)
            g.replug()
    assert len(fixes) >= 2 and all(f.valid for f in fixes)
    # 2 m noise on 46.5 deg: a few 1e-5 deg.
    assert all(abs(f.lat_deg - 46.5) < 1e-3 and abs(f.alt_m - 400.0) < 20 for f in fixes if not math.isnan(f.alt_m))
    c = r.counts
    assert c.bad_checksum + c.malformed >= 2  # the corrupted and the cut sentence
