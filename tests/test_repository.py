"""Files the README promises: docker-compose.yml parses and wires the app to PostgreSQL."""

from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_docker_compose_is_valid():
    doc = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    assert set(doc["services"]) == {"app", "db"}
    app = doc["services"]["app"]
    assert app["environment"]["IMULAB_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert "imulab db upgrade" in " ".join(app["command"])
    assert app["depends_on"]["db"]["condition"] == "service_healthy"
    assert (ROOT / "Dockerfile").exists()


def test_readme_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    head = text[:400]
    assert "make run" in head and "make test" in head
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci
