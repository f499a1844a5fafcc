"""`seamsim` command line (the top layer): patterns, validate, fabrics, discretize, assemble, batch, serve, bench."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from engine.catalogue import bundled_patterns, patterns_dir, resolve_pattern_path
from engine.pattern import DEFAULT_MAX_PARTICLES, PatternError, check_pattern, load_pattern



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
    print("\n".join(rows) if rows else f"no patterns in {patterns_dir()}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from engine.options import options_from_args
    opt = options_from_args(args)
    geom, probs = check_pattern(resolve_pattern_path(args.file), max_particles=opt.max_particles)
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
    from engine.fabrics import presets
    print(f"{'name':20s} {'g/m2':>6s} {'warp N/m':>9s} {'weft N/m':>9s} {'shear':>7s} {'B warp uNm':>10s} {'B weft':>7s}  description")
    for f in presets().values():
        print(f"{f.name:20s} {f.areal_density * 1e3:6.0f} {f.stretch_warp:9.1f} {f.stretch_weft:9.1f} {f.shear:7.1f} "
              f"{f.bending_warp * 1e6:10.2f} {f.bending_weft * 1e6:7.2f}  {f.description}")
    print("\nsource: " + next(iter(presets().values())).source)
    return 0


def cmd_discretize(args: argparse.Namespace) -> int:
    from engine.model import build_model
    from engine.options import options_from_args
    from engine.seams import SeamError
    opt = options_from_args(args)
    try:
        geom = load_pattern(resolve_pattern_path(args.file),
                            cell_override_m=opt.cell_cm / 100 if opt.cell_cm else None)
        model = build_model(geom, join=opt.join, retie_corners=opt.retie_corners)
    except (PatternError, SeamError) as e:
        print(e, file=sys.stderr)
        return 2
    print(model.summary())
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    """GarmentCode specification (or our format) -> our format, written as editable JSON."""
    from engine.garmentcode import dumps
    from engine.garmentcode_fit import fit_source
    from engine.pattern import read_pattern_json
    src = Path(args.input)
    try:
        data = fit_source(src, args.fit_body) if args.fit_body else read_pattern_json(src)
    except (PatternError, ValueError) as e:
        print(e, file=sys.stderr)
        return 2
    geom, probs = check_pattern(data)
    for p in probs:
        print(p, file=sys.stderr)
    Path(args.output).write_text(dumps(data))
    print(f"wrote {args.output}: {len(data['pieces'])} pieces, {len(data.get('seams', []))} seams"
          + ("" if geom is not None else " (it does not validate: see the errors above)"))
    return 0 if geom is not None else 2


class ProgressBar:
    """One line on stderr: the stage, what it waits for, simulated time, steps/s, seam gap; ends at 100 %.

    The engine's fraction is the share of the stage's time cap; a run that settles early jumps to
    100 % when it ends (the line then says why it stopped).
    """

    WIDTH = 30

    def __init__(self, sim, stream=None):
        self.sim = sim
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.stage = None
        self.last_line = 0.0

    def waits_for(self, stage: str) -> str:
        if stage == "sew":
            return f"sewing until every seam pair welds (at most {self.sim.sew_time_max:g} s)"
        if stage == "drape":
            return f"draping until the garment is at rest (at most {self.sim.drape_time_max:g} s)"
        return stage

    def prepared(self, model, body) -> None:
        where = f"on the body {body.name!r}" if body is not None else "in free space"
        self.stream.write(f"{model.name}: built, {int((model.mass > 0).sum()):,} particles {where}; loading the "
                          "numba kernels (compiled on the first run after an install or a change: a few minutes)\n")
        self.stream.flush()

    def _draw(self, fraction: float, stage: str, t: float, steps: int, rate: float, gap: float, note: str) -> None:
        n = int(max(0.0, min(1.0, fraction)) * self.WIDTH)
        line = (f"[{'#' * n}{'.' * (self.WIDTH - n)}] {fraction * 100:3.0f} % {stage:5s} t={t:6.3f} s "
                f"{steps:8,d} steps {rate:7,.0f}/s gap {gap:6.2f} mm  {note}")
        if self.tty:
            self.stream.write("\r" + line + "\x1b[K")
        else:  # a log file: a line when the stage changes and every 10 s
            import time
            if stage == self.stage and time.monotonic() - self.last_line < 10 and fraction < 1:
                return
            self.last_line = time.monotonic()
            self.stream.write(line + "\n")
        self.stage = stage
        self.stream.flush()

    def __call__(self, p) -> None:
        self._draw(p.fraction, p.stage, p.t, p.steps, p.steps_per_s, p.seam_gap_max_mm, self.waits_for(p.stage))

    def done(self, m: dict) -> None:
        self._draw(1.0, "done", m["sim_time_s"], m["steps"], m["steps"] / max(m["wall_s"], 1e-9),
                   m["seam_gap_max_mm"], f"stopped: {m['stop_reason']}")
        if self.tty:
            self.stream.write("\n")

    def failed(self) -> None:
        if self.tty and self.stage is not None:
            self.stream.write("\n")


def cmd_assemble(args: argparse.Namespace) -> int:
    import json

    from engine.assemble import assemble
    from engine.options import options_from_args
    from engine.seams import SeamError
    from engine.simulate import Cancelled, SimulationError

    from .checks import assemble_arg_problems
    probs = assemble_arg_problems(args)  # numbers are checked by engine.options' argparse types already
    if probs:
        print("\n".join(f"error: {p}" for p in probs), file=sys.stderr)
        return 2
    opt = options_from_args(args)
    bar = None if args.quiet else ProgressBar(opt.sim)
    try:
        res = assemble(resolve_pattern_path(args.pattern), opt, progress=bar, progress_every_s=0.5,
                       on_prepared=bar.prepared if bar else None)
    except (PatternError, SeamError, ValueError) as e:
        if bar:
            bar.failed()
        print(e, file=sys.stderr)
        return 2
    except (SimulationError, Cancelled) as e:
        if bar:
            bar.failed()
        print(f"simulation failed: {e}", file=sys.stderr)
        return 3
    m = res.metrics
    if bar:
        bar.done(m)
    if args.out:
        res.export(args.out)
    if args.metrics:
        Path(args.metrics).write_text(json.dumps(m, indent=2))
    print(f"{res.model.name}: {m['particles']:,} particles, {m['seams']} seams, {m['bonding_particles']:,} bonding particles")
    print(f"  {m['stop_reason']} (converged: {m['converged']}) after {m['steps']:,} steps of {m['dt'] * 1e6:.1f} us = "
          f"{m['sim_time_s']:.2f} s simulated in {m['wall_s']:.1f} s wall (+{m['compile_s']:.1f} s compile), "
          f"{m['backoffs']} back-offs")
    print(f"  sewing ended {m['sew_end'] or '-'} after {m['sew_time_s']:.2f} s")
    print(f"  seam gap max {m['seam_gap_max_mm']:.3f} mm, mean {m['seam_gap_mean_mm']:.3f} mm; seam length error max "
          f"{m['seam_length_error_max'] * 100:.2f} %; outline deviation max {m['outline_deviation_max_mm']:.2f} mm")
    print(f"  penetration max {m['penetration_max_mm']:.2f} mm ({m['penetrating_particles']} particles); strain p50 "
          f"{m['strain_p50'] * 100:.2f} %, p95 {m['strain_p95'] * 100:.2f} %, max {m['strain_max'] * 100:.2f} %")
    print(f"  self-crossings {m['self_crossings']} (cloth edges through cloth; {m['welded_seams']} of {m['seams']} "
          f"seams welded)")
    print(f"  passes: {', '.join(m['passes'])}")
    for w in m.get("warnings") or []:
        print(f"  warning: {w}")
    if args.out:
        print(f"  wrote {args.out}")
    if args.metrics:
        print(f"  wrote {args.metrics}")
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from .batch import BatchError, collect_jobs, run_batch
    from engine.options import SPECS
    base = {k: v for k, v in vars(args).items() if k in SPECS}
    body = base.get("body", "default")
    if body not in ("default", "none") and not Path(body).is_file():
        print(f"error: --body {body}: no such mesh file (or use default / none)", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print("error: --workers must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"error: --out {out}: is a file; give a folder", file=sys.stderr)
        return 2
    try:
        jobs = collect_jobs(args.inputs, base)
        if not jobs:
            raise BatchError("no jobs: the inputs hold no patterns")
        res = run_batch(jobs, out, workers=args.workers, ray_address=args.ray, retry_failed=args.retry_failed,
                        quiet=args.quiet)
    except BatchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    done = sum(r["outcome"] == "done" for r in res.rows)
    print(f"{len(res.rows)} jobs: {done} done ({res.reused} from an earlier run), {res.failed} failed or capped"
          + (f", {len(res.rows) - done - res.failed} not run" if res.interrupted else "")
          + f" in {res.wall_s:.1f} s; summary: {', '.join(str(p) for p in res.summary)}")
    for r in res.rows:
        if r["outcome"] in ("failed", "capped"):
            print(f"  {r['outcome']} {r['source']}: {r['error']}", file=sys.stderr)
    if res.interrupted:
        print("interrupted: run the same command again to resume (finished jobs are kept)", file=sys.stderr)
        return 130
    return 1 if res.failed else 0


def cmd_serve(args: argparse.Namespace) -> int:
    from server import Settings, serve
    kw = dict(data_dir=Path(args.data_dir), host=args.host, port=args.port, demo=args.demo,
              max_queued=args.max_queued, wall_cap_s=args.wall_cap, max_particles=args.max_particles,
              sew_time_max=args.sew_time_max, drape_time_max=args.drape_time_max,
              allowed_hosts=tuple(args.allowed_host or ()))
    if args.token:
        kw["token"] = args.token
    if args.workers:
        kw["concurrency"] = args.workers
    try:
        settings = Settings(**kw)
    except ValueError as e:
        print(f"seamsim serve: {e}", file=sys.stderr)
        return 2
    queue = None
    if args.queue == "ray":
        from server.rayqueue import RayQueue
        queue = RayQueue(settings, args.ray_address or "auto", concurrency=args.workers)
    return serve(settings, queue)


BENCH_MISSING = ("seamsim bench runs from a source checkout: the benchmarks (bench/) and their committed results are "
                 "not part of the installed package. Clone the repository, `pip install -e '.[bench]'` in it and run "
                 "`seamsim bench` (or `python -m bench`) there.")


def _bench_run():
    """bench.run from the source checkout this engine was installed from (editable), or from the cwd."""
    import importlib
    for root in (Path(__file__).resolve().parent.parent, Path.cwd()):
        if (root / "bench" / "run.py").exists():
            if str(root) not in sys.path:
                sys.path.insert(0, str(root))
            return importlib.import_module("bench.run")
    return None


def cmd_bench(args: argparse.Namespace) -> int:
    run = _bench_run()
    if run is None:
        print(BENCH_MISSING, file=sys.stderr)
        return 2
    return run.from_args(args)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="seamsim", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("patterns", help="list the bundled patterns")
    s.set_defaults(fn=cmd_patterns)
    from engine.options import Assembly, add_cli_flags
    s = sub.add_parser("validate", help="validate a pattern file (exit 2 and every problem if invalid)")
    s.add_argument("file")
    add_cli_flags(s, (Assembly,), only={"max_particles"})
    s.set_defaults(fn=cmd_validate)
    s = sub.add_parser("fabrics", help="list the fabric presets (SI units) and their source")
    s.set_defaults(fn=cmd_fabrics)
    s = sub.add_parser("discretize", help="print the square-grid discretisation of a pattern")
    s.add_argument("file")
    add_cli_flags(s, (Assembly,), only={"cell_cm", "join"})
    s.set_defaults(fn=cmd_discretize)
    s = sub.add_parser("convert", help="convert a GarmentCode *_specification.json to our pattern format")
    s.add_argument("input")
    s.add_argument("output")
    s.add_argument("--fit-body", metavar="BODY", help="move the panels from GarmentCode's body to this one "
                   "(default = the bundled mannequin, or a mesh file); see FORMAT.md")
    s.set_defaults(fn=cmd_convert)
    s = sub.add_parser("assemble", help="sew a pattern onto the mannequin (or in free space) and drape it",
                       description="Every option of engine.options, by group (bounds with their units in "
                                   "parentheses).")
    s.add_argument("pattern", help="a pattern file or the name of a bundled pattern")
    s.add_argument("--out", help="result mesh: .glb, .obj or .ply")
    s.add_argument("--metrics", help="write the metrics JSON here")
    s.add_argument("--quiet", action="store_true")
    add_cli_flags(s)
    s.set_defaults(fn=cmd_assemble)
    s = sub.add_parser("batch", help="assemble many patterns (files, folders, globs, manifest CSVs) on all cores or "
                                     "a Ray cluster; results named by content, a re-run resumes",
                       description="Every pattern of the inputs is one job: <id>.glb and <id>.json in --out, named by "
                                   "a hash of the pattern, body, options and engine build, so a re-run skips what is "
                                   "done; summary.csv (and summary.parquet with pyarrow) lists every job. A manifest "
                                   "CSV has a 'pattern' column and any option columns (body, fabric, cell_cm, seed, "
                                   "...); the flags below are every job's defaults.")
    s.add_argument("inputs", nargs="+", metavar="INPUT", help="pattern files (ours or GarmentCode "
                   "*_specification.json), bundled pattern names, folders, globs (quote them), manifest .csv files")
    s.add_argument("--out", required=True, metavar="DIR", help="results folder (made if missing)")
    s.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    s.add_argument("--ray", metavar="ADDRESS", help="run the jobs as Ray tasks: a cluster address (host:port, "
                   "ray://...), auto (the cluster `ray start` made here) or local (a private one on this machine); "
                   "needs `pip install seamsim[cluster]`")
    s.add_argument("--retry-failed", action="store_true", help="run failed jobs again (default: a re-run keeps "
                   "their record; a wall-cap failure runs again by itself when the cap is raised)")
    s.add_argument("--quiet", action="store_true", help="no progress line")
    add_cli_flags(s)
    s.set_defaults(fn=cmd_batch)
    s = sub.add_parser("serve", help="run the web service: REST API, job queue, live view, browser page")
    s.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--data-dir", default="seamsim-data", help="jobs database and results (default ./seamsim-data)")
    s.add_argument("--workers", type=int, help="jobs run at once (default: one per two cores; with --queue ray, "
                                               "the cluster's CPUs)")
    s.add_argument("--queue", choices=["embedded", "ray"], default="embedded",
                   help="where jobs run: embedded (worker threads of this process) or ray (Ray tasks on a cluster; "
                        "needs `pip install seamsim[cluster]`)")
    s.add_argument("--ray-address", metavar="ADDRESS", help="with --queue ray: the cluster (host:port, ray://..., "
                   "auto = the one `ray start` made here, local = a private one; default auto)")
    s.add_argument("--max-queued", type=int, default=32, help="waiting jobs before POST /api/jobs answers 429")
    s.add_argument("--wall-cap", type=float, default=3600.0, help="wall-time cap of one job, s")
    s.add_argument("--max-particles", type=int, default=DEFAULT_MAX_PARTICLES, help="particle cap of one job")
    s.add_argument("--sew-time-max", type=float, help="default cap on simulated sewing time, s")
    s.add_argument("--drape-time-max", type=float, help="default cap on simulated draping time, s")
    s.add_argument("--demo", metavar="PATTERN", help="queue this bundled pattern at start-up (once per data dir)")
    s.add_argument("--token", help="require this secret on every API call and the live view (or set SEAMSIM_TOKEN); "
                                   "needed to bind to anything but loopback")
    s.add_argument("--allowed-host", action="append", metavar="NAME",
                   help="accept this Host header too (a reverse proxy's name); repeatable")
    s.set_defaults(fn=cmd_serve)
    s = sub.add_parser("bench", help="benchmarks: run time against error, bonding vs naive, stability, throughput")
    run = _bench_run()
    if run is not None:
        run.add_arguments(s)
    s.set_defaults(bench_absent=run is None)  # an installed wheel: any arguments, then where the bench is
    s.set_defaults(fn=cmd_bench)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args, extra = ap.parse_known_args(argv)
    if extra and not getattr(args, "bench_absent", False):
        ap.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        rc = int(args.fn(args) or 0)
        sys.stdout.flush()  # inside the guard: a pipe's reader may be gone already
        return rc
    except BrokenPipeError:  # `seamsim fabrics | head`: the reader left; stop quietly, as Unix tools do
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes
        return 1


if __name__ == "__main__":
    sys.exit(main())
