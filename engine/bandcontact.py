"""Self-contact of the outline band: the embedded seam and hem points collide with cloth particles.

Why: the exported mesh runs past the outermost grid particles to the true outline through the
band (engine/topology.py), whose outer corners are embedded points (engine/seams.py: affine fits
of their ties, up to ~1.5 cells beyond the last particle row). The particle self-contact
(engine/selfcontact.py) never sees those points, so a layer held r from a piece's last particles
can still lie across that piece's band: the mesh's grid edges then pass through band triangles.
GarmentCode's s038 (two godets flared over each other beside the 1 cm strip of skirt between
their slits): 10 of its 14 crossings are a grid edge of one godet through the other's band(seam)
triangle, whose particles are not excluded from the edge's (they collide, and are held at r).

What: each embedded point e is anchored on its largest-weight live tie a. Whenever the particle
lists' outer Verlet list is rebuilt (selfcontact.self_contact), every outer pair (a, q) with a an
anchor gives the candidate (e, q) (q not a tie of e) if e lies within the outer list's search
radius of q; so a point inherits its anchor's exclusions (a pair near in the fabric or through a
seam never collides) and the outer list's order (deterministic). Every call, each candidate closer
than r + margin is resolved as a particle pair (selfcontact._terms: pushed to r, approach removed
or limited) with the point's effective inverse mass m_e^-1 = sum_t w_t^2 m_t^-1: an impulse J on
the point moves each tie t by m_t^-1 w_t J (virtual work, the seams' way), so the point moves by
m_e^-1 J and the ties' momentum changes by sum_t w_t J = J: momentum is conserved exactly.
What it misses: a particle q farther than the search radius from e's anchor at the build (a point
more than ~0.85 cell from its anchor), and band points against band points.

Where crossings come from (session 13, tools/crossing_trace.py on GarmentCode's body): s038's 14
and s010's 16-24 all form while sewing (s038: 1,136 welded crossings at 0.4 s, 14 from 1.2 s to the
cap; s010: 582 at 0.4 s, 23 from 1.2 s) and stay through the drape (a contact cannot undo a
crossing). s038's lie at two places, each where two neighbouring godets (30 cm wide at the hem,
sewn into slits 1 cm apart there) fold over each other by the strip of skirt between them: a
grid edge of one godet through the other's band(seam) triangles, the five points 0.8-0.95 r apart
(held by the particles' contact, the edge through the triangle's middle). s010's are at one
slit's apex: skirt_front's grid through itself (grid distance 2, not excluded, particles down to
0.6 r: the seams that close the slit onto the godet's tip pull them together) and band(hem) x
band(seam) triangles of the godets beside it. s024's 2 (finished) are band(seam) x band(seam) at
the junction of its centre front and waistband seams, every particle pair excluded.

Opt-in (SimOptions.self_contact_band, default off). Measured (session 13, 60 s CPU cap on a host
loaded ~6x, so the capped drapes reach less simulated time than the committed table's; capped
designs compared at equal simulated time with the default's crossing_trace snapshots):
  s038 capped at t = 1.50 s: 3 crossings (default 14 at 1.4 and 1.6 s, 14 at its cap);
  s010 capped at t = 1.63 s: 19 (default 24 at 1.61 s, 23 at 1.81 s, 16 at its cap, 2.13 s);
  s024 capped at t = 2.58 s (59,328 steps; the default finished at 2.80 s): 0 (default 5 at 2.41 s,
  2 at 2.61 s and at its end), gap 1.06 mm, length 2.6 % (as the default);
  passes kept: s004 51,136 steps (51,776), s034 40,896 (40,384), s033 50,560 (42,944: +18 %),
  gc_shirt 43,584 (40,576), 0 crossings each; the bundled T-shirt 5,312 steps (5,376), 0 crossings;
  lost: the GarmentCode hoody (pass at 36,032 steps) capped at t = 6.69 s, 147,584 steps, gap
  2.35 mm, 0 crossings (why not traced). Hence not the default.
  Cost on s038's drape state: ~1,000-1,350 candidates (2,878 points), +38 us a call on ~116 us of
  self-contact (one thread, A/B in one process).
TIE_EXCLUSION (a point excluded from every tie's list: the fight with compressed fabric beside it
gone): s033 44,416 steps, s004 48,960, s034 40,384, T-shirt 5,312, but s038 20 crossings at 1.73 s
and s010 42 at 1.77 s, and the hoody worse (capped at 6.35 s, 72 crossings, gap 3.46 mm): so off.
Session 14 (tools/crossing_trace.py, GarmentCode's body, compared at equal simulated time; the
default's crossings: the committed 60 s table, s011 133 at 2.23 s, s027 16 at 1.83 s):
  while sewing only (SimOptions.self_contact_band_sew_only, the empty group from the drape's first
  chunk: crossings form while sewing): s011 112 at 2.30 s, s027 67 at 1.90 s (worse: 64-68 from the
  drape's start, the default 32 at 1.40 s); the hoody passes (43,904 steps, default 32,896: +33 %),
  s033 passes (48,320, default 41,600: +16 %). So off.
  velocity only (BAND_PUSH = False: a point inside r keeps its distance, nothing is pushed, the
  whole run): s011 81 at 2.30 s, s027 67 at 1.90 s (the same counts as with the push at every
  snapshot while sewing: no point came inside r there), and the hoody still never settles (7.24 s, 159,680 steps, its
  welded crossings flipping between 0 and ~48 every 0.5 s snapshot: a band point oscillating
  through a fold): so off. What is left on s011 (the velocity run's 81): the front torso's
  neckline rolled over itself beside the collar seam, its grid through its own band(seam)
  triangles (31), grid through grid (14), every pair of particles involved in contact (not
  excluded) and the crossings all made between 1.0 and 1.2 s while sewing (the pieces mesh's
  same-piece crossings 0 -> 39; the default's: 0 -> 56 from 0.4 to 1.2 s): what passes there is
  the particle contact, not only the band. Not its push bound: selfcontact.PUSH_SPEED 20 m/s (not
  5) gave the default's counts at every snapshot to 1.0 s, and 84 crossings at 1.45 s (91).
Session 15 (why s011's neckline passes: tools/crossing_birth.py, snapshots every 5 ms of simulated
time, GarmentCode's body, the default options): the front torso's crossings of itself form in two
bursts while sewing, 0 -> 31 from 0.47 to 0.90 s (the collar seams 30 -> 15 mm open) and -> 56
from 1.10 to 1.20 s (7 -> 3 mm). Each is a band(seam) point of the neckline (its seams to the
collar's front pieces are sewn right side to wrong side: the collar turns over onto the front)
lying in the plane of the front's own rolled-over layer (within 0.1 r), the edge's grid particle
held r on the near side by the particle contact (no particle of the edge or the triangle came
within r before the crossing formed: the contact works), and the point's seam partner, the
collar's point, 0.1-0.3 r BEYOND that layer: the seam pulls the neckline's band through the
front's own fold towards a target on its far side. Not the lists (exact), the push bound (session
14), the radius or the welding; measured to 1.32 s (the front's crossings of itself, default 54):
  contact radius 0.95 b (not 0.85): 62; with this module's contact 65, 20 of them grid x grid
  between particles that collide (the pull drives the fabric itself through);
  weld_tol 0.3 mm (a pair uncapped later): 52;
  this module's contact: 53 (none until 1.12 s; then the collar's points are held 1.00 r from the
  front's particles, but the front's point welded 0.01 r from them lies 0.5 r beyond the layer:
  the band's edge threads the triangle with every point-particle distance >= r);
  its push bound x 10: the seams stop closing (60 s CPU cap while sewing: s011 12.3 mm open, 178
  crossings, a back-off; s027 12.6 mm open, 252);
  a seam point colliding with the other pieces' particles its partner's anchor does not exclude
  (beyond the other side's own reach, not the anchor's seam reach): 73 (welded 279: it fights the
  seam).
So no contact stops it without stalling the seam: what is wrong is where the collar's points are
when the pull starts (beyond the front's fold), a placement or routing question (engine.route),
left open. None of these is kept (no option added).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .exclusion import excluded

TIE_EXCLUSION = False  # True: a point is excluded from what any of its ties is, not only its anchor (module doc)
BAND_PUSH = True  # False: a point inside r is not pushed out, only its approach removed (velocity only; an experiment)



@njit(cache=True, nogil=True, inline="always")
def _terms(dx, dy, dz, d2, r, inv_h, dvx, dvy, dvz, push):
    """selfcontact._terms (kept here: selfcontact imports this module): unit normal, push c >= 0
    to distance r (at most push / inv_h), normal velocity change dv >= 0."""
    d = math.sqrt(d2)
    if d > 1e-12:
        nx, ny, nz = dx / d, dy / d, dz / d
    else:
        nx, ny, nz, d = 0.0, 0.0, 1.0, 0.0
    gap = d - r
    c = 0.0
    if gap < 0.0:
        c = min(-gap, push / inv_h)
        gap = 0.0
    vn = dvx * nx + dvy * ny + dvz * nz
    vmin = -gap * inv_h
    dv = vmin - vn if vn < vmin else 0.0
    return nx, ny, nz, c, dv


def band_anchors(idx: np.ndarray, w: np.ndarray, inv_mass: np.ndarray) -> tuple[np.ndarray, ...]:
    """(anchor CSR ptr (N + 1,), points by anchor, effective inverse mass per point (k,)): each
    embedded point with a live tie under the live tie of largest weight (module docstring)."""
    N = len(inv_mass)
    k = len(idx)
    im_e = np.zeros(k)
    anchor = np.full(k, -1, np.int64)
    if k:
        ok = idx >= 0
        im_t = np.where(ok, inv_mass[np.where(ok, idx, 0)], 0.0)
        im_e = (w * w * im_t).sum(axis=1)
        score = np.where(ok & (im_t > 0.0), w, -np.inf)
        best = np.argmax(score, axis=1)
        good = np.isfinite(score[np.arange(k), best]) & (im_e > 0.0)
        anchor[good] = idx[np.arange(k), best][good]
    pts = np.nonzero(anchor >= 0)[0]
    order = pts[np.argsort(anchor[pts], kind="stable")]
    ptr = np.zeros(N + 1, np.int64)
    np.add.at(ptr, anchor[pts] + 1, 1)
    return np.cumsum(ptr), order.astype(np.int64), im_e


def band_group(model, inv_mass: np.ndarray, on: bool, n_live: int) -> tuple:
    """The `band` argument of selfcontact.self_contact: (anchor ptr, points, idx, w, m_e^-1,
    candidate list (C, 2), state [outer build seen, candidates, TIE_EXCLUSION, BAND_PUSH]); empty
    when off."""
    N = len(inv_mass)
    if not on or len(model.emb.idx) == 0:
        return (np.zeros(N + 1, np.int64), np.zeros(0, np.int64), np.zeros((0, 1), np.int64), np.zeros((0, 1)),
                np.zeros(0), np.zeros((0, 2), np.int64), np.array([-1, 0, 0, 1], np.int64))
    idx = np.ascontiguousarray(model.emb.idx, dtype=np.int64)
    w = np.ascontiguousarray(model.emb.w, dtype=np.float64)
    ptr, pts, im_e = band_anchors(idx, w, inv_mass)
    cap = 8 * len(pts) + 4 * n_live + 1024
    bstate = np.array([-1, 0, int(TIE_EXCLUSION), int(BAND_PUSH)], np.int64)
    return ptr, pts, idx, w, im_e, np.zeros((cap, 2), np.int64), bstate


@njit(cache=True, nogil=True, inline="always")
def _point(x, idx, w, e, out):
    """out = sum_t w_t x_t over e's ties."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for j in range(idx.shape[1]):
        t = idx[e, j]
        if t < 0:
            break
        out[0] += w[e, j] * x[t, 0]
        out[1] += w[e, j] * x[t, 1]
        out[2] += w[e, j] * x[t, 2]


