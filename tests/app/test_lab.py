"""Lab settings: the four-eyes approval rule (on by default), certificate branding stored safely
and escaped, and recalibration due dates with the overdue list."""

from __future__ import annotations

import base64
import struct
import zlib
from datetime import timedelta

import pytest

from tests.app.test_procedures import Api, api, bench  # noqa: F401  (fixtures: a simulated bench)
from tests.app.test_records import approve, calibrate, new_unit

FOUR_EYES = "IMULAB_APPROVAL_FOUR_EYES"


def png_bytes(w=2, h=1) -> bytes:
    """A valid tiny PNG (no imaging library needed)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = b"".join(b"\x00" + b"\xff\x00\x00" * w for _ in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def data_url(raw: bytes, kind="image/png") -> str:
    return f"data:{kind};base64,{base64.b64encode(raw).decode()}"


@pytest.fixture()
def four_eyes(monkeypatch):
    monkeypatch.delenv(FOUR_EYES, raising=False)  # the product's default


# --------------------------------------------------------------------------- four eyes
def test_four_eyes_is_the_default_and_refuses_self_approval(client, auth, unit, four_eyes):
    lab = client.get("/api/lab", headers=auth("technician")).json()
    assert lab["four_eyes"] is True and lab["four_eyes_source"] == "default"
    cal = calibrate(client, auth, unit, role="supervisor")
    r = approve(client, auth, cal["id"], "supervisor")
    assert r.status_code == 403, r.text
    assert "Another person must approve" in r.json()["detail"] and "test-supervisor" in r.json()["detail"]
    assert client.get(f"/api/calibrations/{cal['id']}", headers=auth()).json()["status"] == "draft"
    r = approve(client, auth, cal["id"], "admin")  # a second person
    assert r.status_code == 200 and r.json()["approved_by"] == "test-admin"


def test_four_eyes_is_a_lab_setting(client, auth, unit, four_eyes):
    assert client.patch("/api/lab", json={"four_eyes": False}, headers=auth("supervisor")).status_code == 403
    r = client.patch("/api/lab", json={"four_eyes": False}, headers=auth("admin"))
    assert r.status_code == 200 and r.json()["four_eyes"] is False and r.json()["four_eyes_source"] == "setting"
    cal = calibrate(client, auth, unit, role="supervisor")
    assert approve(client, auth, cal["id"], "supervisor").status_code == 200
    audit = client.get("/api/audit", headers=auth("admin")).json()
    assert any(e["action"] == "lab.settings" and e["actor"] == "test-admin" for e in audit)
    # null puts it back to the default (on)
    assert client.patch("/api/lab", json={"four_eyes": None}, headers=auth("admin")).json()["four_eyes"] is True


def test_four_eyes_counts_who_ran_the_procedure(api, monkeypatch):  # noqa: F811
    monkeypatch.delenv(FOUR_EYES, raising=False)
    serial = api.unit()
    sup = Api(api.c, api.tokens, role="supervisor")
    pid = sup.create(serial).json()["id"]  # the supervisor runs the procedure ...
    sup.run_to_end(pid)
    done = api.act(pid, "accept")  # ... and the fixture's token stores it
    cal_id = done["calibration_id"]
    r = api.c.post(f"/api/calibrations/{cal_id}/approve", headers=api.h("supervisor"))
    assert r.status_code == 403 and "ran its procedure" in r.json()["detail"], r.text


# --------------------------------------------------------------------------- branding
def test_branding_is_validated_stored_and_escaped_on_the_certificate(client, auth, unit):
    evil = '<script>alert(1)</script>"><img src=x onerror=alert(2)>'
    body = {"lab_name": "Acme Inertial Lab " + evil, "accreditation": "DAkkS D-K-12345-01-00",
            "signatory": "Dr. Q. Signer", "address": "1 Gyro Way"}
    r = client.patch("/api/lab", json=body, headers=auth("admin"))
    assert r.status_code == 200, r.text
    assert client.patch("/api/lab", json={"lab_name": "two\nlines"}, headers=auth("admin")).status_code == 422
    r = client.patch("/api/lab", json={"lab": "x"}, headers=auth("admin"))
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "lab"
    png = png_bytes()
    assert client.put("/api/lab/logo", json={"image": data_url(png)}, headers=auth("admin")).json()["has_logo"]
    for bad, why in [(data_url(b"<svg onload=alert(1)>", "image/png"), "PNG or JPEG"),
                     ("data:image/png;base64,@@@", "damaged"), ("http://example.com/logo.png", "data URL"),
                     (data_url(b"\x89PNG\r\n\x1a\n" + bytes(260 * 1024)), "at most 256 KiB")]:
        r = client.put("/api/lab/logo", json={"image": bad}, headers=auth("admin"))
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "image" and why in r.text, r.text
    r = client.get("/api/lab/logo", headers=auth("technician"))
    assert r.status_code == 200 and r.content == png and r.headers["content-type"] == "image/png"

    cal = calibrate(client, auth, unit)
    cert = client.get(f"/api/calibrations/{cal['id']}/certificate", headers=auth()).text
    assert "Acme Inertial Lab &lt;script&gt;alert(1)&lt;/script&gt;&#34;&gt;&lt;img" in cert  # markupsafe writes " as &#34;
    assert "<script>alert(1)" not in cert and "onerror=alert(2)>" not in cert
    assert "Accreditation: DAkkS D-K-12345-01-00" in cert and "Authorised signatory: Dr. Q. Signer" in cert
    assert f'<img class="logo" src="{data_url(png)}"' in cert

    assert client.delete("/api/lab/logo", headers=auth("admin")).json()["has_logo"] is False
    assert client.get("/api/lab/logo", headers=auth()).status_code == 404
    assert 'class="logo"' not in client.get(f"/api/calibrations/{cal['id']}/certificate", headers=auth()).text


# --------------------------------------------------------------------------- due dates
def test_due_dates_per_model_and_the_overdue_list(client, auth, session_factory):
    from imulab.app.db import utcnow
    from imulab.app.lab import service

    done, never, other = new_unit(client, auth), new_unit(client, auth), new_unit(client, auth, model="ADIS16470")
    cal = calibrate(client, auth, done)
    assert approve(client, auth, cal["id"], "admin").status_code == 200
    cal2 = calibrate(client, auth, other)
    assert approve(client, auth, cal2["id"], "admin").status_code == 200
    r = client.patch("/api/lab", json={"model_recalibration_days": {"ADIS16470": 90}}, headers=auth("admin"))
    assert r.status_code == 200 and r.json()["recalibration_days"] == 365

    rows = {u["serial"]: u for u in client.get("/api/recalibration-due", headers=auth()).json()}
    assert rows[never]["state"] == "never" and rows[never]["calibrations"] == []
    d = rows[done]
    assert d["state"] == "ok" and d["interval_days"] == 365 and d["days_left"] in (364, 365)
    assert d["calibrations"][0]["calibration_id"] == cal["id"] and d["calibrations"][0]["kind"] == "accel"
    assert rows[other]["interval_days"] == 90 and rows[other]["days_left"] in (89, 90)
    soon = {u["serial"] for u in client.get("/api/recalibration-due", params={"within_days": 100},
                                            headers=auth()).json()}
    assert never in soon and other in soon and done not in soon
    assert client.get("/api/recalibration-due", params={"within_days": -1}, headers=auth()).status_code == 422

    with session_factory() as s:  # 100 days on: the 90-day model is overdue, first in the list
        later = service.due_units(s, within_days=service.DUE_SOON_DAYS, now=utcnow() + timedelta(days=100))
    mine = [u for u in later if u.serial in (done, never, other)]
    assert [u.serial for u in mine][:1] == [other] and mine[0].state == "overdue" and mine[0].days_left < 0
    assert done not in [u.serial for u in mine]
