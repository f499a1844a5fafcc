"""Drape relaxation: kinetic damping on the chunk-averaged motion, under light viscous damping.

Why: what keeps a settling drape moving is a gravity-driven swing of whole panels (GarmentCode's
s031: the skirt's sides swinging back to hang straight, omega ~5 rad/s, 20-30 cm/s for a second
after the seams closed). Mass-proportional damping c takes such a mode down at c/2 at best
(underdamped) or omega^2 / c (overdamped): about 4/s at the drape's 8/s, whatever c, so the run
needed 1.8 s of drape from 2.3 s on (and seconds of CPU per 0.1 s). Dynamic relaxation ends a
swing at once: zero every velocity when the kinetic energy has passed its peak (the swing then
passes its equilibrium). The textbook rule (a peak = the energy fell from one step to the next,
engine.step's opt-in `kinetic_damping`) fails on a garment: a few particles ringing in place
(contact ticking, self-contact, stiff links) make the total jitter every step, so it resets every
step and freezes the garment before it has fallen (s031: drift 0.33 cm/s in its first window).
Here the energy is that of each chunk's mean velocity, (x_end - x_start) / chunk time (a chunk
is 64 steps, ~3 ms for cotton: the ringing averages out, a swing does not), and a peak is a fall
of RELAX_DROP below the largest value since the last reset (jitter left over is not a peak).

Only the path changes: at a static equilibrium the velocities are zero and no damping acts, so
the equilibrium test (engine.simulate) judges the end state as before; a state that is not in
equilibrium starts moving again after every reset (its forces are unbalanced) and fails it.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

RELAX_DROP = 0.05  # a reset once the chunk kinetic energy is this fraction below its peak since the last one


def chunk_kinetic_energy(x: np.ndarray, x_prev: np.ndarray, dt: float, mass: np.ndarray) -> float:
    """1/2 sum m |(x - x_prev) / dt|^2: the kinetic energy of the mean velocity over a chunk (J)."""
    d = x - x_prev
    return 0.5 * float(mass @ np.einsum("ij,ij->i", d, d)) / (dt * dt)


class ChunkRelaxation:
    """Tells, after each chunk, whether the drape's velocities are to be zeroed (module docstring)."""

    def __init__(self, mass: np.ndarray, drop: float = RELAX_DROP):
        self.mass = np.asarray(mass, np.float64).reshape(-1)
        self.drop = drop
        self.x_prev: Optional[np.ndarray] = None
        self.t_prev = 0.0
        self.peak = 0.0
        self.resets = 0

    def restart(self) -> None:
        """Forget the last chunk (after a back-off or when the stage changes)."""
        self.x_prev, self.peak = None, 0.0

    def after_chunk(self, x: np.ndarray, t: float) -> bool:
        """x (N, 3) the positions at simulated time t, after a chunk. True: zero every velocity now."""
        if self.x_prev is None or t <= self.t_prev:
            self.x_prev, self.t_prev = x.copy(), t
            return False
        e = chunk_kinetic_energy(x, self.x_prev, t - self.t_prev, self.mass)
        self.x_prev[:] = x
        self.t_prev = t
        if e < (1.0 - self.drop) * self.peak:
            self.peak = 0.0
            self.resets += 1
            return True
        self.peak = max(self.peak, e)
        return False
