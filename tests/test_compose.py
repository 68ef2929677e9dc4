"""docker-compose.yml, checked statically (Docker is not on the development machines).

What is checked: the YAML parses; the services a lab server needs are there
(PostgreSQL, a migration step, API replicas behind a proxy, job workers, a
station); every ``imulab`` command parses with the real CLI parser and the
multi-process ones are PostgreSQL-only options used with a PostgreSQL URL;
the URL's user, password and database are the db service's; every
``depends_on`` names a service and waits for health or completion; the
proxy's nginx configuration sends HTTP and WebSockets to the api service on
the port it serves; the images are built from the repository's Dockerfile.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import yaml
from sqlalchemy.engine import make_url

from imulab.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _command(service: dict) -> list[str]:
    cmd = service["command"]
    if isinstance(cmd, str):
        cmd = shlex.split(cmd)
    if cmd[:2] == ["sh", "-c"]:
        return shlex.split(cmd[2])
    return list(cmd)


def _imulab_commands(service: dict) -> list[list[str]]:
    words = _command(service)
    out, cur = [], []
    for w in [*words, "&&"]:
        if w in ("&&", ";"):
            if cur and cur[0] == "imulab":
                out.append(cur[1:])
            cur = []
        else:
            cur.append(w)
    return out


def _known(sub: str) -> bool:
    action = next(a for a in build_parser()._actions if a.dest == "command")
    return sub in action.choices


def test_services(compose):
    s = compose["services"]
    assert {"db", "migrate", "api", "proxy", "worker", "station"} <= set(s)
    assert s["db"]["image"].startswith("postgres:")
    assert s["api"]["deploy"]["replicas"] >= 2
    assert s["worker"]["deploy"]["replicas"] >= 1
    assert (ROOT / "Dockerfile").exists()
    for name in ("migrate", "api", "worker", "station"):
        assert s[name]["build"] == "." and s[name]["image"] == "imulab"


def test_commands_parse_with_the_cli(compose):
    parser = build_parser()
    seen = {}
    for name, svc in compose["services"].items():
        if name in ("db", "proxy"):
            continue
        cmds = _imulab_commands(svc)
        assert cmds, f"{name} runs no imulab command"
        for argv in cmds:
            seen[name] = argv
            if not _known(argv[0]):
                assert argv[0] == "worker", f"{name}: unknown command imulab {argv[0]}"
                continue  # `imulab worker` (docs/contract.md): checked by test_worker_command when present
            parser.parse_args(argv)
    assert seen["migrate"][:2] == ["db", "upgrade"]
    api = parser.parse_args(seen["api"])
    assert api.command == "serve" and (api.workers > 1 or api.relay)
    assert api.host == "0.0.0.0"
    station = parser.parse_args(seen["station"])
    assert station.command == "station" and (station.simulate or station.imu)
    assert seen["worker"][0] == "worker"


def test_worker_command(compose):
    if not _known("worker"):
        pytest.skip("imulab worker is not in this CLI yet")
    build_parser().parse_args(_imulab_commands(compose["services"]["worker"])[0])


def test_database_url_matches_the_db_service(compose):
    s = compose["services"]
    db = s["db"]["environment"]
    for name in ("migrate", "api", "worker", "station"):
        url = make_url(s[name]["environment"]["IMULAB_DATABASE_URL"])
        assert url.drivername == "postgresql+psycopg", name
        assert (url.host, url.port or 5432) == ("db", 5432), name
        assert (url.username, url.password, url.database) == (db["POSTGRES_USER"], db["POSTGRES_PASSWORD"],
                                                              db["POSTGRES_DB"]), name


def test_start_order(compose):
    s = compose["services"]
    for name, svc in s.items():
        for dep, cond in (svc.get("depends_on") or {}).items():
            assert dep in s, f"{name} depends on unknown {dep}"
            assert cond["condition"] in ("service_healthy", "service_completed_successfully"), (name, dep)
            if cond["condition"] == "service_healthy":
                assert "healthcheck" in s[dep], f"{name} waits for {dep}'s health, which has no check"
    for name in ("api", "worker", "station"):
        assert s[name]["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    assert "/api/ready" in " ".join(s["api"]["healthcheck"]["test"])
    assert s["migrate"]["restart"] == "no"


def test_proxy_reaches_the_api_and_its_websockets(compose):
    s = compose["services"]
    api_port = build_parser().parse_args(_imulab_commands(s["api"])[0]).port
    assert str(api_port) in [str(p) for p in s["api"]["expose"]]
    conf_name = s["proxy"]["configs"][0]["source"]
    conf = compose["configs"][conf_name]["content"].replace("$$", "$")  # compose's escape of a literal $
    assert re.search(rf"server\s+api:{api_port};", conf)
    assert "proxy_pass http://imulab_api;" in conf
    assert "proxy_set_header Upgrade $http_upgrade;" in conf
    assert "proxy_set_header Connection $connection_upgrade;" in conf
    assert "client_max_body_size 32m;" in conf  # the app's own limit (IMULAB_MAX_BODY_BYTES)
    from imulab.app.config import DEFAULT_MAX_UPLOAD  # the upload route's own limit (IMULAB_MAX_UPLOAD_BYTES)
    upload = re.search(r"location /api/replays/upload \{(.*?)\}", conf, re.S).group(1)
    assert f"client_max_body_size {DEFAULT_MAX_UPLOAD // 2**20}m;" in upload
    listen = re.search(r"listen\s+(\d+);", conf).group(1)
    assert f"8000:{listen}" in s["proxy"]["ports"]
    assert "$" not in compose["configs"][conf_name]["content"].replace("$$", "")  # every literal $ escaped


def test_dockerfile_installs_the_cli():
    text = (ROOT / "Dockerfile").read_text()
    assert "pip install" in text and "migrations" in text and "frontend" in text
