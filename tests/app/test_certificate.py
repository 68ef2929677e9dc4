"""The printable certificate: its content, rendered in headless Chromium (screen and print media),
and the PDF the server prints with Chromium (its text read back from the PDF's own streams)."""

from __future__ import annotations

import hashlib
import re
import uuid
import zlib

import numpy as np
import pytest

from imulab.core import earth, sim

CHROMIUM = "/usr/bin/chromium"
LAT, ALT = 48.1374, 520.0
EVIL = "<script>alert('x')</script> cube S/N 12"


@pytest.fixture(autouse=True)
def fast_hashes(monkeypatch):
    from argon2 import PasswordHasher

    from imulab.app.users import service

    monkeypatch.setattr(service, "_hasher", PasswordHasher(time_cost=1, memory_cost=8192, parallelism=1))


def need_chromium():
    import os

    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"{CHROMIUM} is missing: the certificate cannot be rendered here (make chromium installs it)")


@pytest.fixture()
def draft(client, auth):
    serial = f"CERT-{uuid.uuid4().hex[:6]}"
    client.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=auth("fixture"))
    model = sim.ImuModel.gx3_25(3)
    g = earth.gravity_vendor(LAT, ALT)
    caps = sim.six_face_captures(model, fs=100.0, seconds=2.0, rng=np.random.default_rng(3), gravity=g)
    r = client.post(f"/api/units/{serial}/accel-calibrations",
                    json={"rate_hz": 100.0, "units": "m/s^2", "latitude_deg": LAT, "altitude_m": ALT,
                          "faces": {k: v.tolist() for k, v in caps.items()}}, headers=auth("technician"))
    assert r.status_code == 201, r.text
    cal = r.json()
    r = client.patch(f"/api/calibrations/{cal['id']}", json={"temperature_c": 22.5, "equipment": [EVIL, "level table"],
                                                             "procedure": "SOP-IMU-6F rev B", "location": "lab 2"},
                     headers=auth("technician"))
    assert r.status_code == 200
    return r.json()


@pytest.fixture()
def approved(app, client, auth, draft):
    """Approved in a browser session by a supervisor with a display name."""
    from fastapi.testclient import TestClient

    client.post("/api/users", json={"username": "sam", "role": "supervisor", "password": "a supervisor passphrase",
                                    "display_name": "Sam Supervisor"}, headers=auth("admin"))
    with TestClient(app) as browser:
        csrf = browser.post("/api/session", json={"username": "sam", "password": "a supervisor passphrase"}).json()
        r = browser.post(f"/api/calibrations/{draft['id']}/approve", json={"comment": "within limits"},
                         headers={"X-CSRF-Token": csrf["csrf_token"]})
    assert r.status_code == 200, r.text
    return r.json()


def certificate(client, auth, cal_id, **params):
    r = client.get(f"/api/calibrations/{cal_id}/certificate", params=params, headers=auth("technician"))
    assert r.status_code == 200, r.text
    return r


def test_html_certificate_has_what_a_lab_certificate_needs(client, auth, approved):
    r = certificate(client, auth, approved["id"])
    assert r.headers["content-type"].startswith("text/html")
    html = r.text
    assert "@media print" in html and "@page" in html  # a print stylesheet
    g = approved["conditions"]["gravity"]
    for text in (approved["unit"], "3DM-GX3-25", "Six-face static method", "SOP-IMU-6F rev B", "level table",
                 f"{g:.8g} m/s^2", "normal-gravity model from latitude and altitude", f"{LAT:.6f} deg",
                 f"{ALT:.1f} m", "22.5 degC", "lab 2", "U (k=2)", "PASSED", "Sam Supervisor (sam, supervisor)",
                 "within limits", approved["inputs_sha256"], "IMULAB-" + approved["unit"] + "-ACCEL-R1"):
        assert text in html, text
    bias_x = f"{approved['bias'][0]:.7g}"
    assert bias_x in html
    assert "<script>alert" not in html and "&lt;script&gt;alert" in html  # user text is escaped
    events = client.get("/api/audit", params={"unit": approved["unit"]}, headers=auth("supervisor")).json()
    ev = next(e for e in events if e["action"] == "calibration.certificate")
    assert ev["detail"]["sha256"] == hashlib.sha256(r.content).hexdigest() and ev["detail"]["format"] == "html"


