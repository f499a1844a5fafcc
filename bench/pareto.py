"""Section 1: run time against error (cell size b x step safety factor), the Pareto front.

Error of a run: its final surface against the garment's reference run (the finest setting of the
sweep): distance of every vertex of the run's mesh to the reference mesh, mean and p95 (mm); plus
the run's own absolute metrics (seam gap, seam length error, outline deviation, penetration).
Time: SimResult.wall_s (excludes numba compilation, which warm_up() did before; and the model
build). A safety above ~1 may trigger the back-off guard (h halved): the `backoffs` column says.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import fmt, log_axes, plot_files, pyplot, save_figure, write_table
from .config import BenchConfig
from .garments import GarmentRuns, garment_name

ERRORS = (("dist_p95_mm", "surface distance to reference, p95 (mm)"),
          ("dist_mean_mm", "surface distance to reference, mean (mm)"),
          ("seam_gap_max_mm", "seam gap max (mm)"),
          ("seam_length_error_max", "seam length error max (fraction)"),
          ("outline_deviation_max_mm", "outline deviation max (mm)"),
          ("penetration_max_mm", "penetration max (mm)"))
LOG_FLOOR = 1e-4  # zeros are drawn here on the log axes


def pareto_mask(t: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Points not dominated by another (one at most as slow AND at most as wrong, better in one)."""
    n = len(t)
    keep = np.ones(n, bool)
    for i in range(n):
        dom = (t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i]))
        keep[i] = not dom.any()
    return keep


def run(cfg: BenchConfig, out: Path, runs: GarmentRuns, log=print) -> dict:
    rows: list[dict] = []
    for g in cfg.garments:
        runs.reference(g)
        for cell in g.cells:
            for safety in g.safeties:
                runs.get(g, cell, safety)
        runs.default(g)
        name = garment_name(g)
        rows += [r for k, r in runs.rows.items() if k[0] == name and k[3] == "bonding"]
    _mark_fronts(rows)
    files = write_table(out, "pareto", rows)
    defaults = [dict(runs.default(g), ref_cell_cm=g.ref[0], ref_safety=g.ref[1]) for g in cfg.garments]
    files += write_table(out, "pareto_default", defaults)
    files += plot_files(plot, rows, cfg, out, defaults)
    return {"rows": rows, "defaults": defaults, "files": files, "summary": summary(rows, defaults)}


def _mark_fronts(rows: list[dict]) -> None:
    """Column pareto_<error> (bool) per garment, over the successful runs (the reference joins
    the fronts of the absolute metrics only: its distance to itself is 0 by definition)."""
    for name in sorted({r["garment"] for r in rows}):
        sel = [r for r in rows if r["garment"] == name and r["status"] == "ok"]
        for key, _ in ERRORS:
            pts = [r for r in sel if r.get(key) is not None and not (r["reference"] and key.startswith("dist"))]
            if not pts:
                continue
            mask = pareto_mask(np.array([r["wall_s"] for r in pts]), np.array([r[key] for r in pts]))
            for r, on in zip(pts, mask):
                r[f"pareto_{key}"] = bool(on)


