"""Command-line arguments checked before anything is built or simulated.

A bad number or output path is refused at once, with the flag it came from, instead of a traceback
after a whole run. One function, so that generated flags (one options module) can reuse it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Optional

DT_MIN_S, DT_MAX_S = 1e-7, 5e-3  # the automatic step is ~0.1 ms; 5 ms is unstable for any fabric here


def _number(value: Optional[float], flag: str, lo: float, hi: float, unit: str, *, lo_open: bool = False) -> list[str]:
    """value in [lo, hi] (or (lo, hi] with lo_open); None means the flag was not given."""
    if value is None:
        return []
    if not math.isfinite(value) or value < lo or (lo_open and value <= lo) or value > hi:
        span = f"{'above' if lo_open else 'at least'} {lo:g}{unit}" + (f" and at most {hi:g}{unit}" if math.isfinite(hi) else "")
        return [f"{flag} {value:g}: must be {span}"]
    return []


def _output(path: Optional[str], flag: str, suffixes: Optional[tuple[str, ...]] = None) -> list[str]:
    if not path:
        return []
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        return [f"{flag} {path}: unsupported format {p.suffix or '(no suffix)'!r}; use one of {', '.join(suffixes)}"]
    if p.is_dir():
        return [f"{flag} {path}: is a folder; give a file name"]
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        return [f"{flag} {path}: the folder {parent} does not exist"]
    return []


def assemble_arg_problems(args: argparse.Namespace) -> list[str]:
    """Every problem with `seamsim assemble`'s arguments (empty: go ahead)."""
    from engine import FORMATS, MAX_CELL_M, MIN_CELL_M
    probs = _number(getattr(args, "cell_cm", None), "--cell-cm", MIN_CELL_M * 100, MAX_CELL_M * 100, " cm")
    probs += _number(getattr(args, "dt", None), "--dt", DT_MIN_S, DT_MAX_S, " s")
    probs += _number(getattr(args, "wall_cap", None), "--wall-cap", 0.0, math.inf, " s", lo_open=True)
    if getattr(args, "seed", 0) is not None and args.seed < 0:
        probs.append(f"--seed {args.seed}: must be 0 or more")
    body = getattr(args, "body", "default")
    if body not in (None, "default", "none") and not Path(body).is_file():
        probs.append(f"--body {body}: no such mesh file (or use default / none)")
    probs += _output(getattr(args, "out", None), "--out", FORMATS)
    probs += _output(getattr(args, "metrics", None), "--metrics")
    return probs
