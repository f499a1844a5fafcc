"""Command-line arguments checked before anything is built or simulated.

The numbers (cell size, time step, wall cap, seed, ...) are refused by their argparse types, which
engine.options generates from each option's bounds. What is left for here: the files the run
would write or read (output suffix and folder, the body mesh), so that a bad path is refused at
once, naming the flag, instead of a traceback after a whole run.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional


def _output(path: Optional[str], flag: str, suffixes: Optional[tuple[str, ...]] = None) -> list[str]:
    if not path:
        return []
    p = Path(path)
    if p.is_dir():
        return [f"{flag} {path}: is a folder; give a file name"]
    if suffixes is not None and p.suffix.lower() not in suffixes:
        return [f"{flag} {path}: unsupported format {p.suffix or '(no suffix)'!r}; use one of {', '.join(suffixes)}"]
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        return [f"{flag} {path}: the folder {parent} does not exist"]
    return []


def assemble_arg_problems(args: argparse.Namespace) -> list[str]:
    """Every problem with the files `seamsim assemble` would read or write (empty: go ahead)."""
    from engine import FORMATS
    probs = []
    body = getattr(args, "body", "default")
    if body not in (None, "default", "none") and not Path(body).is_file():
        probs.append(f"--body {body}: no such mesh file (or use default / none)")
    probs += _output(getattr(args, "out", None), "--out", FORMATS)
    probs += _output(getattr(args, "metrics", None), "--metrics")
    return probs
