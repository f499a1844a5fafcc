"""The State of a run: everything that changes while the Model stays as built.

MuJoCo's split (mjModel / mjData): the Model is compiled once and never written; a State holds
the positions, velocities, seam multipliers and welds, and where the sew/drape schedule stands.
`Model.state(seed)` gives the initial one; a back-off is `state.restore(snapshot)` of a
`state.copy()` taken after the last good chunk of steps.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np


@dataclass
class State:
    x: np.ndarray  # (N, 3) positions, m (N = H * W, the grid atlas)
    v: np.ndarray  # (N, 3) velocities, m/s (leapfrog: at the half step)
    welded: np.ndarray  # (P,) uint8: bonding pair p has closed and is welded
    lam_pair: np.ndarray  # (P, 3) seam pairs' multipliers (the load they have learnt), N
    lam_chain: np.ndarray  # (C,) seam chains' multipliers, N (Model.seam_chains)
    hinge_rest: np.ndarray  # (P,) |L| of pair p's seam hinge when it welded, m; -1: not yet (engine.seamhinge)
    t: float = 0.0  # s of simulated time
    stage: str = "sew"  # "sew" or "drape"
    t_stage: float = 0.0  # s since the stage began
    steps: int = 0
    t_sew: float = 0.0  # the seam caps' growth time carried into the drape (engine.simulate.Stages)
    sew_end: str = ""  # how sewing ended ("" while sewing)
    sew_time: float = 0.0  # s spent sewing

    def copy(self) -> "State":
        """A snapshot (arrays copied)."""
        return replace(self, **{f.name: getattr(self, f.name).copy() for f in fields(self)
                                if isinstance(getattr(self, f.name), np.ndarray)})

    def restore(self, snap: "State") -> None:
        """Go back to a snapshot, in place (the arrays keep their identity: views of them stay valid)."""
        for f in fields(self):
            val = getattr(snap, f.name)
            if isinstance(val, np.ndarray):
                getattr(self, f.name)[...] = val
            else:
                setattr(self, f.name, val)