@njit(cache=True, nogil=True)
def _tie_of(idx, e, q):
    for j in range(idx.shape[1]):
        if idx[e, j] == q:
            return True
    return False


@njit(cache=True, nogil=True)
def _excluded_from_ties(idx, e, q, ex_ptr, ex_nbr):
    """Whether q is one of e's ties or in the exclusion list of one."""
    for j in range(idx.shape[1]):
        t = idx[e, j]
        if t < 0:
            break
        if t == q or excluded(t, q, ex_ptr, ex_nbr):
            return True
    return False


@njit(cache=True, nogil=True)
def _band_list(x, pairs, npairs, ptr, pts, idx, w, search2, ex_ptr, ex_nbr, ties_ex, out):
    """The candidates (e, q) of the outer list's pairs (module docstring); returns their count
    (the list truncated at its capacity)."""
    n = 0
    xe = np.zeros(3)
    cap = out.shape[0]
    for k in range(npairs):
        for s in range(2):
            a = pairs[k, s]
            q = pairs[k, 1 - s]
            for m in range(ptr[a], ptr[a + 1]):
                e = pts[m]
                if _tie_of(idx, e, q) or (ties_ex and _excluded_from_ties(idx, e, q, ex_ptr, ex_nbr)):
                    continue
                _point(x, idx, w, e, xe)
                dx = xe[0] - x[q, 0]
                dy = xe[1] - x[q, 1]
                dz = xe[2] - x[q, 2]
                if dx * dx + dy * dy + dz * dz < search2 and n < cap:
                    out[n, 0] = e
                    out[n, 1] = q
                    n += 1
    return n


