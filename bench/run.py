"""`seamsim bench`: run the sections of a preset, write tables and plots, print a summary.

run_bench(cfg, out) is the entry point (the CLI and the tests call it). Each section is guarded
as a whole too: a bug in one section is recorded in summary.json and the others still run.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

from .config import PRESETS, SECTIONS, BenchConfig

RESULTS_DIR = Path(__file__).resolve().parent / "results"  # the full run's default (committed, bench/results)
QUICK_DIR = Path("out") / "bench-quick"  # --quick's default (out/ is git-ignored)

TITLES = {"pareto": "1. run time against error", "join": "2. bonding against naive join",
          "stability": "3. stability", "throughput": "4. throughput", "warp": "4b. NVIDIA Warp side by side",
          "garments": "5. bundled garments as jobs (speed)", "batch": "6. batch: local pool and Ray",
          "real": "7. real patterns (GarmentCode)"}


def _section(name: str, cfg: BenchConfig, out: Path, runs, log) -> dict:
    from . import batchbench, garment_speed, join, pareto, realpatterns, stability, throughput, warp_compare
    if name == "pareto":
        return pareto.run(cfg, out, runs, log)
    if name == "join":
        return join.run(cfg, out, runs, log)
    if name == "stability":
        return stability.run(cfg, out, log)
    if name == "throughput":
        return throughput.run(cfg, out, log)
    if name == "warp":
        return warp_compare.run(cfg, out, log)
    if name == "garments":
        return garment_speed.run(cfg, out, log)
    if name == "batch":
        return batchbench.run(cfg, out, log)
    if name == "real":
        return realpatterns.run(cfg, out, log)
    raise ValueError(f"unknown section {name!r} (choose from {', '.join(SECTIONS)})")


def run_bench(cfg: BenchConfig, out: Path, sections: Optional[Sequence[str]] = None,
              log: Callable[[str], None] = print) -> dict:
    """Run the preset's sections (or the given ones) into `out`; returns {section: result}.

    Writes machine.json/.txt first, then per section its CSV/JSON tables and PNG plots, and at the
    end summary.txt / summary.json (machine_<sections>.* and summary_<sections>.* when only some
    of the preset's sections run). Never raises for a failing case or section.
    """
    from engine.simulate import warm_up
    from .common import PLOTS_EXTRA, error_fields, has_matplotlib, write_json, write_machine
    from .garments import GarmentRuns
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sections = list(sections or cfg.sections)
    # a run of some sections only writes machine_<sections> / summary_<sections>: the preset's whole
    # run (its committed machine.* and summary.*) stays as it was
    tag = "" if set(sections) >= set(cfg.sections) else "_" + "_".join(sections)
    t0 = time.perf_counter()
    compile_s = warm_up()
    write_machine(out, {"preset": cfg.name, "sections": sections, "numba_compile_s": compile_s,
                        "config": dataclasses.asdict(cfg)}, name="machine" + tag)
    log(f"seamsim bench ({cfg.name}) -> {out}   numba compile/load {compile_s:.1f} s")
    plots = has_matplotlib()
    if not plots:
        log(f"matplotlib is not installed: every table is written, no plots ({PLOTS_EXTRA} brings them)")
    runs = GarmentRuns(cfg, log)
    results: dict = {}
    for name in sections:
        log(f"[{TITLES.get(name, name)}]")
        ts = time.perf_counter()
        try:
            res = _section(name, cfg, out, runs, log)
        except Exception as exc:  # noqa: BLE001 - one broken section must not end the run
            res = dict(error_fields(exc), summary=[f"section failed: {type(exc).__name__}: {exc}"], files=[])
        res["section_s"] = time.perf_counter() - ts
        results[name] = res
    total = time.perf_counter() - t0
    lines = summary_lines(results, total, compile_s)
    if not plots:
        lines.append(f"plots: none (matplotlib is not installed; {PLOTS_EXTRA} brings them)")
    (out / f"summary{tag}.txt").write_text("\n".join(lines) + "\n")
    write_json(out, "summary" + tag, {"total_s": total, "numba_compile_s": compile_s, "plots": plots,
                                "sections": {k: {"summary": v.get("summary", []), "section_s": v["section_s"],
                                                 "files": [Path(f).name for f in v.get("files", [])]}
                                             for k, v in results.items()}})
    log("")
    log("\n".join(lines))
    return results


def summary_lines(results: dict, total: float, compile_s: float) -> list[str]:
    lines = [f"seamsim bench: {total:.0f} s in all (numba compile/load {compile_s:.1f} s, not in any timing)"]
    for name, res in results.items():
        lines.append(f"{TITLES.get(name, name)} ({res['section_s']:.0f} s)")
        lines += [f"  {s}" for s in res.get("summary", [])]
    return lines


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--quick", action="store_true", help="the short preset (< 3 min on 2 cores)")
    ap.add_argument("--out", help=f"output folder (default {RESULTS_DIR} for the full run, {QUICK_DIR} for --quick)")
    ap.add_argument("--sections", nargs="+", choices=SECTIONS, help="run only these sections")
    ap.add_argument("--preset", choices=sorted(PRESETS), help=argparse.SUPPRESS)


def from_args(args: argparse.Namespace) -> int:
    name = args.preset or ("quick" if args.quick else "full")
    cfg = PRESETS[name]
    out = Path(args.out) if args.out else (RESULTS_DIR if name == "full" else QUICK_DIR)
    run_bench(cfg, out, args.sections)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="seamsim bench", description=__doc__)
    add_arguments(ap)
    return from_args(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
