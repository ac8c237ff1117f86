"""The house: the package's import graph has no cycle, no module imports the CLI, the math imports no engine.

Every import is counted, at module level and inside functions (a lazy import
is still a dependency), as the graph a reader would draw.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "spa_mj"


def _modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for f in PKG.rglob("*.py"):
        parts = list(f.relative_to(ROOT).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return out


def _imports(mods) -> dict[str, set[str]]:
    """module -> the package modules it imports (a name imported from a package that is a module counts as it)."""
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, (f, is_pkg) in mods.items():
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = m.split(".") if is_pkg else m.split(".")[:-1]
                    up = up[: len(up) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for t in names:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != m and t != "spa_mj":
                    graph[m].add(t)
    return graph


def _cycle(graph) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def test_the_import_graph_has_no_cycle():
    graph = _imports(_modules())
    assert sum(map(len, graph.values())) > 100  # the walk sees the package
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_no_module_imports_the_cli():
    graph = _imports(_modules())
    assert [m for m, deps in graph.items() if "spa_mj.cli" in deps] == []


def test_the_math_imports_no_engine():
    """model/ and controllers/ import neither MuJoCo nor SciPy's integrators nor a room above them."""
    above = ("spa_mj.engines", "spa_mj.run", "spa_mj.studies", "spa_mj.paper", "spa_mj.report", "spa_mj.view",
             "spa_mj.validation", "spa_mj.native", "spa_mj.scenario")
    graph = _imports(_modules())
    for m, deps in graph.items():
        if m.startswith(("spa_mj.model", "spa_mj.controllers")):
            assert not [d for d in deps if d.startswith(above)], (m, deps)
            text = _modules()[m][0].read_text(encoding="utf-8")
            assert "import mujoco" not in text and "scipy.integrate" not in text, m


def test_no_module_is_past_500_lines():
    long = {str(f.relative_to(ROOT)): n for f in PKG.rglob("*.py")
            if (n := len(f.read_text(encoding="utf-8").splitlines())) > 500}
    assert long == {}
