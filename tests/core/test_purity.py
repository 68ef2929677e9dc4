"""imulab.core is a pure numerical library: importing it loads no web, database or device code."""

from __future__ import annotations

import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import imulab.core

FORBIDDEN = ("fastapi", "sqlalchemy", "imulab.app", "imulab.devices", "serial", "starlette", "alembic", "psycopg")


def _core_modules() -> list[str]:
    return sorted(m.name for m in pkgutil.walk_packages(imulab.core.__path__, prefix="imulab.core."))


def test_core_has_modules():
    mods = _core_modules()
    assert "imulab.core.calibration" in mods and "imulab.core.units" in mods


def test_importing_every_core_module_loads_nothing_forbidden():
    mods = ["imulab.core"] + _core_modules()
    code = (
        "import importlib, json, sys\n"
        f"for m in {mods!r}:\n"
        "    importlib.import_module(m)\n"
        f"bad = sorted(k for k in sys.modules for f in {FORBIDDEN!r} if k == f or k.startswith(f + '.'))\n"
        "print(json.dumps(bad))\n"
    )
    backend = str(Path(imulab.core.__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (backend, os.environ.get("PYTHONPATH")) if p))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded == [], f"imulab.core pulled in {loaded}"
