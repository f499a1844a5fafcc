"""The soft path (SimOptions.soft_path): sew (and optionally begin the drape) on a membrane softer
by alpha, then go on with the real fabric from the same State to the real equilibrium.

Why: only the static end state is reported, and the simulated time of a run is set by the sewing
pull (capped near close_speed) and by the drape under gravity, bending and contact, not by the
in-plane stiffness; but cotton's stiff membrane sets the explicit step (h ~ 40-46 us against the
knit's 300). With the grid links (kx, ky, kd1, kd2) scaled by alpha the bound is ~1/sqrt(alpha)
longer where the membrane sets it. Bending, mass, friction, contact and the seams' geometry stay as
they are. The seam springs and pull caps follow the soft fabric (its lattice is scaled too:
Integrator's seam_arrays reads the pieces' lattices): the strain cap then strains the soft fabric
as far as the real pull strains the real one, and the seam springs keep their ratio to the fabric.
The multipliers (loads, N) and the pull caps' growth carry over at the switch; the real fabric
then removes the soft fabric's excess strain and the run ends on the usual equilibrium test.

When it switches (measured, session 14, README "Speed"): once the largest seam gap is below
soft_path_gap (5 mm) while sewing. Sewn soft to the end, a tight garment closes its last mm by
stretching the soft fabric round the body, faster than the real one would (the tube's sew 0.26
against 0.37 s), and its drape starts from another place: end states 2-5 x the seed yardstick
from the default's (the tube slid 2.4 mm round the body, GarmentCode's pencil skirt s026 sat
11 mm higher, s017 2.71 mm mean against the seed's 0.58). With the last 5 mm closed on the real
fabric the sew ends when the default's does and the end states land about on the yardstick (skirt
1.83 / 3.35 mm mean / p95 against the seed's 3.03 / 5.70, s017 0.33 / 1.06 against 0.58 / 1.41).
Not the default: at 1/4 the bundled cotton garments took 14-23 % fewer steps (the T-shirt's knit
12 % more), the dress and the trousers ended at 1.1-1.5 x the seed yardstick, and GarmentCode's
circle skirt s012 draped 4.0 s instead of 1.8 from its soft-sewn state (94,592 steps against
52,160) and ended 15 mm (mean) from the default's state against the seed's 0.4.
Draping soft too (soft_path_drape) is not the default either: the drape under gravity and
friction ends elsewhere on the soft fabric (the tube 10-15 mm lower), and after the switch the real fabric took
0.5-0.75 s to pull it back (the recoil decays at the damping rate, not the membrane's: kinetic
damping after the switch froze it, and it moved on at 20-30 cm/s once released).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from .integrator import Integrator
from .model import Model
from .options import SimOptions
from .state import State

SOFT_LINKS = ("kx", "ky", "kd1", "kd2")  # the membrane's link maps (bending kbx, kby stays)


def soft_model(model: Model, alpha: float) -> Model:
    """The model with its membrane alpha times as stiff: the grid links and the pieces' lattices
    (which the seam springs and pull caps are derived from) scaled; bending, masses unchanged."""
    pieces = [dataclasses.replace(p, lattice=dataclasses.replace(p.lattice, kx=alpha * p.lattice.kx,
                                                                  ky=alpha * p.lattice.ky, kd=alpha * p.lattice.kd,
                                                                  shear=alpha * p.lattice.shear))
              for p in model.pieces]
    return model.replaced(pieces=pieces, **{k: alpha * np.asarray(getattr(model, k)) for k in SOFT_LINKS})


def start_soft_path(model: Model, body, opt: SimOptions, pinned: Optional[np.ndarray] = None
                    ) -> tuple[Integrator, Optional["SoftPath"]]:
    """A run's first Integrator and its SoftPath: on the soft model with opt.soft_path < 1, else on
    the model itself (and None)."""
    if opt.soft_path is None or opt.soft_path >= 1.0:
        return Integrator(model, body, opt, pinned), None
    soft = SoftPath(model, opt)
    return Integrator(soft.model, body, opt, pinned), soft


class SoftPath:
    """When the run leaves the soft membrane, and the switch to the real one.

    Switch (soft_path_drape None): once the largest seam gap is below soft_path_gap while sewing,
    at the latest when sewing ends; with soft_path_drape: once the soft drape's drift first passes
    the equilibrium test, at the latest after soft_path_drape s of drape."""

    def __init__(self, model: Model, opt: SimOptions):
        self.alpha = float(opt.soft_path)
        self.drape, self.gap = opt.soft_path_drape, opt.soft_path_gap
        self.model = soft_model(model, self.alpha)
        self.on = True
        self.report: dict = {"alpha": self.alpha}

    def due(self, s: State, first_still: bool, gap_max: float) -> bool:
        """Is it time to switch to the real fabric (after a good chunk whose widest pair was gap_max)?"""
        if not self.on:
            return False
        if s.stage == "sew":
            return self.drape is None and gap_max < self.gap
        return self.drape is None or first_still or s.t_stage >= self.drape

    def switch(self, soft: Integrator, model: Model, body, opt: SimOptions, pinned: Optional[np.ndarray],
               s: State, stages) -> Integrator:
        """The real fabric's Integrator, carrying what the soft one learnt on the way: the held pulls'
        growth, the routes' ways round, the body contacts (stuck particles' anchors, clearances).
        The drift windows start afresh (stages.backed_off): the calm is measured on the real fabric."""
        real = Integrator(model, body, opt, pinned)
        real.held, real.way = soft.held, soft.way
        real.carry_contacts(soft)
        self.on = False
        stages.backed_off()
        self.report.update(t_switch=float(s.t), steps_soft=int(s.steps), dt_soft_us=float(soft.h * 1e6),
                           dt_real_us=float(real.h * 1e6))
        return real
