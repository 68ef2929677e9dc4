"""The import graph of the package: layers point one way and modules import each other without cycles.

Built from the source with :mod:`ast`: every ``import`` and ``from ... import`` at
the top of a module and inside its functions, resolved to the ``imulab`` module
it names (``from .x import y`` is module ``x.y`` when that is a module, else ``x``).

* core never imports devices, app or cli; devices never import app or cli; app
  never imports cli (cli -> app -> devices -> core);
* no two modules import each other, directly or round a loop;
* the calibration record's domains point one way: records build on
  calibrations, exports on the records' read model (``records.readmodel``), and
  calibrations import neither (their routers, the HTTP edge, may);
* an import inside a function has a comment on its line or the line above
  saying why (a lazily loaded heavy or optional library, a plug-in seam).

The rules are written down in docs/architecture.md.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "backend"
PACKAGE = ROOT / "imulab"

#: Cycles still open elsewhere (issue 12 part 3: one error hierarchy mapped to HTTP in one place
#: untangles errors -> idempotency -> auth.deps -> users.service -> errors). Shrinks, never grows.
KNOWN_CYCLES: list[frozenset] = []  # none left (the errors hierarchy is a leaf; http_errors maps it)


def _name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def modules() -> dict[str, Path]:
    return {_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


class Import:
    def __init__(self, source: str, target: str, line: int, in_function: bool, reason: bool):
        self.source, self.target, self.line, self.in_function, self.reason = source, target, line, in_function, reason

    def __repr__(self) -> str:
        where = "in a function" if self.in_function else "at the top"
        return f"{self.source}:{self.line} -> {self.target} ({where})"


def _function_imports(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out |= {id(n) for n in ast.walk(node) if isinstance(n, (ast.Import, ast.ImportFrom))}
    return out


def _has_reason(lines: list[str], node: ast.stmt) -> bool:
    """A comment on the import's own lines or on the line right above it."""
    own = lines[node.lineno - 1:(node.end_lineno or node.lineno)]
    above = lines[node.lineno - 2].strip() if node.lineno >= 2 else ""
    return any("#" in line for line in own) or above.startswith("#")


@cache
def imports() -> list[Import]:
    """Every import statement of the package (one entry per imported name; non-imulab targets as written)."""
    mods = modules()
    out = []
    for name, path in mods.items():
        text = path.read_text()
        lines = text.splitlines()
        tree = ast.parse(text)
        inside = _function_imports(tree)
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            for t in targets:
                out.append(Import(name, t, node.lineno, id(node) in inside, _has_reason(lines, node)))
    return out


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in modules()}
    for imp in imports():
        if imp.target in g and imp.target != imp.source:
            g[imp.source].add(imp.target)
    return g


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """The loops of ``graph``: its strongly connected components of more than one node (Tarjan, iterative)."""
    index, low, on, stack, found = {}, {}, set(), [], []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                    break
                if child in on:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.add(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        found.append(comp)
    return found


def test_the_graph_finds_cycles():
    assert strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [{"a", "b", "c"}]
    assert strongly_connected({"a": {"b"}, "b": set()}) == []
    assert any(i.in_function for i in imports())  # function-level imports are seen
    assert any(i.target == "imulab.app.records.readmodel" for i in imports())


@pytest.mark.parametrize("layer,forbidden", [
    ("imulab.core", ("imulab.devices", "imulab.app", "imulab.cli")),
    ("imulab.devices", ("imulab.app", "imulab.cli")),
    ("imulab.app", ("imulab.cli",)),
])
def test_layers_point_down(layer, forbidden):
    bad = [i for i in imports() if (i.source == layer or i.source.startswith(layer + "."))
           and any(i.target == f or i.target.startswith(f + ".") for f in forbidden)]
    assert not bad, f"{layer} must not import {', '.join(forbidden)}: {bad}"


def test_no_module_import_cycle():
    loops = strongly_connected(_graph())
    new = [sorted(c) for c in loops if not any(c <= known for known in KNOWN_CYCLES)]
    assert not new, f"import cycles (top-level and function-level imports): {new}"


def _domain(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if parts[:2] == ["imulab", "app"] and len(parts) > 3 else None


def test_calibration_record_domains_point_one_way():
    """calibrations <- records (read model, verdict, approval) <- exports; the routers are the HTTP edge.

    The workbench key (``exports.signing``, ``exports.models``) is a leaf that
    records sign approvals with: it imports nothing of the app but the leaves
    ``db``, ``config`` (the passphrase) and ``errors`` (the hierarchy).
    """
    key = {"imulab.app.exports.signing", "imulab.app.exports.models"}
    below = {"calibrations": {"records", "exports"}, "records": {"exports"}}
    bad = []
    for i in imports():
        src, dst = _domain(i.source), _domain(i.target)
        if src in below and dst in below[src] and not i.source.endswith(".router") and i.target not in key:
            bad.append(i)
    assert not bad, f"records build on calibrations and exports on records, never back: {bad}"
    for i in imports():
        if i.source in key and i.target.startswith("imulab.app."):
            assert i.target in key or i.target in {"imulab.app.db", "imulab.app.config", "imulab.app.errors"}, i


def test_function_level_imports_say_why():
    """Every function-level import of imulab.app says why (none was left without one; a new one needs a reason)."""
    inside = [i for i in imports() if i.in_function
              and (i.source == "imulab.app" or i.source.startswith("imulab.app."))]
    bad = sorted({f"{i.source}:{i.line}" for i in inside if not i.reason})
    assert not bad, ("an import inside a function needs a comment saying why on the line above (a heavy or "
                     f"optional library, a worker entry); else import at the top of the module: {bad}")


def test_routers_are_the_http_edge():
    """Only the app factory imports a router (services never reach up into HTTP)."""
    bad = [i for i in imports() if i.target.rsplit(".", 1)[-1] == "router" and i.target in modules()
           and i.source != "imulab.app.main"]
    assert not bad, bad
