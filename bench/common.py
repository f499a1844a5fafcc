"""Shared helpers of the benchmark: tables, machine description, guarded cases, runs, distances.

Why one module: every section writes the same kind of table, catches failures the same way
(a failing case is a row with its exception, never the end of the run) and runs the engine
through the same two calls (build a model, simulate it with a preloaded body).
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import platform
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Union

import numpy as np
from engine.metrics import _clean

PatternSpec = Union[str, Path, dict]

# --------------------------------------------------------------------------------------------
# Output


def write_table(out: Path, name: str, rows: list[dict]) -> list[Path]:
    """Write rows as out/name.csv and out/name.json (columns: union of keys, first-seen order)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [_clean(r) for r in rows]
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    csv_path, json_path = out / f"{name}.csv", out / f"{name}.json"
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: _csv_cell(r.get(k)) for k in cols})
    json_path.write_text(json.dumps(rows, indent=1))
    return [csv_path, json_path]


def _csv_cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return v


def write_json(out: Path, name: str, obj: Any) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    p = out / f"{name}.json"
    p.write_text(json.dumps(_clean(obj), indent=1))
    return p


PLOTS_EXTRA = "pip install -e '.[bench]'"  # the extra that brings matplotlib


def has_matplotlib() -> bool:
    """Whether the plots can be drawn; the tables never need matplotlib."""
    import importlib.util
    try:
        return importlib.util.find_spec("matplotlib") is not None
    except (ImportError, ValueError):  # a None entry in sys.modules (blocked) raises ValueError
        return False


def plot_files(plot: Callable[..., Path], *args: Any) -> list[Path]:
    """[plot(*args)] (a PNG), or [] without matplotlib: a plain install still gets every table."""
    return [plot(*args)] if has_matplotlib() else []


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display; benchmarks run headless)."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def log_axes(ax, x: bool = True, y: bool = True) -> None:
    """Log scale with short plain labels at 1, 2, 5 x 10^k (the default 2x10^0 labels overlap)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator
    label = FuncFormatter(lambda v, _: f"{v:.3g}")
    for on, axis, setter in ((x, ax.xaxis, ax.set_xscale), (y, ax.yaxis, ax.set_yscale)):
        if on:
            setter("log")
            axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(label)
            axis.set_minor_locator(NullLocator())
    ax.grid(True, which="both", alpha=0.25)


def save_figure(fig, out: Path, name: str) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    p = out / f"{name}.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
    pyplot().close(fig)
    return p


def _git_commit() -> str | None:
    """The engine's commit (results are only comparable at the same code), or None outside git."""
    import subprocess
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, timeout=10)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """Date, CPU, cores, load and library versions: what a timing needs to be read by others."""
    import numba
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    info = {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": affinity,
        "numba_threads": numba.config.NUMBA_NUM_THREADS,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
        "git_commit": _git_commit(),
    }
    try:
        import warp
        info["warp"] = warp.config.version
    except Exception:  # noqa: BLE001 - optional
        info["warp"] = None
    return info


def write_machine(out: Path, extra: Optional[dict] = None, name: str = "machine") -> dict:
    info = dict(machine_info(), **(extra or {}))
    write_json(out, name, info)
    (out / f"{name}.txt").write_text("".join(f"{k}: {v}\n" for k, v in info.items()))
    return info


# --------------------------------------------------------------------------------------------
# Cases


def error_fields(exc: BaseException) -> dict:
    """How a failed case is recorded: exception type and message (first lines, bounded)."""
    msg = str(exc).strip() or repr(exc)
    return {"status": "error", "error_type": type(exc).__name__, "error": msg[:400],
            "where": "".join(traceback.format_tb(exc.__traceback__, limit=-1)).strip()[-300:]}


def guarded(fn: Callable[[], dict], **meta: Any) -> dict:
    """Run one case; its row is meta + fn()'s dict (status "ok"), or meta + the error."""
    t0 = time.perf_counter()
    try:
        row = dict(meta, status="ok")
        row.update(fn())
    except Exception as exc:  # noqa: BLE001 - a bench case must never end the run
        row = dict(meta, **error_fields(exc))
    row["case_s"] = time.perf_counter() - t0
    return row


def best_time(fn: Callable[[], Any], min_time_s: float, repeats: int = 3) -> float:
    """Seconds per call: the best of `repeats` batches, each batch repeated until min_time_s."""
    fn()  # warm (compilation, caches)
    best = math.inf
    for _ in range(repeats):
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time_s:
                break
        best = min(best, dt / n)
    return best


def finite_state(*arrays: np.ndarray) -> bool:
    return all(bool(np.isfinite(np.asarray(a)).all()) for a in arrays)


# --------------------------------------------------------------------------------------------
# Engine runs


def pattern_source(spec: PatternSpec) -> Union[Path, dict]:
    """A bundled pattern name, a file path or a pattern dict, as engine.assemble.prepare takes it."""
    if isinstance(spec, dict):
        return spec
    from engine.catalogue import resolve_pattern_path
    return resolve_pattern_path(str(spec))


def pattern_dict(spec: PatternSpec) -> dict:
    """A mutable copy of a pattern as a dict (adversarial scenes edit bundled patterns)."""
    src = pattern_source(spec)
    return json.loads(json.dumps(src)) if isinstance(src, dict) else json.loads(Path(src).read_text())


_BODIES: dict[str, Any] = {}


def get_body(spec: Optional[str]):
    """engine.body.load_body, loaded once per process (the mannequin's SDF takes ~1 s from cache)."""
    from engine.body import load_body
    key = str(spec)
    if key not in _BODIES:
        _BODIES[key] = load_body(spec)
    return _BODIES[key]