def plot(rows: list[dict], cfg: BenchConfig, out: Path, defaults: list[dict]) -> Path:
    plt = pyplot()
    names = sorted({r["garment"] for r in rows}, key=[garment_name(g) for g in cfg.garments].index)
    fig, axes = plt.subplots(len(names), len(ERRORS), figsize=(3.4 * len(ERRORS), 3.0 * len(names)), squeeze=False)
    cells = sorted({r["cell_cm"] for r in rows})
    cmap = plt.get_cmap("viridis")
    markers = dict(zip(sorted({r["safety"] for r in rows}), "osD^vP*"))
    for gi, name in enumerate(names):
        sel = [r for r in rows if r["garment"] == name and r["status"] == "ok"]
        ref = next((r for r in rows if r["garment"] == name and r["reference"]), None)
        d = next((d for d in defaults if d["garment"] == name and d["status"] == "ok"), None)
        for ei, (key, label) in enumerate(ERRORS):
            ax = axes[gi][ei]
            pts = [r for r in sel if r.get(key) is not None and not (r["reference"] and key.startswith("dist"))]
            for r in pts:
                c = cmap(cells.index(r["cell_cm"]) / max(len(cells) - 1, 1))
                ax.scatter(r["wall_s"], max(r[key], LOG_FLOOR), color=c, marker=markers[r["safety"]],
                           edgecolor="k" if r["backoffs"] else "none", s=36, zorder=3)
                if d is not None and (r["cell_cm"], r["safety"]) == (d["cell_cm"], d["safety"]):
                    ax.annotate("default" if d.get("is_default") else f"nearest default (b={d['cell_cm']:g})",
                                (r["wall_s"], max(r[key], LOG_FLOOR)), xytext=(5, 5), textcoords="offset points",
                                fontsize=8, weight="bold")
            front = sorted((r for r in pts if r.get(f"pareto_{key}")), key=lambda r: r["wall_s"])
            if front:
                ax.step([r["wall_s"] for r in front], [max(r[key], LOG_FLOOR) for r in front], where="post",
                        color="crimson", lw=1.2, zorder=2, label="Pareto front")
            log_axes(ax)
            if gi == len(names) - 1:
                ax.set_xlabel("wall time (s)")
            if ei == 0:
                refs = f"ref b={ref['cell_cm']:g} s={ref['safety']:g}" if ref else "no reference"
                ax.set_ylabel(f"{name}\n({refs})")
            ax.set_title(label, fontsize=8)
    handles = [plt.Line2D([], [], ls="", marker="o", color=cmap(i / max(len(cells) - 1, 1)), label=f"b = {c:g} cm")
               for i, c in enumerate(cells)]
    handles += [plt.Line2D([], [], ls="", marker=m, color="grey", label=f"safety {s:g}") for s, m in markers.items()]
    handles += [plt.Line2D([], [], color="crimson", label="Pareto front"),
                plt.Line2D([], [], ls="", marker="o", color="w", markeredgecolor="k", label="back-off(s)")]
    fig.legend(handles=handles, loc="upper center", ncol=min(len(handles), 8), fontsize=8, bbox_to_anchor=(0.5, 1.02))
    fig.suptitle(f"run time against error (zeros drawn at {LOG_FLOOR:g}; the reference run is left out of the "
                 "distance panels)", y=1.05, fontsize=10)
    return save_figure(fig, out, "pareto")


def summary(rows: list[dict], defaults: list[dict]) -> list[str]:
    lines = []
    for d in defaults:
        if d["status"] != "ok":
            lines.append(f"{d['garment']}: default setting failed: {d['error_type']}: {d['error'][:100]}")
            continue
        what = "default" if d.get("is_default") else "nearest to default"
        lines.append(f"{d['garment']}: {what} b={d['cell_cm']:g} cm safety {d['safety']:g}: {fmt(d['wall_s'])} s, "
                     f"dist to ref (b={d['ref_cell_cm']:g}, {d['ref_safety']:g}) mean {fmt(d.get('dist_mean_mm'))} / "
                     f"p95 {fmt(d.get('dist_p95_mm'))} mm, seam gap {fmt(d['seam_gap_max_mm'])} mm, outline dev "
                     f"{fmt(d['outline_deviation_max_mm'])} mm, pen {fmt(d['penetration_max_mm'])} mm")
    bad = [r for r in rows if r["status"] != "ok"]
    back = [r for r in rows if r["status"] == "ok" and r["backoffs"]]
    lines.append(f"{len(rows)} runs, {len(bad)} failed, {len(back)} with back-offs"
                 + (f" (safety {sorted({r['safety'] for r in back})})" if back else ""))
    return lines
