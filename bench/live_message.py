"""The live view's cost per WebSocket message in the server: blocks in, display points out, JSON (prints figures).

    .venv/bin/python bench/live_message.py [--against OTHER_CHECKOUT] [--messages 20000] [--rounds 3]

What bench/live.py's server does for every message of a 200 Hz unit watched at 50 display points a second
(k = 4): two 2-record blocks handed over from the port selector (``LiveFeed._on_block``), one display point
made of them (``take_data``), the message encoded (``_dumps``). CPU time per message, in rounds; with
``--against``, that checkout's ``app/devices/live.py`` is measured the same way, interleaved, in this process.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np

from imulab.devices.gx3 import SampleBlock


class _Devices:
    class _Stream:
        settings = type("S", (), {"rate_hz": 200.0})()
        rx_time = 0.0

    def stream(self, device_id):
        return self._Stream()


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "imulab.app.devices"  # its relative imports resolve in this checkout's package
    spec.loader.exec_module(mod)
    return mod


def _blocks(n: int) -> list:
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        seq = 2 * i
        out.append(SampleBlock(seq=seq, t=np.arange(seq, seq + 2) / 200.0, accel=rng.normal(0, 9.8, (2, 3)),
                               gyro=rng.normal(0, 0.3, (2, 3)), timer=np.arange(seq, seq + 2, dtype=np.int64) * 312,
                               ticks=np.arange(seq, seq + 2, dtype=np.int64) * 312, host_time=1.0))
    return out


def per_message_us(mod, blocks: list) -> float:
    feed = mod.LiveFeed(None, _Devices(), {"id": "imu-1", "kind": "imu"}, 50.0)
    t0 = time.process_time()
    for j in range(0, len(blocks), 2):
        feed._on_block(blocks[j])
        feed._on_block(blocks[j + 1])
        mod._dumps(feed.take_data())
    return (time.process_time() - t0) / (len(blocks) // 2) * 1e6


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", type=Path, help="another checkout (its app/devices/live.py)")
    ap.add_argument("--messages", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    from imulab.app.devices import live

    trees = {"this tree": live}
    if args.against:
        trees["against"] = _load(args.against / "backend/imulab/app/devices/live.py", "imulab.app.devices._live_other")
    blocks = _blocks(2 * args.messages)
    got = {name: [] for name in trees}
    for _ in range(args.rounds):
        for name, mod in trees.items():
            got[name].append(per_message_us(mod, blocks))
    for name, xs in got.items():
        print(f"{name:<10} {', '.join(f'{x:.1f}' for x in xs)} us of CPU a message (2 blocks in, 1 point, JSON)")


if __name__ == "__main__":
    main()