@njit(cache=True, nogil=True)
def _move(x, idx, w, inv_mass, e, s, nx, ny, nz):
    """Move point e by s along n through its ties (each t by m_t^-1 w_t s / m_e^-1: s is pre-divided)."""
    for j in range(idx.shape[1]):
        t = idx[e, j]
        if t < 0:
            break
        f = inv_mass[t] * w[e, j] * s
        x[t, 0] += f * nx
        x[t, 1] += f * ny
        x[t, 2] += f * nz


@njit(cache=True, nogil=True)
def band_contact(x, v, h, inv_mass, pairs, state, r, margin, skin, push, ex_ptr, ex_nbr, band):
    """Rebuild the candidates after an outer-list build, then resolve each (module docstring).
    Returns the pairs that were closer than r."""
    ptr, pts, idx, w, im_e, cand, bstate = band
    if pts.shape[0] == 0:
        return 0
    if state[0] >= 0 and bstate[0] != state[1]:
        search = r + margin + skin
        bstate[1] = _band_list(x, pairs, state[0], ptr, pts, idx, w, search * search, ex_ptr, ex_nbr, bstate[2] > 0,
                               cand)
        bstate[0] = state[1]
    inv_h = 1.0 / h
    push = push if bstate[3] > 0 else 0.0
    reach = r + margin
    reach2 = reach * reach
    r2 = r * r
    xe = np.zeros(3)
    ve = np.zeros(3)
    hits = 0
    for k in range(bstate[1]):
        e = cand[k, 0]
        q = cand[k, 1]
        _point(x, idx, w, e, xe)
        dx = xe[0] - x[q, 0]
        dy = xe[1] - x[q, 1]
        dz = xe[2] - x[q, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= reach2:
            continue
        _point(v, idx, w, e, ve)
        dvx = ve[0] - v[q, 0]
        dvy = ve[1] - v[q, 1]
        dvz = ve[2] - v[q, 2]
        if not (d2 < r2 or dvx * dx + dvy * dy + dvz * dz < 0.0):
            continue
        nx, ny, nz, c, dv = _terms(dx, dy, dz, d2, r, inv_h, dvx, dvy, dvz, push)
        we = im_e[e]
        ae = we / (we + inv_mass[q])
        aq = 1.0 - ae
        if c > 0.0:
            hits += 1
            _move(x, idx, w, inv_mass, e, ae * c / we, nx, ny, nz)
            x[q, 0] -= aq * c * nx
            x[q, 1] -= aq * c * ny
            x[q, 2] -= aq * c * nz
        if dv > 0.0:
            _move(v, idx, w, inv_mass, e, ae * dv / we, nx, ny, nz)
            v[q, 0] -= aq * dv * nx
            v[q, 1] -= aq * dv * ny
            v[q, 2] -= aq * dv * nz
    return hits

