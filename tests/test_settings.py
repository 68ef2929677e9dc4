"""One settings object: every IMULAB_* variable is a field of Settings, and the README lists exactly those."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from imulab.app.config import PREFIX, Settings, env_fields, get_settings, markdown_table

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "backend" / "imulab"


def _readme_table() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- settings table[^>]*-->\n(.*?)\n<!-- end of settings table -->", text, re.S)
    assert m, "README.md lost its settings table markers"
    return m.group(1)


def test_readme_table_lists_exactly_the_settings_fields():
    table = _readme_table()
    listed = re.findall(r"^\| `(IMULAB_\w+)` \|", table, re.M)
    assert listed == list(env_fields()), "README table and Settings disagree: run python -m imulab.app.config"
    assert table == markdown_table(), "README table is stale: paste the output of python -m imulab.app.config"


def test_every_imulab_variable_the_package_names_is_a_setting():
    """No module reads the environment itself, and every IMULAB_* name in the code is a field."""
    fields = set(env_fields())
    for path in PACKAGE.rglob("*.py"):
        src = path.read_text()
        if path.name != "config.py":
            # Only config reads IMULAB_* variables (a library's own, e.g. pymavlink's MAVLINK20, is its business).
            assert not re.search(r"(os\.environ|getenv)\W*(get\W*)?[\"']IMULAB_|environ\[\w*_ENV\]|get\(\w*_ENV\b",
                                 src), f"{path} reads the environment"
        for name in re.findall(r"\b(IMULAB_[A-Z0-9_]+)\b", src):
            if name.endswith("_H") or name.count("_") > 1 and name.split("_")[1] in {"ACCEL", "GYRO", "THERMAL"}:
                continue  # C header macros of the exports (IMULAB_<KIND>_SERIAL, include guards)
            assert name in fields, f"{path.relative_to(ROOT)} names {name}, which Settings does not hold"


def test_environment_and_arguments(monkeypatch):
    monkeypatch.setenv("IMULAB_MAX_BODY_BYTES", "1234")
    monkeypatch.setenv("IMULAB_DEMOS", "0")
    monkeypatch.setenv("IMULAB_SIMULATE_SEED", "")  # empty: the default, as before
    monkeypatch.setenv("IMULAB_JOBS_MODE", "inline")  # an option, not a variable: ignored
    s = get_settings()
    assert (s.max_body_bytes, s.demos, s.simulate_seed, s.jobs_mode, s.job_runner) == (1234, False, 1, None, "auto")
    assert Settings(max_body_bytes=99).max_body_bytes == 99  # arguments win
    monkeypatch.setenv("IMULAB_MAX_BODY_BYTES", "-5")
    with pytest.raises(ValueError, match="max_body_bytes"):
        get_settings()
    assert all(name.startswith(PREFIX) for name in env_fields())
