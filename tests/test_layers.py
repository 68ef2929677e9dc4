"""The import graph of the package: layers point one way, and neither modules nor domains import in a loop.

Built from the source with :mod:`ast`: every ``import`` and ``from ... import`` at
the top of a module and inside its functions, resolved to the ``imulab`` module
it names (``from .x import y`` is module ``x.y`` when that is a module, else ``x``).

* core never imports devices, app or cli; devices never import app or cli; app
  never imports cli (cli -> app -> devices -> core);
* no two modules import each other, directly or round a loop;
* inside the app: edge (entry points, routers, request dependencies, cli helpers)
  -> tools (audit and file verify, the table registry) -> domains -> lower (audit,
  signing) -> foundation (db, config, errors...), never up; the domains (one node
  per package) import each other without a loop, and a failure names the imports
  that close it;
* the calibration record's domains point one way: records build on
  calibrations, exports on the records' read model;
* an import inside a function, anywhere in the package, has a comment on its
  line or the line above saying why (a lazily loaded heavy or optional library,
  a subcommand's own stack);
* only http_errors deals in FastAPI's HTTPException.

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


APP = "imulab.app"
#: The app's entry points and its HTTP edge besides the routers: they may import anything of the app, and
#: only each other import them.
ENTRY = {f"{APP}.{m}" for m in ("main", "server", "station", "worker", "http_errors", "security")}
#: The lower layer every domain calls into: the audit trail and the workbench key.
LOWER = ("audit", "signing")
#: The tools layer, above the domains: whole-workbench checks (audit verify, file verify) and ``models``, which
#: registers every table.
TOOLS = "tools"
SCHEMA = f"{APP}.models"


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _domain(module: str) -> str | None:
    """The package of ``imulab.app`` that ``module`` belongs to (``records`` for ``imulab.app.records.service``)."""
    parts = module.split(".")
    if parts[:2] != ["imulab", "app"] or len(parts) < 3:
        return None
    return parts[2] if len(parts) > 3 or modules()[module].name == "__init__.py" else None


@cache
def _builds_a_router(module: str) -> bool:
    tree = ast.parse(modules()[module].read_text())
    return any(isinstance(n, ast.Call) and getattr(n.func, "id", None) == "APIRouter" for n in ast.walk(tree))


def layer(module: str) -> str:
    """The layer of a module of ``imulab.app`` (docs/architecture.md §1), top first.

    ``edge``: the entry points, every module that builds an ``APIRouter``, the request dependencies
    (``*.deps``) and the command-line helpers (``*.cli``); ``tools``; ``domain``: the other modules of the
    packages; ``lower``: audit and signing; ``foundation``: the other top-level modules (db, config, errors...).
    """
    last = module.rsplit(".", 1)[-1]
    if module in ENTRY or last in ("router", "deps", "cli") or _builds_a_router(module):
        return "edge"
    dom = _domain(module)
    if dom == TOOLS or module == SCHEMA:
        return "tools"
    if dom in LOWER:
        return "lower"
    return "foundation" if dom is None else "domain"


RANK = {"foundation": 0, "lower": 1, "domain": 2, "tools": 3, "edge": 4}


def _app_imports() -> list[Import]:
    return [i for i in imports() if _in(i.source, APP) and _in(i.target, APP) and i.target in modules()
            and i.target != APP and i.source != APP]


def test_every_module_has_a_layer():
    assert layer(f"{APP}.records.router") == "edge" and layer(f"{APP}.users.setup") == "edge"
    assert layer(f"{APP}.auth.deps") == "edge" and layer(f"{APP}.tools.audit_verify") == "tools"
    assert layer(f"{APP}.audit.chain") == "lower" and layer(f"{APP}.signing.service") == "lower"
    assert layer(f"{APP}.records.service") == "domain" and layer(f"{APP}.db") == "foundation"


def test_app_layers_point_down():
    """edge -> tools -> domains -> lower (audit, signing) -> foundation; an import never points up.

    The routers are the edge: a router may import any service, and no service imports a router (or the
    request dependencies, or a command-line helper). audit.verify needs every domain's tables: it is a tool.
    """
    bad = [i for i in _app_imports() if RANK[layer(i.target)] > RANK[layer(i.source)]]
    assert not bad, "an import points up the layers (edge -> tools -> domain -> lower -> foundation; see " \
        "docs/architecture.md §1): " + "; ".join(f"{i!r}: a {layer(i.source)} module imports a " \
                                                  f"{layer(i.target)} one" for i in bad)


def test_the_lower_layer_calls_no_domain():
    """audit builds on signing (canonical JSON), signing on nothing of the app but the foundation."""
    bad = [i for i in _app_imports() if layer(i.source) == "lower" and layer(i.target) == "lower"
           and _domain(i.source) == "signing" and _domain(i.target) == "audit"]
    assert not bad, f"signing is below audit: {bad}"


def domain_graph() -> tuple[dict[str, set[str]], dict[tuple[str, str], list[Import]]]:
    """Packages of ``imulab.app`` (the domain and lower modules) and which import which."""
    g: dict[str, set[str]] = {}
    why: dict[tuple[str, str], list[Import]] = {}
    for i in _app_imports():
        if layer(i.source) not in ("domain", "lower") or layer(i.target) not in ("domain", "lower"):
            continue
        a, b = _domain(i.source), _domain(i.target)
        g.setdefault(a, set()), g.setdefault(b, set())
        if a != b:
            g[a].add(b)
            why.setdefault((a, b), []).append(i)
    return g, why


def test_no_domain_import_cycle():
    """The app's domains (its packages, routers, deps and cli helpers aside) import each other without a loop."""
    g, why = domain_graph()
    assert {"records", "calibrations", "audit", "users", "auth"} <= set(g)
    loops = strongly_connected(g)
    msg = []
    for loop in loops:
        edges = [f"{a} -> {b} ({', '.join(repr(i) for i in why[(a, b)][:3])})"
                 for a in sorted(loop) for b in sorted(g[a] & loop)]
        msg.append(f"{' <-> '.join(sorted(loop))}: " + "; ".join(edges))
    assert not loops, ("the domains import each other round a loop; move the shared piece down (to the lower "
                       "layer, or the domain below), pass it in, or move the caller up (a router, a tool); see "
                       "docs/architecture.md §1. " + " | ".join(msg))


