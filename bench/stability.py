"""Section 3: stability stress test, adversarial scenes, long-run energy of undamped leapfrog.

Maps (each cell one short sew + drape of a small scene, two panels sewn in free space):
  A  h / automatic bound (safety 1: 2 / sqrt(lambda_max), Lanczos) x stretch stiffness scale (kx, ky, kd1, kd2)
  B  h / automatic bound x particle mass scale (mass and inv_mass together)
  C  SimOptions.close_speed x seam_strain_cap (automatic h)
The bound is recomputed for the scaled model, so a row of A at factor 0.9 is the engine's own
choice (safety 0.9) for that stiffness. Outcome per cell: "stable" (no back-off), "recovered"
(the guard halved h: backoffs > 0, the run finished), "failed" (an exception: its type and
message are recorded). energy_growth = max / final sampled elastic energy.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from engine import kernels
from .common import (build, finite_state, fmt, get_body, guarded, pattern_dict, plot_files, pyplot, save_figure,
                     sim_options, simulate_model, write_table)
from .config import BenchConfig, StabilityConfig

OUTCOMES = ("stable", "recovered", "failed")


def two_panels(cell_cm: float = 1.0, h_a: float = 10.0, h_b: float = 10.0, gap_cm: float = 4.0,
               fabric: str = "gray-interlock") -> dict:
    """Panel a's right edge sewn to panel b's left edge, b placed gap_cm to the right (as in the tests)."""
    def rect(name, w, h, tx=0.0, ty=0.0):
        return {"name": name, "outline": [[0, 0], [w, 0], [w, h], [0, h]],
                "placement": {"translation": [tx, ty, 0.0]}}
    return {"units": "cm", "cell_size": cell_cm, "fabric": fabric,
            "pieces": [rect("a", 12, h_a), rect("b", 12, h_b, tx=12 + gap_cm, ty=(h_a - h_b) / 2)],
            "seams": [{"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}]}


def scaled(model, stiffness: float = 1.0, mass: float = 1.0):
    """The model with its link stiffness and its masses scaled (a new Model: a Model is never edited)."""
    return model.replaced(kx=model.kx * stiffness, ky=model.ky * stiffness, kd1=model.kd1 * stiffness,
                          kd2=model.kd2 * stiffness, mass=model.mass * mass, inv_mass=model.inv_mass / mass)


def bound_dt(model, sim) -> float:
    """The automatic step bound at safety 1 for this model and these seam options."""
    from engine.integrator import auto_dt, seam_arrays
    return auto_dt(model, seam_arrays(model, sim), 1.0)


def outcome(row: dict) -> str:
    if row["status"] != "ok":
        return "failed"
    return "recovered" if row.get("backoffs") else "stable"


def _cell(sc: StabilityConfig, dt_factor: Optional[float] = None, stiffness: float = 1.0, mass: float = 1.0,
          **sim_kw) -> dict:
    """One map cell: build, scale, pick h, run; the row of numbers."""
    model = scaled(build(two_panels(sc.scene_cell_cm)), stiffness, mass)
    base = dict(sew_time_max=sc.sew_time_max, drape_time_max=sc.drape_time_max, wall_cap_s=sc.case_wall_cap_s,
                **sim_kw)
    bound = bound_dt(model, sim_options(**base))
    dt = dt_factor * bound if dt_factor is not None else None
    run = simulate_model(model, None, sim_options(dt=dt, **base))
    r = run.row
    eq = r["stop_reason"].startswith("equilibrium")
    return dict(r, bound_dt_us=bound * 1e6, final_dt_factor=run.result.dt / bound,
                time_to_equilibrium_s=r["sim_time_s"] if eq else None)


def maps(sc: StabilityConfig, log=print) -> list[dict]:
    rows = []
    grids = (("A", "dt_factor", sc.dt_factors, "stiffness", sc.stiffness_scales),
             ("B", "dt_factor", sc.dt_factors, "mass", sc.mass_scales),
             ("C", "close_speed", sc.close_speeds, "seam_strain_cap", sc.strain_caps))
    for name, xk, xs, yk, ys in grids:
        for y in ys:
            for x in xs:
                kw = {xk: x, yk: y}
                r = guarded(lambda kw=kw: _cell(sc, **kw), map=name, x_name=xk, x=x, y_name=yk, y=y)
                r["outcome"] = outcome(r)
                rows.append(r)
        n = {o: sum(r["outcome"] == o for r in rows if r["map"] == name) for o in OUTCOMES}
        log(f"  map {name} ({xk} x {yk}): {n}")
    return rows


def plot_maps(rows: list[dict], out: Path) -> Path:
    plt = pyplot()
    from matplotlib.colors import ListedColormap
    names = list(dict.fromkeys(r["map"] for r in rows))
    fig, axes = plt.subplots(1, len(names), figsize=(5.0 * len(names), 3.8), squeeze=False)
    cmap = ListedColormap(["#4caf50", "#ff9800", "#e53935"])
    for ax, name in zip(axes[0], names):
        sel = [r for r in rows if r["map"] == name]
        xs = list(dict.fromkeys(r["x"] for r in sel))
        ys = list(dict.fromkeys(r["y"] for r in sel))
        img = np.full((len(ys), len(xs)), np.nan)
        for r in sel:
            i, j = ys.index(r["y"]), xs.index(r["x"])
            img[i, j] = OUTCOMES.index(r["outcome"])
            teq = r.get("time_to_equilibrium_s")
            txt = ("x" if r["outcome"] == "failed" else
                   (f"{r['backoffs']}b " if r["outcome"] == "recovered" else "") + (f"{teq:.2g}s" if teq else "cap"))
            ax.text(j, i, txt, ha="center", va="center", fontsize=7)
        ax.imshow(img, cmap=cmap, vmin=-0.5, vmax=2.5, origin="lower", aspect="auto")
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set_xlabel(sel[0]["x_name"])
        ax.set_ylabel(sel[0]["y_name"])
        ax.set_title(f"map {name}", fontsize=9)
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(3)]
    fig.legend(handles, ["stable", "recovered (n b: back-offs)", "failed"], loc="upper center", ncol=3, fontsize=8,
               bbox_to_anchor=(0.5, 1.08))
    fig.suptitle("text: simulated time to equilibrium (cap: time cap reached)", y=0.99, fontsize=8)
    return save_figure(fig, out, "stability_map")


# --------------------------------------------------------------------------------------------
# Adversarial scenes


def _scene_inside_body(sc: StabilityConfig) -> tuple:
    pat = pattern_dict("tube")
    for p in pat["pieces"]:
        p["placement"]["wrap"]["radius"] = 8.0  # the torso is ~30 cm across: the pieces start inside it
    pat["cell_size"] = 3.0
    return pat, get_body("default"), {}


def _scene_far_seam(sc: StabilityConfig) -> tuple:
    return two_panels(2.0, gap_cm=50.0), None, {"sew_time_max": 3.0}


def _scene_unequal(ratio: float) -> Callable:
    def scene(sc: StabilityConfig) -> tuple:
        return two_panels(2.0, h_a=10.0 * ratio, h_b=10.0), None, {"sew_time_max": 2.0}
    return scene


def _scene_spike(sc: StabilityConfig) -> tuple:
    half = 1.0  # cm: apex angle 2 atan(half / length) = 5 degrees
    length = half / math.tan(math.radians(2.5))
    pat = two_panels(1.0)
    pat["pieces"][0]["outline"] = [[0, 0], [12, 0], [12, 10], [6 + half, 10], [6, 10 + length], [6 - half, 10], [0, 10]]
    return pat, None, {}


def _thin_plate_body():
    """A 30 x 30 cm plate 3 mm thick (thinner than the 5 mm SDF spacing) at y = 0."""
    import trimesh
    from engine.body import body_from_arrays
    box = trimesh.creation.box(extents=(0.30, 0.003, 0.30))
    return body_from_arrays(np.asarray(box.vertices), np.asarray(box.faces), name="thin-plate")


def _scene_thin_body(sc: StabilityConfig) -> tuple:
    pat = {"units": "cm", "cell_size": 1.0, "fabric": "cotton",
           "pieces": [{"name": "sheet", "outline": [[-10, -10], [10, -10], [10, 10], [-10, 10]],
                       "placement": {"translation": [0, 5.0, 0], "rotation_deg": [-90, 0, 0]}}]}
    return pat, _thin_plate_body(), {"drape_time_min": 0.3}


ADVERSARIAL: dict[str, tuple[Callable, str]] = {
    "start_inside_body": (_scene_inside_body, "tube pieces wrapped at r = 8 cm, inside the torso"),
    "seam_50cm_apart": (_scene_far_seam, "two panels whose seam sides start 50 cm apart"),
    "unequal_2.9_to_1": (_scene_unequal(2.9), "a 2.9:1 eased seam (the validator accepts up to 3:1)"),
    "unequal_3.2_to_1": (_scene_unequal(3.2), "a 3.2:1 seam: the validator must reject it clearly"),
    "spike_5deg": (_scene_spike, "a piece with a 5 degree spike (a hem thinner than the cell)"),
    "thin_body_part": (_scene_thin_body, "a sheet dropped on a 3 mm plate (SDF spacing 5 mm)"),
}


def _adversarial_case(sc: StabilityConfig, scene: Callable) -> dict:
    pat, body, kw = scene(sc)
    model = build(pat)
    sim = sim_options(**dict(dict(drape_time_max=sc.adversarial_drape_s, wall_cap_s=sc.case_wall_cap_s), **kw))
    run = simulate_model(model, body, sim)
    r = dict(run.row)
    if body is not None and body.name == "thin-plate":
        live = model.inv_mass.reshape(-1) > 0
        y = run.result.x[live, 1]
        r["sheet_y_median_mm"] = float(np.median(y)) * 1e3  # the plate's top is at +1.5 mm
        r["fell_through"] = bool(np.median(y) < -0.0015)
    r["all_finite"] = finite_state(run.result.x, run.result.v, run.result.xe)
    return r


def adversarial(sc: StabilityConfig, log=print) -> list[dict]:
    rows = []
    for name, (scene, what) in ADVERSARIAL.items():
        r = guarded(lambda scene=scene: _adversarial_case(sc, scene), scene=name, description=what)
        r["clear_error"] = bool(r["status"] == "ok" or (r.get("error") and len(r["error"]) > 10))
        rows.append(r)
        log(f"  {name:18s} " + (f"ok: {r['stop_reason']}, gap {fmt(r['seam_gap_max_mm'])} mm, pen "
                                 f"{fmt(r['penetration_max_mm'])} mm, finite {r['all_finite']}"
                                 if r["status"] == "ok" else f"{r['error_type']}: {r['error'][:110]}"))
    return rows


# --------------------------------------------------------------------------------------------
# Energy of the undamped leapfrog


def energy_drift(sc: StabilityConfig) -> dict:
    """Undamped free sheet, stretched 3 % with a seeded out-of-plane ripple, v = 0: how the total
    (elastic + kinetic) energy moves over sc.energy_steps steps at h = 0.9 x the bound."""
    from engine.simulate import grid_energy_of
    n = sc.energy_grid
    pat = {"units": "cm", "cell_size": 1.0, "fabric": "cotton",
           "pieces": [{"name": "sheet", "outline": [[0, 0], [n - 1, 0], [n - 1, n - 1], [0, n - 1]]}]}
    model = build(pat)
    H, W = model.H, model.W
    N = H * W
    rng = np.random.default_rng(0)
    x = model.x0.reshape(N, 3).copy() * 1.03
    x[:, 2] += rng.normal(0.0, 1e-3, N) * (model.mass.reshape(N) > 0)
    v = np.zeros((N, 3))
    h = 0.9 * bound_dt(model, sim_options())
    every = max(1, sc.energy_steps // 2000)
    m = model.mass.reshape(N)
    e = _run_energy(model, x, v, h, sc.energy_steps, every)
    e0 = float(e[0])
    steps = np.arange(len(e)) * every
    slope = float(np.polyfit(steps, e, 1)[0]) if len(e) > 2 else 0.0
    half = len(e) // 2
    return {"particles": int((m > 0).sum()), "steps": int(sc.energy_steps), "dt_us": h * 1e6,
            "energy0_j": e0, "drift_per_1e5_steps_rel": slope * 1e5 / e0,
            "mean_shift_last_vs_first_half_rel": float((e[half:].mean() - e[:half].mean()) / e0),
            "oscillation_max_rel": float(np.abs(e / e0 - 1).max()), "final_rel": float(e[-1] / e0),
            "elastic_final_j": grid_energy_of(model, x), "finite": finite_state(x, v),
            "_series": (steps, e)}


def _run_energy(model, x, v, h, steps, every) -> np.ndarray:
    """Step with the engine's step loop (engine.step.run_steps on the bare grid: no seams, contact,
    drag or damping) in chunks of `every`; the energy before each chunk."""
    from engine.step import grid_group, grid_only, run_steps
    N = model.H * model.W
    m = model.mass.reshape(N)
    args = (model.rest, model.kx, model.ky, model.kd1, model.kd2, model.kbx, model.kby)
    grid = grid_only(x, v, grid_group(*args, model.spans), np.array(model.inv_mass.reshape(N)), h)
    out = np.empty(steps // every + 1)
    x3 = x.reshape(model.H, model.W, 3)
    for c in range(len(out)):
        out[c] = kernels.grid_energy(x3, *args) + 0.5 * float((m[:, None] * v * v).sum())
        if c == len(out) - 1:
            break
        run_steps(every, *grid, None, None, None, None)
    return out


def plot_energy(series, out: Path) -> Path:
    plt = pyplot()
    steps, e = series
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.plot(steps, e / e[0], lw=0.6)
    ax.set_xlabel("step")
    ax.set_ylabel("E / E0 (elastic + kinetic)")
    ax.set_title("undamped leapfrog, free sheet", fontsize=9)
    ax.grid(True, alpha=0.3)
    return save_figure(fig, out, "energy_drift")


def run(cfg: BenchConfig, out: Path, log=print) -> dict:
    sc = cfg.stability
    rows = maps(sc, log)
    files = write_table(out, "stability", rows) + plot_files(plot_maps, rows, out)
    adv = adversarial(sc, log) if sc.adversarial else []
    if adv:
        files += write_table(out, "adversarial", adv)
    en = guarded(lambda: energy_drift(sc), case="undamped_free_sheet")
    series = en.pop("_series", None)
    files += write_table(out, "energy_drift", [en])
    if series is not None:
        files += plot_files(plot_energy, series, out)
    return {"rows": rows, "adversarial": adv, "energy": en, "files": files, "summary": summary(rows, adv, en)}


def summary(rows: list[dict], adv: list[dict], en: dict) -> list[str]:
    lines = []
    for name in dict.fromkeys(r["map"] for r in rows):
        sel = [r for r in rows if r["map"] == name]
        n = {o: sum(r["outcome"] == o for r in sel) for o in OUTCOMES}
        fails = sorted({(r["x"], r["y"]) for r in sel if r["outcome"] == "failed"})
        lines.append(f"map {name} ({sel[0]['x_name']} x {sel[0]['y_name']}): {n['stable']} stable, {n['recovered']} "
                     f"recovered, {n['failed']} failed" + (f" at {fails[:6]}" if fails else ""))
    for r in adv:
        lines.append(f"{r['scene']}: " + ("ok" if r["status"] == "ok" else f"{r['error_type']}: {r['error'][:90]}")
                     + ("" if r["status"] != "ok" else f", finite {r.get('all_finite')}, pen "
                        f"{fmt(r.get('penetration_max_mm'))} mm, gap {fmt(r.get('seam_gap_max_mm'))} mm"))
    if en["status"] == "ok":
        lines.append(f"undamped leapfrog, {en['steps']:,} steps: drift {en['drift_per_1e5_steps_rel']:+.2e} E0 per 1e5 "
                     f"steps, oscillation {en['oscillation_max_rel']:.2e} E0")
    else:
        lines.append(f"energy drift failed: {en['error_type']}: {en['error'][:100]}")
    return lines
