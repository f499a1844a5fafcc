"""The layers import downward only: engine <- server <- bench, tools <- seamsim (the CLI), read from the source (ast).

- no import runs back up a layer (the engine knows nothing of the service, the bench or the CLI);
- no import cycle among the modules (imports inside functions count: a loop is a loop);
- the service uses only the engine's public API: names listed in engine.__all__, imported from engine or
  from the module that defines them, never a private name or a bare engine submodule.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import engine

ROOT = Path(__file__).resolve().parent.parent
LAYERS = {"engine": 0, "server": 1, "bench": 2, "tools": 2, "seamsim": 3}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in LAYERS:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            if "results" in f.parts:
                continue
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = f
    return mods


MODULES = _modules()


def _runtime_nodes(tree: ast.AST):
    """Every node except those under `if TYPE_CHECKING:` (annotations only: never imported at run time)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                todo.extend(child.orelse)
            else:
                todo.append(child)


def _imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every import statement of a module."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out = []
    for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                pre = base[: len(base) - node.level + 1]
                mod = ".".join(pre + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, [a.name for a in node.names], node.lineno))
    return out


def _targets(mod: str, names: list[str]) -> list[str]:
    """Our modules an import loads: `from engine import kernels` loads engine.kernels."""
    subs = [f"{mod}.{n}" for n in names if f"{mod}.{n}" in MODULES]
    if subs:
        return subs
    while mod and mod not in MODULES:
        mod = mod.rpartition(".")[0]
    return [mod] if mod else []


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, path in MODULES.items():
        for mod, names, _ in _imports(m, path):
            for t in _targets(mod, names):
                if t != m and not m.startswith(t + "."):  # a package's own __init__ is not an edge
                    g[m].add(t)
    return g


def test_the_modules_are_found():
    assert {"engine.assemble", "engine.catalogue", "server.app", "seamsim.cli", "bench.run"} <= set(MODULES)


def test_no_import_runs_up_a_layer():
    bad = []
    for m, path in MODULES.items():
        for mod, _, line in _imports(m, path):
            top = mod.split(".")[0]
            if top in LAYERS and LAYERS[top] > LAYERS[m.split(".")[0]]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, "imports up a layer:\n" + "\n".join(bad)


def test_no_import_cycle():
    g = _graph()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(g[m]):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_service_uses_only_the_public_engine_api():
    api = engine._API
    bad = []
    for m, path in MODULES.items():
        if not m.startswith("server"):
            continue
        for mod, names, line in _imports(m, path):
            if mod.split(".")[0] != "engine":
                continue
            where = f"{path.relative_to(ROOT)}:{line}"
            if not names:
                bad.append(f"{where}: import {mod} (import public names, not modules)")
                continue
            sub = mod.partition(".")[2]
            for n in names:
                if n not in engine.__all__:
                    bad.append(f"{where}: {n} from {mod} is not in engine.__all__")
                elif sub and api[n] != sub:
                    bad.append(f"{where}: {n} is defined in engine.{api[n]}, not {mod}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("name", sorted(engine._API))
def test_every_public_name_exists_where_declared(name):
    import importlib
    mod = importlib.import_module(f"engine.{engine._API[name]}")
    assert hasattr(mod, name) and getattr(engine, name) is getattr(mod, name)


def test_submodule_import_does_not_shadow_a_public_function():
    import engine.assemble  # noqa: F401 - the submodule of the same name
    import engine.simulate  # noqa: F401
    assert callable(engine.assemble) and engine.assemble.__module__ == "engine.assemble"
    assert callable(engine.simulate) and engine.simulate.__module__ == "engine.simulate"


def _top_level_graph() -> dict[str, set[str]]:
    """Our modules each module imports at its top level (where numba's compiled callees come from)."""
    g: dict[str, set[str]] = {}
    for m, path in MODULES.items():
        g[m] = set()
        for node in ast.parse(path.read_text(), str(path)).body:
            if isinstance(node, ast.ImportFrom) and node.level:
                base = m.split(".") if path.name == "__init__.py" else m.split(".")[:-1]
                mod = ".".join(base[: len(base) - node.level + 1] + ([node.module] if node.module else []))
                g[m].update(t for t in _targets(mod, [a.name for a in node.names]) if t != "engine")
    return g


def test_the_numba_cache_guard_hashes_every_module_run_steps_compiles_in():
    """engine.KERNEL_SOURCES: run_steps' cached machine code holds the kernels of every module
    engine.step imports, directly or not; one left out of the hash leaves a stale run_steps."""
    g = _top_level_graph()
    seen, todo = set(), ["engine.step"]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(g.get(m, ()))
    files = {MODULES[m].name for m in seen}
    assert files <= set(engine.KERNEL_SOURCES), sorted(files - set(engine.KERNEL_SOURCES))
