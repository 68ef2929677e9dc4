"""No function in the package is over about 100 lines without a reason written beside it.

A function's length is its lines without its docstring (numpydoc docstrings
with the equations are wanted, and do not make code harder to follow). Over
:data:`MAX_LINES`, the line just above the ``def`` (or its decorators) must
be a ``# long: <reason>`` comment.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "backend" / "imulab"
MAX_LINES = 100


def _docstring_lines(node) -> int:
    first = node.body[0] if node.body else None
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        return first.end_lineno - first.lineno + 1
    return 0


def long_functions() -> list[tuple[str, int, bool]]:
    """``(where, lines, has a reason)`` of every function longer than :data:`MAX_LINES`."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            length = node.end_lineno - node.lineno + 1 - _docstring_lines(node)
            if length <= MAX_LINES:
                continue
            top = min([node.lineno] + [d.lineno for d in node.decorator_list])
            above = [ln.strip() for ln in lines[max(0, top - 4):top - 1]]
            reason = any(ln.startswith("# long:") and len(ln) > len("# long: ") + 10 for ln in above)
            out.append((f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name}", length, reason))
    return out


def test_long_functions_say_why():
    unexplained = [(where, n) for where, n, reason in long_functions() if not reason]
    assert not unexplained, ("functions over %d lines (docstring excluded) without a '# long: <reason>' comment "
                             "above the def: %s; split them or say why" % (MAX_LINES, unexplained))