def build(pattern: PatternSpec, cell_cm: Optional[float] = None, join: str = "bonding"):
    """The compiled Model of a pattern (engine.assemble.prepare without loading a body)."""
    from engine.assemble import AssembleOptions, prepare
    model, _ = prepare(pattern_source(pattern), AssembleOptions(body="none", cell_cm=cell_cm, join=join))
    return model


@dataclass
class Run:
    """One finished simulation: the row of numbers, and what distances and strains need."""

    row: dict
    model: Any
    result: Any
    body: Any

    def mesh(self):
        from engine.export import garment_mesh
        # the pieces mesh, as the committed distance columns were measured (welding moves the seam
        # vertices to their pairs' midpoints: a few tenths of a mm)
        return garment_mesh(self.model, self.result.x, self.result.xe, export="pieces")


def simulate_model(model, body, sim) -> Run:
    """simulate + compute_metrics, plus a few checks of our own (finite state, energy growth)."""
    from engine.metrics import compute_metrics
    from engine.simulate import simulate, warm_up
    compile_s = warm_up()
    res = simulate(model, body, sim)
    m = compute_metrics(model, res, body, compile_s=compile_s)
    keep = ("particles", "links", "steps", "dt", "sim_time_s", "wall_s", "compile_s", "converged", "stop_reason",
            "backoffs", "seam_gap_max_mm", "seam_gap_mean_mm", "seam_length_error_max", "outline_deviation_max_mm",
            "outline_deviation_mean_mm", "penetration_max_mm", "penetrating_particles", "strain_p95", "strain_max", "sleep_potential",
            "self_crossings")
    row = {k: m.get(k) for k in keep}
    row["dt_us"] = res.dt * 1e6
    row["us_per_step"] = res.wall_s / max(res.steps, 1) * 1e6
    row["finite"] = finite_state(res.x, res.v, res.xe)
    row.update(near_seam_strain(model, res.x))
    row["energy_growth"] = energy_growth(res.history.get("energy", []))
    return Run(row=row, model=model, result=res, body=body)


def energy_growth(energy: Iterable[float]) -> Optional[float]:
    """max E / final E of the sampled elastic energy (1 = never above where it ends; a spike shows)."""
    e = np.asarray(list(energy), dtype=float)
    e = e[np.isfinite(e)]
    if len(e) < 2 or e[-1] <= 0:
        return None
    return float(e.max() / e[-1])


def near_seam_strain(model, x: np.ndarray, radius_cells: int = 2) -> dict:
    """Positive strain of the structural links with both ends within radius_cells (Chebyshev, same
    piece) of a seam tie particle: where a join distorts the fabric. Mean, p95, count."""
    from engine.tension import link_strains
    H, W = model.H, model.W
    bond = model.pts.seam >= 0
    idx = model.emb.idx[bond]
    ties = np.zeros(H * W, bool)
    ties[idx[idx >= 0]] = True
    ties = ties.reshape(H, W)
    pid = model.piece_id
    near = np.zeros((H, W), bool)
    r = radius_cells
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            src = np.zeros((H, W), bool)
            spid = np.full((H, W), -2, np.int64)
            ys, yd = slice(max(0, -di), H - max(0, di)), slice(max(0, di), H - max(0, -di))
            xs, xd = slice(max(0, -dj), W - max(0, dj)), slice(max(0, dj), W - max(0, -dj))
            src[yd, xd] = ties[ys, xs]
            spid[yd, xd] = pid[ys, xs]
            near |= src & (spid == pid)
    ls = link_strains(model, x)
    vals = []
    for eps, mask, di, dj in ((ls.weft, ls.weft_mask, 0, 1), (ls.warp, ls.warp_mask, 1, 0)):
        other = np.zeros((H, W), bool)
        other[:H - di, :W - dj] = near[di:, dj:]
        sel = mask & near & other
        vals.append(eps[sel])
    pos = np.maximum(np.concatenate(vals), 0.0)
    return {"near_seam_links": int(len(pos)),
            "near_seam_strain_mean": float(pos.mean()) if len(pos) else None,
            "near_seam_strain_p95": float(np.percentile(pos, 95)) if len(pos) else None}


def surface_distance_mm(points: np.ndarray, ref_vertices: np.ndarray, ref_faces: np.ndarray) -> dict:
    """Distance of every point to the reference triangle surface (mm): mean, p95, max."""
    P = np.ascontiguousarray(points, dtype=np.float64)
    V = np.ascontiguousarray(ref_vertices, dtype=np.float64)
    F = np.ascontiguousarray(ref_faces, dtype=np.int64)
    try:
        import igl
        d = np.sqrt(np.maximum(igl.point_mesh_squared_distance(P, V, F)[0], 0.0))
    except ImportError:  # trimesh's exact query (slower; needs rtree)
        import trimesh
        d = trimesh.proximity.ProximityQuery(trimesh.Trimesh(V, F, process=False)).on_surface(P)[1]
    d = np.asarray(d) * 1e3
    return {"dist_mean_mm": float(d.mean()), "dist_p95_mm": float(np.percentile(d, 95)),
            "dist_max_mm": float(d.max())}


def sim_options(**overrides: Any):
    """engine.simulate.SimOptions with overrides; unknown names are an error (no silent typo)."""
    from engine.simulate import SimOptions
    return SimOptions(**overrides)


def time_caps(caps: Optional[tuple[float, float]]) -> dict:
    """SimOptions keywords of a (sew, drape) simulated-time cap; {} keeps the engine's defaults."""
    if caps is None:
        return {}
    return {"sew_time_max": caps[0], "drape_time_max": caps[1], "drape_time_min": min(caps[1], 0.3)}


def fmt(v: Any, spec: str = ".3g") -> str:
    """A number for the printed summary ('-' for missing)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec) if isinstance(v, (int, float)) else str(v)
