"""Files the README promises (docker-compose.yml: tests/test_compose.py)."""

from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def test_readme_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    head = text[:400]
    assert "make run" in head and "make test" in head
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci


def test_the_repository_stands_alone():
    # Code, UI, tests and README cite the repository's own docs/, never a sibling folder or a
    # machine path; the documents they cite exist; technician-facing views cite no file.
    docs = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert {"README.md", "method.md", "conventions.md", "contract.md", "formats.md", "walkthrough.md"} <= docs
    files = [p for d in ("backend", "frontend", "tests", "bench", "migrations") for p in (ROOT / d).rglob("*")
             if p.suffix in {".py", ".js", ".html", ".css", ".md", ".toml"} and "data" not in p.relative_to(ROOT).parts]
    files += [ROOT / "README.md", ROOT / "pyproject.toml", ROOT / "Makefile"]
    for p in files:
        text = p.read_text(errors="replace")
        # Spelt in pieces so that this file does not cite them itself.
        for bad in ("../" + "shared", "CONTRACT" + ".md", "/" + "work/", "reference/" + "method.md"):
            assert bad not in text, f"{p.relative_to(ROOT)} cites {bad!r}; cite docs/ instead"
    for p in (ROOT / "frontend" / "js" / "views").glob("*.js"):
        for line in p.read_text().splitlines():
            if ".md" in line and not line.lstrip().startswith("//"):
                raise AssertionError(f"{p.name}: UI text cites a file: {line.strip()[:80]}")
    for img in (ROOT / "docs" / "img").glob("*.png"):
        assert img.stat().st_size < 200_000, img.name