def test_draft_certificate_says_so(client, auth, draft):
    html = certificate(client, auth, draft["id"]).text
    assert "DRAFT" in html and "Not approved" in html and 'class="watermark"' in html


def test_certificate_renders_in_chromium(client, auth, approved, tmp_path):
    need_chromium()
    from playwright.sync_api import sync_playwright

    html = certificate(client, auth, approved["id"]).text
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--no-first-run"])
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 1400})
            requests = []
            page.on("request", lambda req: requests.append(req.url))
            page.set_content(html, wait_until="load")
            text = page.inner_text("body")
            for needle in ("Calibration certificate", approved["unit"], "Local gravity", "Latitude", "Temperature",
                           "22.5 degC", "PASSED", "Sam Supervisor", "Print"):
                assert needle in text, needle
            assert page.is_visible("text=Print")
            rows = page.locator("table").first.locator("tbody tr").count()
            assert rows >= 8  # bias, scale, 3 misalignment rows, 3 matrix rows (+ friendly lines)
            page.emulate_media(media="print")
            assert not page.is_visible(".toolbar")  # the print stylesheet hides the button
            page.screenshot(path=str(tmp_path / "certificate-print.png"), full_page=True)
            pdf = page.pdf(prefer_css_page_size=True)
            assert pdf.startswith(b"%PDF")
            assert [u for u in requests if not u.startswith(("about:", "data:"))] == []  # self-contained
        finally:
            browser.close()


# --------------------------------------------------------------------------- PDF
def pdf_text(pdf: bytes) -> str:
    """The text of a PDF as Chromium writes it (Type0 fonts, Identity-H, ToUnicode CMaps, Flate streams)."""
    objs = {int(n): body for n, body in re.findall(rb"(?<![0-9])(\d+) 0 obj\s*(.*?)endobj", pdf, re.S)}

    def stream(n):
        head, _, rest = objs[n].partition(b"stream")
        data = re.match(rb"\r?\n(.*)\r?\nendstream", rest, re.S).group(1)
        return zlib.decompress(data) if b"/FlateDecode" in head else data

    def cmap(n):
        text = stream(n).decode("latin-1")
        mapping = {}
        for block in re.findall(r"beginbfchar(.*?)endbfchar", text, re.S):
            for src, dst in re.findall(r"<([0-9A-Fa-f]+)>\s*<([0-9A-Fa-f]+)>", block):
                mapping[int(src, 16)] = bytes.fromhex(dst).decode("utf-16-be")
        for block in re.findall(r"beginbfrange(.*?)endbfrange", text, re.S):
            for lo, hi, dst in re.findall(r"<([0-9A-Fa-f]+)>\s*<([0-9A-Fa-f]+)>\s*<([0-9A-Fa-f]+)>", block):
                for k, code in enumerate(range(int(lo, 16), int(hi, 16) + 1)):
                    mapping[code] = chr(int(dst, 16) + k)
        return mapping

    out = []
    for n in sorted(objs):
        head = objs[n].partition(b"stream")[0]
        if not re.search(rb"/Type /Page(?!s)", head):
            continue
        maps = {}
        for name, ref in re.findall(rb"/(F\d+) (\d+) 0 R", head):
            m = re.search(rb"/ToUnicode (\d+) 0 R", objs[int(ref)])
            if m:
                maps[name.decode()] = cmap(int(m.group(1)))
        content = stream(int(re.search(rb"/Contents (\d+) 0 R", head).group(1))).decode("latin-1")
        font = None
        for tok in re.finditer(r"/(F\d+) [\d.]+ Tf|<([0-9A-Fa-f]+)>|\b(ET)\b", content):
            if tok.group(1):
                font = maps.get(tok.group(1))
            elif tok.group(2) and font is not None:
                h = tok.group(2)
                out.append("".join(font.get(int(h[i:i + 4], 16), "?") for i in range(0, len(h), 4)))
            elif tok.group(3):
                out.append(" ")
        out.append("\f")
    return "".join(out)


