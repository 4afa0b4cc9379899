"""The package's layers: every import inside lpm/ (function-level ones included) goes to the
same layer or one below it, and no module imports itself back through others."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "lpm"
# Lowest first; a module may import from its own layer and the layers before it.
LAYERS = (
    ("lpm.errors", "lpm.units"),
    ("lpm.io",),
    ("lpm.signal",),
    ("lpm.model",),
    ("lpm.fit",),
    ("lpm.analysis",),
    ("lpm.reports",),
    ("lpm.cli", "lpm.synth", "lpm.fleet_run", "lpm"),
)
MAX_TOP_LEVEL_MODULES = 6


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> int:
    for rank, prefixes in reversed(list(enumerate(LAYERS))):
        if any(module == p or module.startswith(p + ".") for p in prefixes if p != "lpm"):
            return rank
    if module == "lpm":
        return len(LAYERS) - 1
    raise AssertionError(f"{module} belongs to no layer")


def _imports() -> dict[str, set[str]]:
    """Every module of lpm/ and the lpm modules it imports (anywhere in its body)."""
    graph: dict[str, set[str]] = {}
    modules = {_module_name(p) for p in PACKAGE.rglob("*.py")}
    for path in PACKAGE.rglob("*.py"):
        name = _module_name(path)
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.split(".")[0] == "lpm"}
            elif isinstance(node, ast.ImportFrom) and node.module:
                if node.level:
                    raise AssertionError(f"{name}: relative import of {node.module}")
                if node.module.split(".")[0] != "lpm":
                    continue
                for alias in node.names:  # "from lpm.fit import local_stage" imports a module
                    candidate = f"{node.module}.{alias.name}"
                    found.add(candidate if candidate in modules else node.module)
        graph[name] = found
    return graph


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a module from a layer above its own."""
    return [
        f"{module} imports {target}"
        for module, targets in graph.items()
        for target in targets
        if _layer(target) > _layer(module)
    ]


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """An import cycle as a list of modules (first = last), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done

    def visit(module: str, path: list[str]) -> list[str] | None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if target == module or target not in graph:
                continue
            if state.get(target) == 1:
                return path[path.index(target) :] + [target]
            if target not in state and (cycle := visit(target, [*path, target])):
                return cycle
        state[module] = 2
        return None

    for module in sorted(graph):
        if module not in state and (cycle := visit(module, [module])):
            return cycle
    return None


def test_imports_go_down_the_layers_only():
    assert not upward_imports(_imports())


def test_no_import_cycles():
    assert find_cycle(_imports()) is None


def test_the_checks_find_made_up_violations():
    graph = _imports()
    assert "lpm.model.vehicle" in graph["lpm.fit.problem"]  # the graph is read
    upward = {**graph, "lpm.io.ev5": graph["lpm.io.ev5"] | {"lpm.model.vehicle"}}
    assert upward_imports(upward) == ["lpm.io.ev5 imports lpm.model.vehicle"]
    looped = {**graph, "lpm.model.equations": graph["lpm.model.equations"] | {"lpm.model.vehicle"}}
    cycle = find_cycle(looped)
    assert cycle and cycle[0] == cycle[-1] and "lpm.model.vehicle" in cycle


def test_few_modules_directly_in_lpm():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, top
