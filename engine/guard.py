"""The stability guard's verdict on a chunk of steps whose speeds ran past the limit.

Why a verdict, not just a speed limit: a fast particle is either a numerical blow-up (the step is
too long for some stiff mode: energy grows, positions fly apart or ring with growing amplitude;
halving the step cures it) or a contact that resists (a particle held between a pull and the
body keeps a velocity it cannot move with; halving the step cannot help, and aborting the run for
it is wrong). Told apart by what the particles really did over the chunk:

- "blow-up": non-finite values; or a fast particle really moved faster than the limit (its
  displacement over the chunk / chunk time); or the grid's elastic energy more than doubled in
  the chunk (a ringing blow-up moves a particle back and forth, so its net displacement is small,
  but its springs' energy explodes);
- "held contact": every fast particle is on the body (in contact, or within HELD_NEAR_M of the
  skin: a particle of a cuff squeezed round a forearm ticks off and on it, or sits a cell out
  from neighbours in contact), moved at less than half the limit (HELD_MOTION), and the energy did
  not jump. GarmentCode's s000 ended "unstable" on such particles: its cuffs, routed round the
  forearm and pulled at their strain cap, slid on it at 1-6 m/s with peaks of 50-62 m/s and the
  elastic energy flat (3.3 -> 3.4 J) for every halving of h; a tenth of the limit called that a
  blow-up. Half of it: 23 held contacts, and the run went on to its cap. Their velocity is set
  to what they moved (the displacement rate) and the run goes on; each time is counted and
  reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ENERGY_JUMP = 2.0  # elastic energy more than this x the last good chunk's (plus the floor): blow-up
ENERGY_FLOOR_J_PER_KG = 0.01  # J per kg of cloth: energy changes below this never count as growth
HELD_MOTION = 0.5  # a held particle moved at less than this fraction of max_speed over the chunk
HELD_NEAR_M = 0.01  # m beyond the contact offset: a fast particle this near the skin counts as on the body


@dataclass
class Verdict:
    blowup: bool
    detail: str  # one sentence for the error message / the run's guard events
    particles: int = 0  # fast particles


def on_body(contact: np.ndarray, x: np.ndarray, v: np.ndarray, free: np.ndarray, max_speed: float,
            body, skin: float) -> np.ndarray:
    """The contact flags, with the fast particles within skin + HELD_NEAR_M of the body's surface
    set too (their field values sampled: a handful of particles, once per guard event)."""
    out = np.array(contact, dtype=np.uint8, copy=True)
    if body is None or not hasattr(body, "sample"):
        return out
    fast = np.nonzero(free & (np.einsum("ij,ij->i", v, v) > max_speed * max_speed))[0]
    if len(fast):
        phi = body.sample(x[fast])[0]
        out[fast[phi < skin + HELD_NEAR_M]] = 1
    return out


def judge_chunk(x_start: np.ndarray, x_end: np.ndarray, v: np.ndarray, contact: np.ndarray,
                free: np.ndarray, chunk_time: float, finite: bool, max_speed: float,
                energy_start: float, energy_end: float, cloth_mass: float) -> Verdict:
    """Verdict on a chunk whose max speed passed max_speed (or that went non-finite). For a held
    contact, v of the fast particles is set to their displacement rate, in place."""
    if not finite:
        return Verdict(True, "numerical blow-up: non-finite positions or velocities")
    speed = np.sqrt(np.einsum("ij,ij->i", v, v))
    fast = np.nonzero(free & (speed > max_speed))[0]
    d = x_end[fast] - x_start[fast]
    moved = np.sqrt(np.einsum("ij,ij->i", d, d)) / max(chunk_time, 1e-300)
    floor = ENERGY_FLOOR_J_PER_KG * cloth_mass
    grew = energy_end > ENERGY_JUMP * energy_start + floor
    vmax = float(speed[fast].max()) if len(fast) else 0.0
    if grew:
        return Verdict(True, f"numerical blow-up: elastic energy {energy_start:.3g} -> {energy_end:.3g} J in one "
                             f"chunk, {len(fast)} particles faster than {max_speed:g} m/s (up to {vmax:.3g})",
                       len(fast))
    if len(fast) and float(moved.max()) > max_speed:
        return Verdict(True, f"numerical blow-up: {int((moved > max_speed).sum())} particles moving at up to "
                             f"{float(moved.max()):.3g} m/s", len(fast))
    if len(fast) and np.all(contact[fast] != 0) and float(moved.max()) < HELD_MOTION * max_speed:
        v[fast] = d / max(chunk_time, 1e-300)
        i = int(fast[np.argmax(speed[fast])])
        return Verdict(False, f"held contact: {len(fast)} particles pressed on the body kept up to {vmax:.3g} m/s "
                              f"while moving {float(moved.max()) * 1e3:.3g} mm/s (at {np.round(x_end[i], 3).tolist()} m); "
                              f"velocity set to the displacement rate", len(fast))
    return Verdict(True, f"numerical blow-up: {len(fast)} particles faster than {max_speed:g} m/s (up to {vmax:.3g}), "
                         f"{int((contact[fast] == 0).sum())} of them free of the body", len(fast))
