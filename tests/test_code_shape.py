"""The engine's code stays readable: no function over ~80 lines, no cache keyed by id(object)
(read from the source with ast, so a new offender fails here with its file, name and length)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENGINE = ROOT / "engine"
MAX_LINES = 80


def _functions(path: Path):
    """(qualified name, first line, number of lines) of every function in a module, nested ones too;
    a decorator's lines do not count, the docstring does."""
    tree = ast.parse(path.read_text(), str(path))
    todo: list[tuple[ast.AST, str]] = [(tree, "")]
    while todo:
        node, prefix = todo.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                yield name, child.lineno, child.end_lineno - child.lineno + 1
                todo.append((child, name + "."))
            elif isinstance(child, ast.ClassDef):
                todo.append((child, prefix + child.name + "."))
            else:
                todo.append((child, prefix))


def _engine_files() -> list[Path]:
    return sorted(p for p in ENGINE.rglob("*.py") if "__pycache__" not in p.parts)


def test_function_lengths_are_measured_right(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("@dec\ndef f(x):\n    '''doc'''\n    return x\n\n\nclass C:\n    def g(self):\n"
                   "        def h():\n            pass\n        return h\n")
    assert sorted(_functions(src)) == [("C.g", 8, 4), ("C.g.h", 9, 2), ("f", 2, 3)]


def test_no_engine_function_is_over_80_lines():
    long = [f"{p.relative_to(ROOT)}:{line} {name} ({n} lines)"
            for p in _engine_files() for name, line, n in _functions(p) if n > MAX_LINES]
    assert not long, f"functions over {MAX_LINES} lines (split them):\n" + "\n".join(long)


def test_no_cache_keyed_by_object_id():
    """Derived data lives on the Model (built once with it), never in a module cache keyed by id(...):
    an id is reused once its object is freed, so such a cache can hand back another model's data."""
    hits = []
    for p in _engine_files():
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "id":
                hits.append(f"{p.relative_to(ROOT)}:{node.lineno} {ast.unparse(node)}")
    assert not hits, "id(...) in engine/ (keep derived data on the Model):\n" + "\n".join(hits)


UNCACHEABLE = {"get_num_threads", "get_thread_id", "set_num_threads", "ctypes", "cffi"}


def _njit_bodies(path: Path):
    """(name, line, names read) of every function decorated with njit/jit(...) in a module."""
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if not isinstance(node, ast.FunctionDef):
            continue
        decs = [d.func if isinstance(d, ast.Call) else d for d in node.decorator_list]
        if any((isinstance(d, ast.Name) and d.id in ("njit", "jit")) or
               (isinstance(d, ast.Attribute) and d.attr in ("njit", "jit")) for d in decs):
            names = {n.attr for n in ast.walk(node) if isinstance(n, ast.Attribute)}
            names |= {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}
            yield node.name, node.lineno, names


def test_compiled_kernels_can_be_cached():
    """No njit function reads numba's thread count (or a ctypes/cffi pointer): such a dynamic global
    makes numba refuse to cache it and every caller, so each process compiled the step loop again
    (~70 s) until the row-block count came from the caller."""
    bad = [f"{p.relative_to(ROOT)}:{line} {name} reads {sorted(names & UNCACHEABLE)}"
           for p in _engine_files() for name, line, names in _njit_bodies(p) if names & UNCACHEABLE]
    assert not bad, bad
    assert any(True for p in _engine_files() for _ in _njit_bodies(p))  # the walk finds the kernels
