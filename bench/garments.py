"""Garment runs shared by sections 1 and 2: each (pattern, cell, safety, join) is simulated once.

The bonding runs at the default safety of the Pareto sweep are the "bonding" side of the join
comparison, so a full run pays for them once. Each row carries its distance to the garment's
reference surface when the reference has been run (the reference is always run first by
pareto; join alone runs none).
"""

from __future__ import annotations

import numpy as np

from .common import build, get_body, guarded, simulate_model, sim_options, surface_distance_mm, time_caps
from .config import BenchConfig, GarmentSweep


def garment_name(g: GarmentSweep) -> str:
    from pathlib import Path
    return Path(str(g.pattern)).stem


class GarmentRuns:
    """Cache of garment runs (rows only: meshes are dropped after the distance is measured)."""

    def __init__(self, cfg: BenchConfig, log=print):
        self.cfg = cfg
        self.log = log
        self.rows: dict[tuple, dict] = {}
        self.refs: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # garment -> (vertices, faces)

    def get(self, g: GarmentSweep, cell: float, safety: float, join: str = "bonding",
            reference: bool = False) -> dict:
        key = (garment_name(g), float(cell), float(safety), join)
        if key in self.rows:
            return self.rows[key]
        name = key[0]
        holder: dict = {}

        def case() -> dict:
            model = build(g.pattern, cell, join)
            sim = sim_options(safety=safety, wall_cap_s=self.cfg.case_wall_cap_s,
                              **time_caps(self.cfg.garment_time_caps))
            run = simulate_model(model, get_body(self.cfg.body), sim)
            mesh = run.mesh()
            holder["mesh"] = (np.asarray(mesh.vertices), np.asarray(mesh.faces))
            row = dict(run.row)
            ref = self.refs.get(name)
            if ref is not None and not reference:
                row.update(surface_distance_mm(holder["mesh"][0], *ref))
            elif reference:
                row.update(dist_mean_mm=0.0, dist_p95_mm=0.0, dist_max_mm=0.0)
            return row

        row = guarded(case, garment=name, join=join, cell_cm=cell, safety=safety, reference=reference)
        if reference and row["status"] == "ok":
            self.refs[name] = holder["mesh"]
        self.rows[key] = row
        self.log(f"  {name:8s} {join:7s} b={cell:<4g} safety={safety:<5g} "
                 + (f"{row.get('wall_s', 0):7.1f} s wall, {row.get('particles', 0):6,d} particles, "
                    f"{row.get('stop_reason')}, backoffs {row.get('backoffs')}"
                    if row["status"] == "ok" else f"{row['error_type']}: {row['error'][:120]}"))
        return row

    def reference(self, g: GarmentSweep) -> dict:
        return self.get(g, g.ref[0], g.ref[1], "bonding", reference=True)

    def default_cell(self, g: GarmentSweep) -> float:
        """The default cell size, or the swept one nearest to it when the preset skips it."""
        if g.run_default:
            return self.cfg.default_cell
        return min(set(g.cells) or {g.ref[0]}, key=lambda c: (abs(c - self.cfg.default_cell), -c))

    def default(self, g: GarmentSweep) -> dict:
        """The row of the default setting (or of the nearest swept cell, at the default safety)."""
        row = self.get(g, self.default_cell(g), self.cfg.default_safety)
        return dict(row, is_default=g.run_default)
