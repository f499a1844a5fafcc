"""Body contact of the embedded outline points (bonding and hem points): the exported garment's
seams and hems.

Why: an embedded point is an affine fit of the grid particles near the outline (engine.seams:
Embedding), extrapolated past the last particle row, so where the cloth bends over the body at a
seam or a hem it lies below the particles' own surface. Measured (session 9, particle contact
only): the bundled T-shirt's particles end 4.00 mm off the skin and its outline points down to
1.18 mm; with a 1 mm offset 32 of its 627 outline points end inside the body (to -1.66 mm), and
GarmentCode's s019 100 of 655 (to -2.87 mm). A 4 mm offset hid that dip, at a price: it adds
2 pi x 4 mm = 2.5 cm to every circumference the garment wraps, 3 % of an 85 cm waist, so every
waist drafted with little ease read 2-3 % long (s023, s026). Colliding the outline points too
lets the offset be the cloth's own clearance.

The response, after the particles' own contact each step: an outline point inside the body
(phi < OUTLINE_FLOOR_M = 0) is moved onto its surface along the field's gradient (body._to_skin)
by its tie particles t of positive weight, each by im_t w_t d / sum_{w > 0} im w^2 (the least
mass-weighted move of those ties that puts the point exactly there; a lone tie moves by d); its
inward normal velocity is cancelled the same way and its tangential velocity is under Coulomb
friction with that normal impulse (as a particle's, body._respond_from: stick while |v_t| <= mu_s |v_n|,
else v_t shrinks by mu_k |v_n|; without friction the ties of a hem resting on the body through
its outline points slid: the tube settled in 30,848 steps, 24,512 with the particles' contact
alone). Ties of negative weight (the extrapolation's far side) are not moved: they would be
pushed into the body and the particles' contact would push them out again every step.
Only points with a tie within EMBED_NEAR_M of the skin (or in contact) are sampled: the
clearance cache of body.collide_body_serial, fresh for this step, says which.

Opt-in (options.Contact.outline_contact, with skin 1 mm), not the default, measured on
garmentcode_mean_all / the default mannequin at skin 1 mm (60 s CPU caps):
- floor 0 (as built): s023 converges at 0.95 % (39,360 steps; 2.66 % at 4 mm without it), but
  the bundled T-shirt's shoulder seam, compressed along the shoulder's ridge at every offset
  (0.79 % at 4 mm, 0.91 % at 1 mm without outline contact), reads 1.20 %: over its 1 % pin.
- floor 0.5 mm: the T-shirt 0.98 %, but s023 no longer settles (still moving at 4.1 s).
- floor at the skin (1 mm): s023 and s019 no longer settle either.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .body import _to_skin, sdf_value
from .kernels import _embedded

OUTLINE_FLOOR_M = 0.0  # outline points are held out of the body (phi >= this), not at the particles' skin
EMBED_NEAR_M = 0.004  # a point whose ties are all farther than this from the skin is not sampled (the
# dip of an outline point below its ties measured up to 2.9 mm)


@njit(cache=True, nogil=True)
def collide_outline(x: np.ndarray, v: np.ndarray, inv_mass: np.ndarray, idx: np.ndarray, w: np.ndarray,
                    sdf: np.ndarray, origin: np.ndarray, inv_h: float, skin: float, mu_static: float,
                    mu_kinetic: float, clear: np.ndarray) -> int:  # pragma: no cover - numba
    """The module docstring's response for every embedded point (idx, w: engine.seams.Embedding);
    clear: body.collide_body_serial's clearance per particle (< 0: in contact). Returns how many
    points were moved."""
    moved = 0
    for e in range(idx.shape[0]):
        near = False
        for t in range(idx.shape[1]):
            q = idx[e, t]
            if q < 0:
                break
            if clear[q] < EMBED_NEAR_M:
                near = True
                break
        if not near:
            continue
        px, py, pz = _embedded(x, idx, w, e)
        if sdf_value(sdf, origin, inv_h, px, py, pz) >= skin:
            continue
        s = 0.0
        for t in range(idx.shape[1]):
            q = idx[e, t]
            if q < 0:
                break
            if w[e, t] > 0.0:
                s += inv_mass[q] * w[e, t] * w[e, t]
        vx, vy, vz = _embedded(v, idx, w, e)  # the point's velocity
        if s <= 0.0:
            continue
        qx, qy, qz, gx, gy, gz = _to_skin(sdf, origin, inv_h, skin, px, py, pz)
        gn = math.sqrt(gx * gx + gy * gy + gz * gz)
        if gn < 1e-12:
            gx, gy, gz, gn = 0.0, 1.0, 0.0, 1.0
        gx /= gn
        gy /= gn
        gz /= gn
        vn = min(0.0, vx * gx + vy * gy + vz * gz)  # inward normal speed (<= 0)
        # Coulomb friction with the normal impulse -vn, as a particle's (body._respond_from)
        tx, ty, tz = vx - (vx * gx + vy * gy + vz * gz) * gx, vy - (vx * gx + vy * gy + vz * gz) * gy, \
            vz - (vx * gx + vy * gy + vz * gz) * gz
        vt = math.sqrt(tx * tx + ty * ty + tz * tz)
        keep = 0.0 if vt <= -mu_static * vn else 1.0 + mu_kinetic * vn / vt  # share of v_t left
        dvx, dvy, dvz = -vn * gx - (1.0 - keep) * tx, -vn * gy - (1.0 - keep) * ty, -vn * gz - (1.0 - keep) * tz
        dx, dy, dz = qx - px, qy - py, qz - pz
        for t in range(idx.shape[1]):
            q = idx[e, t]
            if q < 0:
                break
            if w[e, t] <= 0.0:
                continue
            c = inv_mass[q] * w[e, t] / s
            x[q, 0] += c * dx
            x[q, 1] += c * dy
            x[q, 2] += c * dz
            v[q, 0] += c * dvx
            v[q, 1] += c * dvy
            v[q, 2] += c * dvz
        moved += 1
    return moved
