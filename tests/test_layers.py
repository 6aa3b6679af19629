"""The package's import graph: no cycles, and no import from a lower layer to a higher one
(the layers are declared once, in flexjax/_util/layers.py)."""

import ast
import pathlib

from flexjax._util.layers import LAYERS

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "flexjax"


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(path: pathlib.Path, modules: dict) -> set[str]:
    """flexjax modules that ``path`` imports anywhere (module level or inside functions)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # `from pkg import sub` imports the submodule; `from mod import name` the module
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                     for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name.startswith("flexjax"):
                found.add(name)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(p, modules) - {m} for m, p in modules.items()}


def _layer(module: str):
    """The subpackage a module belongs to; None for the package's own top-level modules (its public
    face ``flexjax/__init__.py`` and ``python -m flexjax``), which may import from every layer."""
    parts = module.split(".")
    return None if len(parts) < 2 or not (PACKAGE / parts[1]).is_dir() else parts[1]


def test_every_subpackage_has_a_declared_layer():
    subpackages = {_layer(m) for m in _modules() if _layer(m)}
    assert subpackages == set(LAYERS), subpackages ^ set(LAYERS)


def test_no_import_goes_up_or_sideways_across_layers():
    bad = []
    for module, imported in _graph().items():
        if _layer(module) is None:  # the public face (lazy re-exports) and python -m flexjax
            continue
        own = _layer(module)
        for target in imported:
            other = _layer(target)
            if other is None:
                if target == "flexjax":
                    bad.append(f"{module} -> flexjax (import the defining module instead)")
                continue
            if other != own and LAYERS[other] >= LAYERS[own]:
                bad.append(f"{module} ({own}) -> {target} ({other})")
    assert not bad, "\n".join(sorted(bad))


def test_the_import_graph_has_no_cycle():
    graph = _graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt == "flexjax" or graph.get(nxt) is None:
                continue
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    # a package __init__ that re-exports its own submodules is not a cycle of concerns
    real = [c for c in cycles if not all(p.startswith(c.split(" -> ")[0]) or c.split(" -> ")[0].startswith(p)
                                         for p in c.split(" -> "))]
    assert not real, "\n".join(real)
