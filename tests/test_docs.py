"""The documents: every `file:function` reference of docs/METHOD.md exists, and no document cites a
file outside the repository (a clone has nothing beside it)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from conftest import ROOT

REF = re.compile(r"`([\w./-]+\.py):([\w.]+)`")
DOCS = [ROOT / "README.md", *ROOT.glob("docs/*.md"), *ROOT.glob("*/README.md"), *ROOT.glob("patterns/*.md")]


def _names(path: Path) -> set[str]:
    """Top-level functions, classes and assignments of a module, and Class.method names."""
    out: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
            if isinstance(node, ast.ClassDef):
                out |= {f"{node.name}.{b.name}" for b in node.body
                        if isinstance(b, (ast.FunctionDef, ast.AsyncFunctionDef))}
        elif isinstance(node, ast.Assign):
            out |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out.add(node.target.id)
    return out


def test_method_references_exist():
    text = (ROOT / "docs" / "METHOD.md").read_text()
    refs = REF.findall(text)
    assert len(refs) >= 40, "docs/METHOD.md should say where each formula lives"
    missing = [f"{f}:{name}" for f, name in refs
               if not (ROOT / f).is_file() or name not in _names(ROOT / f)]
    assert not missing, "docs/METHOD.md names code that does not exist:\n" + "\n".join(missing)


def test_no_document_cites_a_file_outside_the_repository():
    bad = []
    sources = DOCS + [p for d in ("engine", "server", "seamsim", "bench", "tools", "tests")
                      for p in (ROOT / d).rglob("*.py") if "results" not in p.parts]
    for p in sources:
        for k, line in enumerate(p.read_text().splitlines(), 1):
            for m in re.finditer(r"(\.\./[\w./-]*(?:shared|METHOD|STYLE|NOTES)[\w./-]*|\.\./[\w./-]+\.md|/work/\S+"
                                 r"|(?<![\w/])METHOD\.md)", line):
                if p == ROOT / "tests" / "test_docs.py":
                    continue
                bad.append(f"{p.relative_to(ROOT)}:{k}: {m.group(0)}")
    assert not bad, "cite docs/METHOD.md (in the repository) instead:\n" + "\n".join(bad)
