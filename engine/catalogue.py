"""The bundled pattern catalogue: `tube`, `skirt`, `dress`, `tshirt`, `trousers` by name.

The patterns live in the repository's top-level patterns/ folder; an installed wheel carries
them too (see patterns_dir). The CLI, the server and the bench look them up here.
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def patterns_dir() -> Path:
    """The folder of the bundled patterns.

    A wheel carries the repository's patterns/ as engine/patterns/ (pyproject.toml maps it); a source
    checkout (and the editable install) reads patterns/ beside the engine package.
    """
    installed = _HERE / "patterns"
    return installed if installed.is_dir() else _HERE.parent / "patterns"


def bundled_patterns() -> dict[str, Path]:
    """Bundled sample patterns by name (patterns/<name>.json)."""
    return {p.stem: p for p in sorted(patterns_dir().glob("*.json"))}


def resolve_pattern_path(arg: str) -> Path:
    """A file path, or the name of a bundled pattern."""
    p = Path(arg)
    if p.exists() or p.suffix:
        return p
    return bundled_patterns().get(arg, p)
