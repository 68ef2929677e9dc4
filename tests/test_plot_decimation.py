"""The figures' decimation (frontend/js/plots/decimate.js) keeps every extreme, run by node on the module itself.

A 1 h record at 200 Hz (720,000 samples) with single-sample spikes: the drawn
line holds at most about MAX_LINE_POINTS points, its first and last samples,
every spike (min and max of each bucket), at their true x, in order; a track
(x not sorted) keeps the extremes of x too; short lines and other trace types
pass unchanged.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

MODULE = Path(__file__).resolve().parents[1] / "frontend" / "js" / "plots" / "decimate.js"
NODE = shutil.which("node")

SCRIPT = """
const { extremaIndices, decimateTrace, MAX_LINE_POINTS } = await import(MODULE_URL);
const n = 720000;
const x = Array.from({ length: n }, (_, i) => i / 200);
const y = x.map((t) => Math.sin(t / 30));
const spikes = [12345, 400001, 719998];
y[12345] = 7; y[400001] = -9; y[719998] = 5;
y[500000] = NaN;
const idx = extremaIndices(y, MAX_LINE_POINTS);
const tr = decimateTrace({ type: "scatter", mode: "lines", x, y, customdata: x.map((t) => t * 2) });
// A track: x goes out and back (not sorted), its far end must stay.
const tx = Array.from({ length: n }, (_, i) => Math.sin(i / n * Math.PI) * 1000);
tx[333333] = 5000;
const track = extremaIndices(tx.map((v, i) => i % 7), MAX_LINE_POINTS, tx);
console.log(JSON.stringify({
  max: MAX_LINE_POINTS, n: idx.length, first: idx[0], last: idx[idx.length - 1],
  sorted: idx.every((v, i) => i === 0 || v > idx[i - 1]),
  spikes: spikes.every((s) => idx.includes(s)),
  ymax: Math.max(...tr.y.filter(Number.isFinite)), ymin: Math.min(...tr.y.filter(Number.isFinite)),
  pairs: tr.x.every((v, i) => tr.customdata[i] === 2 * v && Object.is(y[Math.round(v * 200)], tr.y[i])),
  track: track.includes(333333),
  short: decimateTrace({ x: [1, 2], y: [3, 4] }).y.length,
  markers: decimateTrace({ mode: "markers", x, y }).y.length,
  bar: decimateTrace({ type: "bar", x, y }).y.length,
}));
"""


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_decimation_keeps_the_extremes():
    out = subprocess.run([NODE, "--input-type=module", "-e", SCRIPT.replace("MODULE_URL", json.dumps(MODULE.as_uri()))],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["n"] <= r["max"] + 1 and r["n"] > r["max"] // 2
    assert r["first"] == 0 and r["last"] == 720000 - 1 and r["sorted"]
    assert r["spikes"] and r["ymax"] == 7 and r["ymin"] == -9
    assert r["pairs"]  # x, y and customdata stay together
    assert r["track"]
    assert r["short"] == 2 and r["markers"] == 720000 and r["bar"] == 720000
