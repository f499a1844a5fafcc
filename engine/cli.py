"""`seamsim` command line: patterns, validate, fabrics, discretize (more subcommands per stage)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .pattern import DEFAULT_MAX_PARTICLES, PatternError, check_pattern, load_pattern

PATTERNS_DIR = Path(__file__).resolve().parent.parent / "patterns"


def bundled_patterns() -> dict[str, Path]:
    """Bundled sample patterns by name (patterns/<name>.json)."""
    return {p.stem: p for p in sorted(PATTERNS_DIR.glob("*.json"))}


def resolve_pattern_path(arg: str) -> Path:
    """A file path, or the name of a bundled pattern."""
    p = Path(arg)
    if p.exists() or p.suffix:
        return p
    return bundled_patterns().get(arg, p)


def cmd_patterns(args: argparse.Namespace) -> int:
    rows = []
    for name, path in bundled_patterns().items():
        geom, probs = check_pattern(path)
        if geom is None:
            rows.append(f"{name:12s} INVALID ({sum(p.level == 'error' for p in probs)} errors)  {path}")
        else:
            area = sum(p.polygon.area for p in geom.pieces)
            rows.append(f"{name:12s} {len(geom.pieces):2d} pieces {len(geom.seams):3d} seams  "
                        f"{area * 1e4:8.0f} cm^2  {path}")
    print("\n".join(rows) if rows else f"no patterns in {PATTERNS_DIR}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    geom, probs = check_pattern(resolve_pattern_path(args.file), max_particles=args.max_particles)
    for p in probs:
        print(p, file=sys.stdout if geom is not None else sys.stderr)
    if geom is None:
        n = sum(p.level == "error" for p in probs)
        print(f"{args.file}: {n} error(s)", file=sys.stderr)
        return 2
    print(geom.summary())
    print(f"{args.file}: valid")
    return 0


def cmd_fabrics(args: argparse.Namespace) -> int:
    from .fabrics import presets
    print(f"{'name':20s} {'g/m2':>6s} {'warp N/m':>9s} {'weft N/m':>9s} {'shear':>7s} {'B warp uNm':>10s} {'B weft':>7s}  description")
    for f in presets().values():
        print(f"{f.name:20s} {f.areal_density * 1e3:6.0f} {f.stretch_warp:9.1f} {f.stretch_weft:9.1f} {f.shear:7.1f} "
              f"{f.bending_warp * 1e6:10.2f} {f.bending_weft * 1e6:7.2f}  {f.description}")
    print("\nsource: " + next(iter(presets().values())).source)
    return 0


def cmd_discretize(args: argparse.Namespace) -> int:
    from .model import build_model
    from .seams import SeamError
    try:
        geom = load_pattern(resolve_pattern_path(args.file),
                            cell_override_m=args.cell_cm / 100 if args.cell_cm else None)
        model = build_model(geom, join=args.join)
    except (PatternError, SeamError) as e:
        print(e, file=sys.stderr)
        return 2
    print(model.summary())
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="seamsim", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("patterns", help="list the bundled patterns")
    s.set_defaults(fn=cmd_patterns)
    s = sub.add_parser("validate", help="validate a pattern file (exit 2 and every problem if invalid)")
    s.add_argument("file")
    s.add_argument("--max-particles", type=int, default=DEFAULT_MAX_PARTICLES)
    s.set_defaults(fn=cmd_validate)
    s = sub.add_parser("fabrics", help="list the fabric presets (SI units) and their source")
    s.set_defaults(fn=cmd_fabrics)
    s = sub.add_parser("discretize", help="print the square-grid discretisation of a pattern")
    s.add_argument("file")
    s.add_argument("--cell-cm", type=float)
    s.add_argument("--join", choices=["bonding", "naive"], default="bonding")
    s.set_defaults(fn=cmd_discretize)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.fn(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
