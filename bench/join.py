"""Section 2: bonding particles against the naive join (the paper's central claim).

Same garments and cell sizes, AssembleOptions(join="naive") against "bonding", default safety.
Compared: outline deviation (the staircase), seam length error, and the positive strain of the
structural links near the seams (both ends within 2 cells of a tie particle,
common.near_seam_strain). Then: how fine must the naive grid be to match bonding at the default
cell size in outline deviation, and what would it cost? Read off the runs when a naive grid
matches; otherwise extrapolated with power laws dev ~ b^p and time ~ b^q fitted to the naive runs
(marked "extrapolated"). The numbers are reported whichever way they come out.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from .common import fmt, log_axes, plot_files, pyplot, save_figure, write_table
from .config import BenchConfig
from .garments import GarmentRuns, garment_name

LOG_FLOOR = 1e-6  # zeros are drawn here on the log axes
COMPARED = ("outline_deviation_max_mm", "outline_deviation_mean_mm", "seam_length_error_max", "near_seam_strain_mean",
            "near_seam_strain_p95", "seam_gap_max_mm", "strain_p95", "wall_s", "particles", "stop_reason")


def run(cfg: BenchConfig, out: Path, runs: GarmentRuns, log=print) -> dict:
    side, match = [], []
    for g in cfg.garments:
        name = garment_name(g)
        if not g.naive_cells:
            continue
        target = runs.default_cell(g)
        for cell in sorted(set(g.naive_cells) | {target}, reverse=True):
            b = runs.get(g, cell, cfg.default_safety, "bonding")
            n = runs.get(g, cell, cfg.default_safety, "naive") if cell in g.naive_cells else None
            row = {"garment": name, "cell_cm": cell, "safety": cfg.default_safety}
            for k in COMPARED:
                row[f"bonding_{k}"] = b.get(k) if b["status"] == "ok" else None
                row[f"naive_{k}"] = n.get(k) if n is not None and n["status"] == "ok" else None
            row["bonding_error"] = None if b["status"] == "ok" else f"{b['error_type']}: {b['error']}"
            row["naive_error"] = None if n is None or n["status"] == "ok" else f"{n['error_type']}: {n['error']}"
            side.append(row)
        match.append(naive_to_match(name, side, target))
    files = write_table(out, "join", side) + write_table(out, "join_match", match)
    files += plot_files(plot, side, out)
    return {"rows": side, "match": match, "files": files, "summary": summary(side, match, cfg)}


def _fit(b: np.ndarray, y: np.ndarray) -> Optional[tuple[float, float]]:
    """log y = c + p log b (least squares); None with fewer than two usable points."""
    ok = (b > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return None
    p, c = np.polyfit(np.log(b[ok]), np.log(y[ok]), 1)
    return float(c), float(p)


def naive_to_match(name: str, side: list[dict], target_cell: float) -> dict:
    rows = [r for r in side if r["garment"] == name]
    tgt = next((r for r in rows if r["cell_cm"] == target_cell), None)
    out = {"garment": name, "bonding_cell_cm": target_cell,
           "bonding_outline_deviation_max_mm": tgt and tgt["bonding_outline_deviation_max_mm"],
           "bonding_wall_s": tgt and tgt["bonding_wall_s"]}
    target = out["bonding_outline_deviation_max_mm"]
    naive = [r for r in rows if r["naive_outline_deviation_max_mm"] is not None]
    if target is None or not naive:
        return dict(out, how="no data")
    hit = [r for r in naive if r["naive_outline_deviation_max_mm"] <= target]
    if hit:
        best = max(hit, key=lambda r: r["cell_cm"])
        return dict(out, how="measured", naive_cell_cm=best["cell_cm"],
                    naive_outline_deviation_max_mm=best["naive_outline_deviation_max_mm"],
                    naive_wall_s=best["naive_wall_s"], time_ratio=_ratio(best["naive_wall_s"], out["bonding_wall_s"]))
    b = np.array([r["cell_cm"] for r in naive])
    dev = _fit(b, np.array([r["naive_outline_deviation_max_mm"] for r in naive]))
    tim = _fit(b, np.array([r["naive_wall_s"] or np.nan for r in naive], float))
    if dev is None or dev[1] <= 0:
        return dict(out, how="not reached; no decreasing trend to extrapolate",
                    naive_finest_cell_cm=float(b.min()),
                    naive_finest_outline_deviation_max_mm=min(r["naive_outline_deviation_max_mm"] for r in naive),
                    dev_exponent=dev and dev[1])
    cell = math.exp((math.log(target) - dev[0]) / dev[1])
    t = math.exp(tim[0] + tim[1] * math.log(cell)) if tim else None
    return dict(out, how="extrapolated", naive_cell_cm=cell, naive_outline_deviation_max_mm=target,
                naive_wall_s=t, time_ratio=_ratio(t, out["bonding_wall_s"]), dev_exponent=dev[1],
                time_exponent=tim and tim[1], naive_particles_est=_particles_at(naive, cell))


def _particles_at(naive: list[dict], cell: float) -> Optional[float]:
    r = min(naive, key=lambda r: r["cell_cm"])
    return r["naive_particles"] * (r["cell_cm"] / cell) ** 2 if r["naive_particles"] else None


def _ratio(a, b) -> Optional[float]:
    return a / b if a is not None and b else None


def plot(side: list[dict], out: Path) -> Path:
    plt = pyplot()
    names = list(dict.fromkeys(r["garment"] for r in side))
    keys = (("outline_deviation_max_mm", "outline deviation max (mm)"),
            ("seam_length_error_max", "seam length error max"),
            ("near_seam_strain_p95", "near-seam strain p95"),
            ("wall_s", "wall time (s)"))
    fig, axes = plt.subplots(len(names), len(keys), figsize=(3.4 * len(keys), 2.9 * len(names)), squeeze=False)
    for gi, name in enumerate(names):
        rows = [r for r in side if r["garment"] == name]
        for ki, (k, label) in enumerate(keys):
            ax = axes[gi][ki]
            for join, style in (("bonding", "o-"), ("naive", "s--")):
                pts = [(r["cell_cm"], max(r[f"{join}_{k}"], LOG_FLOOR)) for r in rows if r[f"{join}_{k}"] is not None]
                if pts:
                    ax.plot(*zip(*sorted(pts)), style, label=join)
            log_axes(ax)
            ax.invert_xaxis()
            ax.set_title(label, fontsize=8)
            if gi == len(names) - 1:
                ax.set_xlabel("cell size b (cm)")
            if ki == 0:
                ax.set_ylabel(name)
                ax.legend(fontsize=7)
    return save_figure(fig, out, "join")


def summary(side: list[dict], match: list[dict], cfg: BenchConfig) -> list[str]:
    lines = []
    for m in match:
        name, cell = m["garment"], m["bonding_cell_cm"]
        r = next((r for r in side if r["garment"] == name and r["cell_cm"] == cell), None)
        nv = min((x for x in side if x["garment"] == name and x["naive_outline_deviation_max_mm"] is not None),
                 key=lambda x: abs(x["cell_cm"] - cell), default=None)
        if r:
            lines.append(f"{name}: bonding b={cell:g}: outline dev {fmt(r['bonding_outline_deviation_max_mm'])} mm, "
                         f"seam length err {fmt(r['bonding_seam_length_error_max'])}, near-seam strain p95 "
                         f"{fmt(r['bonding_near_seam_strain_p95'])}"
                         + (f"; naive b={nv['cell_cm']:g}: {fmt(nv['naive_outline_deviation_max_mm'])} mm, "
                            f"{fmt(nv['naive_seam_length_error_max'])}, {fmt(nv['naive_near_seam_strain_p95'])}"
                            if nv else ""))
        if m.get("naive_cell_cm") is not None:
            lines.append(f"  naive matches it at b = {m['naive_cell_cm']:.3g} cm ({m['how']}), "
                         f"~{fmt(m.get('naive_wall_s'))} s = {fmt(m.get('time_ratio'))} x bonding's time")
        else:
            lines.append(f"  naive match: {m['how']}")
    return lines