def test_pdf_certificate(client, auth, approved):
    need_chromium()
    r = certificate(client, auth, approved["id"], format="pdf")
    assert r.headers["content-type"] == "application/pdf" and r.content.startswith(b"%PDF")
    assert "inline" in r.headers["content-disposition"] and ".pdf" in r.headers["content-disposition"]
    boxes = re.findall(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", r.content)
    assert boxes and all(abs(float(w) - 595.3) < 1.5 and abs(float(h) - 841.9) < 1.5 for w, h in boxes)  # A4
    text = " ".join(pdf_text(r.content).split())
    for needle in ("Calibration certificate", approved["unit"], "3DM-GX3-25", "Local gravity", "Latitude",
                   f"{LAT:.6f} deg", "22.5 degC", "PASSED", "Sam Supervisor", "U (k=2)", "page 1 of"):
        assert needle in text, needle
    assert "Print" not in text.split("Calibration certificate")[0]  # the screen-only button is not printed
    events = client.get("/api/audit", params={"unit": approved["unit"]}, headers=auth("supervisor")).json()
    assert any(e["action"] == "calibration.certificate" and e["detail"]["format"] == "pdf"
               and e["detail"]["sha256"] == hashlib.sha256(r.content).hexdigest() for e in events)


def test_pdf_without_chromium_is_503(client, auth, draft, monkeypatch):
    from imulab.app.records import certificate as cert

    monkeypatch.setattr(cert, "chromium_path", lambda: None)
    r = client.get(f"/api/calibrations/{draft['id']}/certificate", params={"format": "pdf"}, headers=auth())
    assert r.status_code == 503 and "Chromium" in r.json()["detail"]


def test_unknown_certificate_format_and_calibration(client, auth, draft):
    r = client.get(f"/api/calibrations/{draft['id']}/certificate", params={"format": "docx"}, headers=auth())
    assert r.status_code == 422
    assert client.get("/api/calibrations/987654/certificate", headers=auth()).status_code == 404


def test_certificate_runs_under_the_csp(client, auth, draft):
    """No inline handler; the one inline script is allowed by its hash only, every other stays blocked."""
    import base64
    import hashlib
    import re

    from imulab.app.records.certificate import PRINT_SCRIPT

    r = certificate(client, auth, draft["id"])
    scripts = re.findall(r"<script>(.*?)</script>", r.text, re.S)
    assert scripts == [PRINT_SCRIPT] and "onclick" not in r.text.lower()
    digest = base64.b64encode(hashlib.sha256(PRINT_SCRIPT.encode()).digest()).decode()
    csp = r.headers["content-security-policy"]
    assert f"script-src 'self' 'sha256-{digest}';" in csp and "unsafe" not in csp.split("script-src")[1].split(";")[0]
    assert "frame-ancestors 'none'" in csp and r.headers["x-content-type-options"] == "nosniff"


def test_gyro_certificate_prints_the_rate_table_results(client, auth, unit):
    """A gyroscope calibration's certificate: the sensor, its bias in deg/h and every row of the model."""
    from tests.app.test_gyro_api import cases_body, post

    body, model = cases_body(seed=2, fs=10.0, seconds=6.0)
    cal = post(client, auth, unit, body).json()
    html = certificate(client, auth, cal["id"]).text
    assert "gyroscope triad" in html and "bias in deg/h: x " in html and "rate-table" in html.lower()
    for label in ("bias", "scale factor", "misalignment row z", "matrix row z"):
        assert f"<td>{label}</td>" in html, label
    assert f"{cal['bias'][0]:.7g}" in html and "DRAFT" in html