def test_calibration_record_domains_point_one_way():
    """calibrations <- records (read model, verdict, approval) <- exports (domain modules; routers may)."""
    below = {"calibrations": {"records", "exports"}, "records": {"exports"}}
    bad = [i for i in _app_imports() if layer(i.source) == "domain"
           and _domain(i.target) in below.get(_domain(i.source), ())]
    assert not bad, f"records build on calibrations and exports on records, never back: {bad}"


def test_function_level_imports_say_why():
    """Every function-level import of the package says why (a new one needs a reason, or goes to the top)."""
    bad = sorted({f"{i.source}:{i.line}" for i in imports() if i.in_function and not i.reason})
    assert not bad, ("an import inside a function needs a comment saying why on its line or the line above (a "
                     f"heavy or optional library, a subcommand's own stack); else import at the top: {bad}")


def test_sessions_see_every_table():
    """A module that makes a session factory imports ``imulab.app.models`` (audit_events refers to users by
    name: without every table registered, the first flush fails)."""
    makers = {i.source for i in imports() if i.target == f"{APP}.db" or i.target.startswith(f"{APP}.db.")}
    opens = {m for m in makers if "make_sessionmaker(" in modules()[m].read_text()} - {f"{APP}.db"}
    registered = {i.source for i in imports() if i.target == f"{APP}.models"}
    assert opens and not opens - registered, sorted(opens - registered)


def test_errors_come_from_the_one_hierarchy():
    """No module of the app raises FastAPI's ``HTTPException``: it raises :mod:`imulab.app.errors`' classes,
    and :mod:`imulab.app.http_errors` alone maps them (and FastAPI's own) to HTTP answers."""
    bad = sorted(m for m, p in modules().items() if _in(m, APP) and m != f"{APP}.http_errors"
                 and "HTTPException" in {a.name for n in ast.walk(ast.parse(p.read_text()))
                                         if isinstance(n, ast.ImportFrom) for a in n.names})
    assert not bad, f"raise an imulab.app.errors class instead of HTTPException in: {bad}"


def test_routers_are_the_http_edge():
    """Only the app factory imports a router (services never reach up into HTTP; routers not into each other)."""
    bad = [i for i in _app_imports() if i.target.rsplit(".", 1)[-1] == "router" and i.source != f"{APP}.main"]
    assert not bad, bad
