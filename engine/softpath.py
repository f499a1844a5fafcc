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
then removes the soft fabric's excess strain (at garment loads cotton strains ~1e-4..1e-3, so a
few tenths of a mm: a fast, stiff mode) and the run ends on the usual equilibrium test.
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

    Switch: at the end of sewing (soft_path_drape None), or once the soft drape's drift first
    passes the equilibrium test, at the latest after soft_path_drape s of drape."""

    def __init__(self, model: Model, opt: SimOptions):
        self.alpha = float(opt.soft_path)
        self.drape = opt.soft_path_drape
        self.model = soft_model(model, self.alpha)
        self.on = True
        self.report: dict = {"alpha": self.alpha}

    def due(self, s: State, first_still: bool) -> bool:
        """Is it time to switch to the real fabric (after a good chunk)?"""
        if not self.on or s.stage != "drape":
            return False
        return self.drape is None or first_still or s.t_stage >= self.drape

    def switch(self, soft: Integrator, model: Model, body, opt: SimOptions, pinned: Optional[np.ndarray],
               s: State, stages) -> Integrator:
        """The real fabric's Integrator, carrying what the soft one learnt on the way: the held pulls'
        growth, the routes' ways round, the body contacts (stuck particles' anchors, clearances).
        The drift windows start afresh (stages.backed_off): the calm is measured on the real fabric."""
        real = Integrator(model, body, opt, pinned)
        real.held, real.way = soft.held, soft.way
        if body is not None:
            for a, b in zip(real._body[5:8], soft._body[5:8]):
                a[...] = b
        self.on = False
        stages.backed_off()
        self.report.update(t_switch=float(s.t), steps_soft=int(s.steps), dt_soft_us=float(soft.h * 1e6),
                           dt_real_us=float(real.h * 1e6))
        return real
