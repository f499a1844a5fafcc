"""Step kernels (numba): forces on the grid stencil, seams on embedded points, leapfrog update.

State is x, v (N, 3) with N = H * W (grid atlas, engine.model); the (H, W, 3) views feed the
stencil. No allocation per step: callers pass the force buffer. All kernels are `cache=True,
nogil=True` so a server thread keeps running while they do; fastmath is off so results are
bit-identical between runs.

Leapfrog as the paper writes it (docs/METHOD.md section 1):
    V_{n+1} = V_n + h M^-1 F(r_n, V_n),   r_{n+1} = r_n + h V_{n+1}
"""

from __future__ import annotations

import math
import os

# numba's default threading layer here is OpenMP (libgomp). Its threads spin at every barrier by
# default; on a host whose other core is busy, the spinning thread holds the core the late thread
# needs and a 2-thread grid pass fell to 6e5 links/s against 1e8 on one thread (bench/README,
# section 4). Passive waiting (sleep at once) keeps 2 threads within 0.6-1x of one thread on a
# loaded host; the Integrator then picks 1 or 2 threads by measured throughput. Read by libgomp
# when it loads (the first parallel call, after this import); a value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba
import numpy as np
from numba import njit, prange

SQRT2 = math.sqrt(2.0)
RHO_AIR = 1.2  # kg/m^3
CD_PLATE = 1.2  # drag coefficient of a flat plate normal to the flow


@njit(cache=True, nogil=True)
def _spring(x, i, j, i2, j2, k, l0):
    """Force on (i, j) from a linear spring to (i2, j2), and the spring's elastic energy."""
    dx = x[i2, j2, 0] - x[i, j, 0]
    dy = x[i2, j2, 1] - x[i, j, 1]
    dz = x[i2, j2, 2] - x[i, j, 2]
    l = math.sqrt(dx * dx + dy * dy + dz * dz)
    if l < 1e-12:
        return 0.0, 0.0, 0.0, 0.0
    s = k * (l - l0) / l
    return s * dx, s * dy, s * dz, 0.5 * k * (l - l0) * (l - l0)


@njit(cache=True, nogil=True)
def _lap(x, i, j, di, dj, c):
    """Component c of the second difference x[-1] - 2 x[0] + x[+1] centred on (i, j) along (di, dj)."""
    return x[i - di, j - dj, c] - 2.0 * x[i, j, c] + x[i + di, j + dj, c]


@njit(cache=True, nogil=True)
def _normal(x, rest, i, j):
    """Unit normal at grid node (i, j) from central (or one-sided) differences; nn = 0 if none."""
    H, W = rest.shape
    ja = j + 1 if (j + 1 < W and rest[i, j + 1] > 0.0) else j
    jb = j - 1 if (j > 0 and rest[i, j - 1] > 0.0) else j
    ia = i + 1 if (i + 1 < H and rest[i + 1, j] > 0.0) else i
    ib = i - 1 if (i > 0 and rest[i - 1, j] > 0.0) else i
    if ja == jb or ia == ib:
        return 0.0, 0.0, 0.0, 0.0
    ux = x[i, ja, 0] - x[i, jb, 0]
    uy = x[i, ja, 1] - x[i, jb, 1]
    uz = x[i, ja, 2] - x[i, jb, 2]
    wx = x[ia, j, 0] - x[ib, j, 0]
    wy = x[ia, j, 1] - x[ib, j, 1]
    wz = x[ia, j, 2] - x[ib, j, 2]
    nx = uy * wz - uz * wy
    ny = uz * wx - ux * wz
    nz = ux * wy - uy * wx
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn < 1e-18:
        return 0.0, 0.0, 0.0, 0.0
    return nx / nn, ny / nn, nz / nn, nn


@njit(cache=True, nogil=True, inline="always")
def _node_links(x, rest, kx, ky, kd1, kd2, i, j):
    """Sum of the weft, warp and shear springs on node (i, j), and the energy of the links it
    starts (each link counted once): ax, ay, az, e."""
    H, W = rest.shape
    ax = 0.0
    ay = 0.0
    az = 0.0
    b = rest[i, j]
    bd = b * SQRT2
    e = 0.0
    if j + 1 < W and kx[i, j] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i, j + 1, kx[i, j], b)
        ax += sx
        ay += sy
        az += sz
        e += se
    if j > 0 and kx[i, j - 1] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i, j - 1, kx[i, j - 1], b)
        ax += sx
        ay += sy
        az += sz
    if i + 1 < H and ky[i, j] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i + 1, j, ky[i, j], b)
        ax += sx
        ay += sy
        az += sz
        e += se
    if i > 0 and ky[i - 1, j] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i - 1, j, ky[i - 1, j], b)
        ax += sx
        ay += sy
        az += sz
    if kd1[i, j] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i + 1, j + 1, kd1[i, j], bd)
        ax += sx
        ay += sy
        az += sz
        e += se
    if i > 0 and j > 0 and kd1[i - 1, j - 1] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i - 1, j - 1, kd1[i - 1, j - 1], bd)
        ax += sx
        ay += sy
        az += sz
    if kd2[i, j] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i + 1, j - 1, kd2[i, j], bd)
        ax += sx
        ay += sy
        az += sz
        e += se
    if i > 0 and j + 1 < W and kd2[i - 1, j + 1] > 0.0:
        sx, sy, sz, se = _spring(x, i, j, i - 1, j + 1, kd2[i - 1, j + 1], bd)
        ax += sx
        ay += sy
        az += sz
    return ax, ay, az, e


@njit(cache=True, nogil=True, inline="always")
def _node_bending(x, kbx, kby, i, j, ax, ay, az, e):
    """(ax, ay, az, e) plus the bending force on node (i, j) and the energy of its own stencils:
    f_j = -kb[j-1] L[j-1] + 2 kb[j] L[j] - kb[j+1] L[j+1] (L: second differences)."""
    H, W = kbx.shape
    for c in range(3):
        fb = 0.0
        if kbx[i, j] > 0.0:
            fb += 2.0 * kbx[i, j] * _lap(x, i, j, 0, 1, c)
        if j > 0 and kbx[i, j - 1] > 0.0:
            fb -= kbx[i, j - 1] * _lap(x, i, j - 1, 0, 1, c)
        if j + 1 < W and kbx[i, j + 1] > 0.0:
            fb -= kbx[i, j + 1] * _lap(x, i, j + 1, 0, 1, c)
        if kby[i, j] > 0.0:
            fb += 2.0 * kby[i, j] * _lap(x, i, j, 1, 0, c)
        if i > 0 and kby[i - 1, j] > 0.0:
            fb -= kby[i - 1, j] * _lap(x, i - 1, j, 1, 0, c)
        if i + 1 < H and kby[i + 1, j] > 0.0:
            fb -= kby[i + 1, j] * _lap(x, i + 1, j, 1, 0, c)
        if c == 0:
            ax += fb
        elif c == 1:
            ay += fb
        else:
            az += fb
    for kb, di, dj in ((kbx, 0, 1), (kby, 1, 0)):
        if kb[i, j] > 0.0:
            l0 = _lap(x, i, j, di, dj, 0)
            l1 = _lap(x, i, j, di, dj, 1)
            l2 = _lap(x, i, j, di, dj, 2)
            e += 0.5 * kb[i, j] * (l0 * l0 + l1 * l1 + l2 * l2)
    return ax, ay, az, e


@njit(parallel=True, cache=True, nogil=True)
def grid_forces(x, v, rest, kx, ky, kd1, kd2, kbx, kby, area, drag, f, energy):
    """REFERENCE kernel (tests): the same forces as grid_forces_soa, in the plainest gather form
    (each node sums its own links, each link evaluated twice) plus air drag computed on the spot.

    energy (H,) is scratch; returns the elastic energy (each link counted once).
    """
    H, W = rest.shape
    for i0 in prange(H):
        i = np.int64(i0)  # prange indices may be unsigned; i - 1 must stay an integer
        e_row = 0.0
        for j in range(W):
            if rest[i, j] == 0.0:
                continue
            ax, ay, az, e = _node_links(x, rest, kx, ky, kd1, kd2, i, j)
            ax, ay, az, e = _node_bending(x, kbx, kby, i, j, ax, ay, az, e)
            if drag > 0.0:
                nx, ny, nz, nn = _normal(x, rest, i, j)
                if nn > 0.0:
                    vn = v[i, j, 0] * nx + v[i, j, 1] * ny + v[i, j, 2] * nz
                    s = -drag * area[i, j] * abs(vn) * vn
                    ax += s * nx
                    ay += s * ny
                    az += s * nz
            f[i, j, 0] = ax
            f[i, j, 1] = ay
            f[i, j, 2] = az
            e_row += e
        energy[i] = e_row
    return energy.sum()


@njit(cache=True, nogil=True, inline="always")
def _embedded(x, idx, w, e):
    px = 0.0
    py = 0.0
    pz = 0.0
    for t in range(idx.shape[1]):
        q = idx[e, t]
        if q < 0:
            break
        px += w[e, t] * x[q, 0]
        py += w[e, t] * x[q, 1]
        pz += w[e, t] * x[q, 2]
    return px, py, pz


@njit(cache=True, nogil=True)
def embedded_positions(x, idx, w, out):
    """x_e = sum_t w_t x_t for every embedded point (bonding particles, hem points)."""
    _embedded_upto(x, idx, w, out, idx.shape[0])


@njit(cache=True, nogil=True, inline="always")
def _embedded_upto(x, idx, w, out, n):
    """x_e for the embedded points e < n."""
    for e in range(n):
        out[e, 0], out[e, 1], out[e, 2] = _embedded(x, idx, w, e)


@njit(cache=True, nogil=True, inline="always")
def _max_index(a, n):
    for k in range(a.shape[0]):
        n = max(n, a[k])
    return n


@njit(cache=True, nogil=True, inline="always")
def _points_used(a, b, c, d):
    """1 + the largest embedded point index in the index arrays a, b, c, d (0 if all are empty)."""
    return _max_index(d, _max_index(c, _max_index(b, _max_index(a, -1)))) + 1


@njit(cache=True, nogil=True, inline="always")
def _scatter(f, idx, w, e, fx, fy, fz):
    """Pass a force on embedded point e to its ties: f_t += w_t (fx, fy, fz) (virtual work)."""
    for t in range(idx.shape[1]):
        q = idx[e, t]
        if q < 0:
            break
        f[q, 0] += w[e, t] * fx
        f[q, 1] += w[e, t] * fy
        f[q, 2] += w[e, t] * fz


@njit(cache=True, nogil=True, inline="always")
def _pull_towards(f, idx, w, e, xe, route, p, mag, lx, ly, lz):
    """A pull of `mag` on embedded point e towards the waypoint route[p] (plus the multiplier)."""
    dx = route[p, 0] - xe[e, 0]
    dy = route[p, 1] - xe[e, 1]
    dz = route[p, 2] - xe[e, 2]
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    s = mag / d if d > 1e-9 else 0.0
    _scatter(f, idx, w, e, s * dx + lx, s * dy + ly, s * dz + lz)


@njit(cache=True, nogil=True, inline="always")
def _learn_pair(lam_pair, p, dx, dy, dz, d, k, linear, lam_cap, beta, deadband, band):
    """lam += beta * k * (separation) for pair p, capped at |lam| <= lam_cap (see seam_forces).
    Below `band` (the drape's pair deadband) only an overshoot is learnt: a separation against lam,
    so lam shrinks (seam_forces). lam_cap < 0: the multiplier is frozen (engine.windup)."""
    if d < deadband or not linear or lam_cap < 0.0:
        return
    if d < band and dx * lam_pair[p, 0] + dy * lam_pair[p, 1] + dz * lam_pair[p, 2] >= 0.0:
        return
    gx = lam_pair[p, 0] + beta * k * dx
    gy = lam_pair[p, 1] + beta * k * dy
    gz = lam_pair[p, 2] + beta * k * dz
    n = math.sqrt(gx * gx + gy * gy + gz * gz)
    sc = lam_cap / n if n > lam_cap else 1.0
    lam_pair[p, 0] = gx * sc
    lam_pair[p, 1] = gy * sc
    lam_pair[p, 2] = gz * sc


@njit(cache=True, nogil=True, inline="always")
def _pair_forces(xe, idx, w, pair_a, pair_b, k_pair, cap, weld_tol, welded, f, lam_pair, lam_cap, beta,
                 deadband, band, route, routed):
    """The pairs' part of seam_forces: capped pull plus multiplier, welding, learning.
    Returns (max gap, sum of gaps, seam energy of the pairs)."""
    gmax = 0.0
    gsum = 0.0
    energy = 0.0
    for p in range(pair_a.shape[0]):
        a = pair_a[p]
        b = pair_b[p]
        dx = xe[b, 0] - xe[a, 0]
        dy = xe[b, 1] - xe[a, 1]
        dz = xe[b, 2] - xe[a, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        gsum += d
        if d > gmax:
            gmax = d
        k = k_pair[p]
        # the pull is k d, capped; once it is below the cap (the pair has closed into the linear
        # range, so welding adds no jolt) and within weld_tol, the pair is welded
        if welded[p] == 0 and d <= weld_tol and k * d <= cap[p]:
            welded[p] = 1
        s = k
        capped = welded[p] == 0 and k * d > cap[p]
        if capped:
            s = cap[p] / d
        energy += 0.5 * k * d * d
        fx = s * dx + lam_pair[p, 0]
        fy = s * dy + lam_pair[p, 1]
        fz = s * dz + lam_pair[p, 2]
        if capped and routed[p] != 0:
            _pull_towards(f, idx, w, a, xe, route, p, cap[p], lam_pair[p, 0], lam_pair[p, 1], lam_pair[p, 2])
            _pull_towards(f, idx, w, b, xe, route, p, cap[p], -lam_pair[p, 0], -lam_pair[p, 1], -lam_pair[p, 2])
        else:
            _scatter(f, idx, w, a, fx, fy, fz)
            _scatter(f, idx, w, b, -fx, -fy, -fz)
        if beta > 0.0:
            _learn_pair(lam_pair, p, dx, dy, dz, d, k, welded[p] != 0 or k * d <= cap[p], lam_cap[p], beta,
                        deadband, band)
    return gmax, gsum, energy


@njit(cache=True, nogil=True, inline="always")
def _chain_error(d: float, rest: float, lam: float, push_slack: float) -> float:
    """What a chain link's multiplier learns from: d - rest while it pulls (lam > 0) or the link
    is long; d - (1 - push_slack) rest while it pushes (lam < 0); a link compressed by less than
    push_slack with lam = 0 learns nothing. Why: a seam line may push back only against a
    compression beyond push_slack (a plain push buckled the fabric beside every slightly short seam:
    the hoody's crossings), and a push learnt so holds the link at that strain, unlearning once the
    load is gone. push_slack = 0: d - rest in every case (the pull-only rule, bit for bit)."""
    if lam > 0.0 or d >= rest:
        return d - rest
    if lam < 0.0:
        return d - (1.0 - push_slack) * rest
    return min(0.0, d - (1.0 - push_slack) * rest)


@njit(cache=True, nogil=True, inline="always")
def _chain_forces(xe, idx, w, chain_a, chain_b, chain_rest, k_chain, f, lam_chain, chain_floor, chain_cap, beta,
                  chains_on, deadband, energy, push_slack):
    """The chains' part of seam_forces (threads and seam lines, their multipliers); returns energy
    plus the chains' seam energy (added in order, so the sum is the one-loop sum bit for bit)."""
    for c in range(chain_a.shape[0]):
        a = chain_a[c]
        b = chain_b[c]
        dx = xe[b, 0] - xe[a, 0]
        dy = xe[b, 1] - xe[a, 1]
        dz = xe[b, 2] - xe[a, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d >= 1e-12:
            fc = k_chain[c] * (d - chain_rest[c]) + lam_chain[c]
            if chain_floor[c] > 0.0:  # a thread: tension only
                fc = max(0.0, fc)
                energy += 0.5 * k_chain[c] * max(0.0, d - chain_rest[c]) ** 2
            else:  # a seam line: its spring resists compression too (its multiplier never pushes
                # harder than -chain_floor)
                energy += 0.5 * k_chain[c] * (d - chain_rest[c]) ** 2
            s = fc / d
            _scatter(f, idx, w, a, s * dx, s * dy, s * dz)
            _scatter(f, idx, w, b, -s * dx, -s * dy, -s * dz)
        if beta > 0.0 and chains_on:
            e = _chain_error(d, chain_rest[c], lam_chain[c], push_slack)
            if abs(e) >= deadband:
                lc = lam_chain[c] + beta * k_chain[c] * e
                lam_chain[c] = max(min(0.0, chain_floor[c]), min(chain_cap[c], lc))
    return energy


@njit(cache=True, nogil=True)
def seam_forces(x, idx, w, xe, pair_a, pair_b, k_pair, cap, weld_tol, welded,
                chain_a, chain_b, chain_rest, k_chain, f, lam_pair, lam_chain, chain_floor,
                lam_cap, chain_cap, beta, chains_on, deadband, route, routed, pairs_learn=True, pair_deadband=0.0,
                push_slack=0.0):
    """Seam forces on embedded bonding particles, passed to their ties by the embedding weights,
    and the augmented-Lagrangian update of the seam multipliers (lam += beta * k * violation).

    Pairs: zero rest length, force k |d| capped at `cap` (ramped by the caller); a pair that has
    closed into the linear range within weld_tol is welded: uncapped from then on (and, with
    SimOptions.projection_iters > 0, also held by project_seams). Chains: consecutive bonding
    particles of one side pulled to their rest spacing (R_s at the end of the ramp): the seam line
    gathers the long side of an eased seam and keeps a sewn seam from stretching. chain_floor[c]
    > 0: tension only (a thread); <= 0: the spring resists compression too, and the multiplier
    may push with at most -chain_floor[c].
    Pairs and chains also carry their multiplier force (lam_pair (P, 3), lam_chain (C,)): the
    spring only takes what the multiplier has not yet learnt.

    Multipliers, why: a welded pair held by a spring alone opens by load / k (a knit T-shirt
    hanging from its shoulders: ~2 mm), and k cannot grow without shrinking the step. The
    multiplier learns the load a little at a time (beta = rate * h << 1, so the spring's own
    response stays explicit and stable; beta = 0: no learning), and the gap and the eased seams'
    length error go to 0 as the run settles. It learns every step, from the separation just used
    for the force: the force then changes smoothly (updated once per chunk of steps, each jump of
    lam kicked the ties' stiff, nearly undamped modes, which rang at up to tens of m/s). |lam| is
    capped (lam_cap, chain_cap: the force that would strain the fabric by
    SimOptions.seam_strain_cap, times weld_load_factor) so a seam that cannot close never pulls
    harder than that (a negative lam_cap: the pair's lam is frozen, engine.windup); a chain's lam
    stays >= min(0, chain_floor). Pairs learn once their pull is
    in the linear range (welded, or k d below the cap: a pair near a dart tip, whose two sides are
    tied to overlapping fabric, closes only so); chains learn only once their rest is final
    (chains_on). Violations below `deadband` (m) are left alone: a multiplier that kept learning a
    0.01 mm gap held by friction wound up until the seam slipped, and the garment never settled
    (stick-slip).
    pairs_learn False: only the chains' multipliers learn (free space, engine.simulate.Stages).
    pair_deadband (m): the pairs' deadband where it is larger than `deadband` (the drape's: a pair
    held open by what it is sewn into winds its multiplier up; engine.simulate.DRAPE_LEARN_GAP).
    Inside it a pair still learns an overshoot (its separation against lam: lam shrinks, no windup):
    GarmentCode's s033 centre back learnt ~1 N per pair against the side seams' hoop pull while
    they closed; once they had, lam pushed the two sides 0.48 mm past each other for the rest of the
    drape, past their edge particles 0.1 mm inside the outline, and the welded mesh crossed itself
    there (66 of its 79 crossings; 0 once the overshoot is learnt).
    Routed pairs (routed[p] = 1, engine.route: their straight line runs through the body) are
    pulled, while capped, towards the waypoint route[p] beside the body instead of straight at
    each other: both sides around the body, as a thread over it (the body takes the reaction).
    xe (k, 3) is scratch: only the points the pairs and chains use are placed (the bonding
    particles come first in the embedding, engine.seams.place_bonding; the hem points after them
    are left out). Returns (max gap, mean gap, seam energy).
    """
    _embedded_upto(x, idx, w, xe, _points_used(pair_a, pair_b, chain_a, chain_b))
    gmax, gsum, energy = _pair_forces(xe, idx, w, pair_a, pair_b, k_pair, cap, weld_tol, welded, f, lam_pair,
                                      lam_cap, beta if pairs_learn else 0.0, deadband, pair_deadband, route,
                                      routed)
    energy = _chain_forces(xe, idx, w, chain_a, chain_b, chain_rest, k_chain, f, lam_chain, chain_floor,
                           chain_cap, beta, chains_on, deadband, energy, push_slack)
    n = pair_a.shape[0]
    return gmax, (gsum / n if n > 0 else 0.0), energy


@njit(parallel=True, cache=True, nogil=True)
def leapfrog(x, v, f, inv_mass, gx, gy, gz, damping, h, speed2, normals, drag_area, gscale, hv, run_ptr, runs):
    """V += hv (F/M + (m g - C V)/M + F_air/M); r += h V  for every live particle (inv_mass > 0).

    hv is h, or h / 2 for the first step from rest (V = 0 at the step's start, as after a reset of
    kinetic damping): the leapfrog's half-step velocity is then V_{1/2} = h/2 a(r_0), so that a
    stiff mode started from rest keeps its amplitude (with hv = h it could grow by up to
    1 / cos(theta / 2), theta the mode's phase per step: resets in a row made the step unstable).

    The paper's damping C v is a mass-proportional rate: C = c m. Air drag is quadratic in the
    normal velocity: F_air = -drag_area |v.n| (v.n) n with drag_area = 1/2 rho_air C_d A per
    particle (0 to switch it off). M is the inertial mass (1 / inv_mass) and gscale = m / M: 1
    everywhere unless the simulation scales some inertial masses up (SimOptions.mass_scaling),
    which leaves weight and damping force as they are. Walks only the particles of the runs
    (row_spans of the (H, W) atlas, particle i * W + j; full_spans(1, N) for all N): the others
    are dead (inverse mass 0) and never move. speed2 (N,) is scratch, 0 off the runs (zeroed
    once); returns the max speed.
    """
    H = run_ptr.shape[0] - 1
    W = np.uint64(x.shape[0] // H)
    for i0 in prange(H):
        i = np.int64(i0)
        row = np.uint64(i) * W  # unsigned: no negative-index wraparound check per access (row_spans)
        for r in range(run_ptr[i], run_ptr[i + 1]):
            for p in range(row + runs[r, 0], row + runs[r, 1]):
                im = inv_mass[p]
                speed2[p] = 0.0
                if im == 0.0:
                    continue
                vn = v[p, 0] * normals[p, 0] + v[p, 1] * normals[p, 1] + v[p, 2] * normals[p, 2]
                a_air = -drag_area[p] * abs(vn) * vn * im
                for c in range(3):
                    g = gx if c == 0 else (gy if c == 1 else gz)
                    vc = v[p, c] + hv * (f[p, c] * im + (g - damping * v[p, c]) * gscale[p] + a_air * normals[p, c])
                    v[p, c] = vc
                    x[p, c] += h * vc
                speed2[p] = v[p, 0] ** 2 + v[p, 1] ** 2 + v[p, 2] ** 2
    m = 0.0
    for i in range(H):
        row = np.uint64(i) * W
        for r in range(run_ptr[i], run_ptr[i + 1]):
            for p in range(row + runs[r, 0], row + runs[r, 1]):
                s = speed2[p]
                if s > m or s != s:  # a NaN stays (run_steps stops on it)
                    m = s
    return math.sqrt(m)


@njit(cache=True, nogil=True)
def max_speed(v, inv_mass):
    m = 0.0
    for p in range(v.shape[0]):
        if inv_mass[p] > 0.0:
            s = v[p, 0] * v[p, 0] + v[p, 1] * v[p, 1] + v[p, 2] * v[p, 2]
            if s > m:
                m = s
    return math.sqrt(m)


@njit(cache=True, nogil=True)
def all_finite(x, v):
    for p in range(x.shape[0]):
        for c in range(3):
            if not (math.isfinite(x[p, c]) and math.isfinite(v[p, c])):
                return False
    return True


def row_spans(live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The runs of live nodes in each row of an (H, W) mask, CSR style: row i's runs are
    runs[ptr[i]:ptr[i + 1]], each (j0, j1) with j0 <= j < j1. ptr (H + 1,) int64, runs (K, 2) uint64.

    The atlas lays pieces side by side, so 25-50 % of its nodes are dead (outside every piece);
    grid_forces_soa, grid_normals and leapfrog walk only these runs (GarmentCode's s016: 12,852
    live of 24,518 nodes, 434 runs). Unsigned on purpose: numba wraps negative indices, and
    for a loop that starts at a loaded (signed) value it cannot rule that out, so the per-element
    check keeps LLVM from vectorising the loop (measured: 3x slower per link family)."""
    live = np.asarray(live, dtype=bool)
    d = np.diff(np.pad(live.astype(np.int8), ((0, 0), (1, 1))), axis=1)
    i0, j0 = np.nonzero(d == 1)
    _, j1 = np.nonzero(d == -1)  # row-major order: the k-th end belongs to the k-th start
    ptr = np.searchsorted(i0, np.arange(live.shape[0] + 1)).astype(np.int64)
    return ptr, np.ascontiguousarray(np.stack([j0, j1], axis=1).astype(np.uint64)).reshape(-1, 2)


def full_spans(H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """One run per row covering every node: grid_forces_soa over the whole (H, W) grid."""
    return np.arange(H + 1, dtype=np.int64), np.tile(np.array([[0, W]], np.uint64), (H, 1))


ROW_SLOTS = 4  # row buffers per block of grid_forces_soa: rows i - 1, i, i + 1 and the gathered force
# grid_forces_soa's mark (in the gathered force's unused border column) that a block's three row
# buffers were left zero: the next call skips zeroing them whole (3 x 18 x (W + 2) doubles a block,
# 283 kB a step for GarmentCode's 654-column atlases)
FB_CLEAN = -1.2345e300


def force_scratch(H: int, W: int, blocks: int = 0) -> np.ndarray:
    """Zeroed scratch FB of grid_forces_soa: (blocks, ROW_SLOTS, 18, W + 2), one set of row buffers per
    block of rows (blocks: numba's thread count by default, the most a step can run on)."""
    blocks = blocks or max(1, numba.config.NUMBA_NUM_THREADS)
    return np.zeros((blocks, ROW_SLOTS, 18, W + 2))


LANES = np.uint64(4)  # doubles per AVX2 vector: the grid pass's runs are widened to multiples of it


@njit(cache=True, nogil=True, inline="always")
def _lo(runs, r):
    """Start of run r widened down to a multiple of LANES (see _hi)."""
    return runs[r, 0] - runs[r, 0] % LANES


@njit(cache=True, nogil=True, inline="always")
def _hi(runs, r, W):
    """End of run r widened up to a multiple of LANES (at most W). The grid pass walks the widened
    runs, so its vector loops have no scalar remainder (up to 3 iterations with a scalar square root
    and divide per loop, ~11 loops a run: 0-12 % of the pass on runs of 16-36 nodes). The added
    nodes are dead: k, kb and the live mask are 0 there, so every term they give is 0 (their f is
    written +-0, their XS stays 0: _copy_row skips them); widened runs of one row may overlap, each
    node then computed twice, the same way."""
    hi = runs[r, 1] + (LANES - runs[r, 1] % LANES) % LANES
    Wu = np.uint64(W)
    return hi if hi < Wu else Wu


@njit(cache=True, nogil=True, inline="always")
def _soa_link(XS, S, o, I, i, j0, j1, di, dj1, k, rest, l0f):
    """One link family (node (i, j) -> (i + di, j + dj)) over columns [j0, j1) of row i.

    Every node gets the same arithmetic (absent links have k = 0 and give exactly 0) so the loop
    over j has no branches and vectorises. j is unsigned (see row_spans); dj1 = dj + 1 >= 0 is
    the neighbour's column offset in the bordered arrays. Writes the force on the lower/left end
    into the row buffer S[o:o+3] (bordered column J = j + 1).
    """
    one = np.uint64(1)
    for j in range(j0, j1):
        J = j + one
        Jn = j + dj1
        dx = XS[0, I + di, Jn] - XS[0, I, J]
        dy = XS[1, I + di, Jn] - XS[1, I, J]
        dz = XS[2, I + di, Jn] - XS[2, I, J]
        l = math.sqrt(dx * dx + dy * dy + dz * dz) + 1e-30
        s = k[i, j] * (l - l0f * rest[i, j]) / l
        S[o, J] = s * dx
        S[o + 1, J] = s * dy
        S[o + 2, J] = s * dz


@njit(cache=True, nogil=True, inline="always")
def _row_terms(XS, S, i, runs, q0, q1, rest, kx, ky, kd1, kd2, kbx, kby, bending):
    """Row i's terms into its row buffer S (18, W + 2): per link family (weft, warp, two diagonals)
    the force on the link's lower or left end, then k_b * second difference along weft and warp.

    Computed over the row's runs runs[q0:q1] only (the dead nodes between them would give exactly
    0: every link and stencil starts at a node of a run); S must be 0 elsewhere (_clear_stale)."""
    one = np.uint64(1)
    I = i + 1
    for r in range(q0, q1):
        lo = _lo(runs, r)
        hi = _hi(runs, r, rest.shape[1])
        _soa_link(XS, S, 0, I, i, lo, hi, 0, np.uint64(2), kx, rest, 1.0)
        _soa_link(XS, S, 3, I, i, lo, hi, 1, np.uint64(1), ky, rest, 1.0)
        _soa_link(XS, S, 6, I, i, lo, hi, 1, np.uint64(2), kd1, rest, SQRT2)
        _soa_link(XS, S, 9, I, i, lo, hi, 1, np.uint64(0), kd2, rest, SQRT2)
        for c in range(3):
            for j in range(lo, hi):
                J = j + one
                bx = kbx[i, j] * (XS[c, I, J - one] - 2.0 * XS[c, I, J] + XS[c, I, J + one])
                by = kby[i, j] * (XS[c, I - 1, J] - 2.0 * XS[c, I, J] + XS[c, I + 1, J])
                S[12 + c, J] = bx if bending else 0.0
                S[15 + c, J] = by if bending else 0.0


@njit(cache=True, nogil=True, inline="always")
def _zero_cols(S, a, b):
    """S[:, J] = 0 for the bordered columns J of nodes a <= j < b."""
    one = np.uint64(1)
    for o in range(S.shape[0]):
        for j in range(a, b):
            S[o, j + one] = 0.0


@njit(cache=True, nogil=True, inline="always")
def _clear_stale(S, runs, p0, p1, q0, q1, W):
    """Zero what a row buffer still holds of its previous row (runs[p0:p1]) outside the runs of the
    row it is about to hold (runs[q0:q1]); both lists sorted and disjoint. What stays is
    overwritten by _row_terms, so the buffer is then 0 off the new row's runs."""
    q = q0
    for r in range(p0, p1):
        a = _lo(runs, r)
        b = _hi(runs, r, W)
        while q < q1 and _hi(runs, q, W) <= a:
            q += 1
        c = a
        k = q
        while c < b:
            if k < q1 and _lo(runs, k) < b:
                if _lo(runs, k) > c:
                    _zero_cols(S, c, _lo(runs, k))
                c = max(c, _hi(runs, k, W))
                k += 1
            else:
                _zero_cols(S, c, b)
                c = b


@njit(cache=True, nogil=True, inline="always")
def _row_gather(f, P, C, N, G, i, j0, j1):
    """f on row i's nodes [j0, j1) from the row buffers of rows i - 1 (P), i (C), i + 1 (N): each
    link's force +/- on its two ends (each link evaluated once). Summed into G (3, W + 2) with
    unit-stride loops (SIMD), then written to the (H, W, 3) force array."""
    one = np.uint64(1)
    for c in range(3):
        Gc = G[c]
        for j in range(j0, j1):
            J = j + one
            Gc[J] = (C[c, J] - C[c, J - one] + C[3 + c, J] - P[3 + c, J]
                     + C[6 + c, J] - P[6 + c, J - one] + C[9 + c, J]
                     - P[9 + c, J + one]
                     + 2.0 * C[12 + c, J] - C[12 + c, J - one] - C[12 + c, J + one]
                     + 2.0 * C[15 + c, J] - P[15 + c, J] - N[15 + c, J])
    for j in range(j0, j1):
        J = j + one
        f[i, j, 0] = G[0, J]
        f[i, j, 1] = G[1, J]
        f[i, j, 2] = G[2, J]


@njit(cache=True, nogil=True, inline="always")
def _row_runs(run_ptr, i, H):
    """Row i's runs as the range [q0, q1) of the run list; empty for a row off the grid."""
    if i < 0 or i >= H:
        return 0, 0
    return run_ptr[i], run_ptr[i + 1]


@njit(cache=True, nogil=True, inline="always")
def _copy_row(x, rest, XS, run_ptr, runs, i):
    """Row i of x into XS (positions per component, 0/1 live mask) over its runs (not widened: the
    dead nodes _hi adds keep the 0 XS was allocated with)."""
    one = np.uint64(1)
    for r in range(run_ptr[i], run_ptr[i + 1]):
        for j in range(runs[r, 0], runs[r, 1]):
            for c in range(3):
                XS[c, i + 1, j + one] = x[i, j, c]
            XS[3, i + 1, j + one] = 1.0 if rest[i, j] > 0.0 else 0.0


ROW_COST = 8  # a row's fixed cost in grid_forces_soa's block split, in live nodes (its loop set-ups)


@njit(cache=True, nogil=True, inline="always")
def _block_start(run_ptr, runs, b, nb):
    """First row of block b of nb: the rows split where the cumulative cost (live nodes + ROW_COST
    per row) passes b / nb of the whole, so each thread gets the same work on an atlas whose live
    nodes crowd into some rows (an even split of rows gave one thread most of them)."""
    H = run_ptr.shape[0] - 1
    if b <= 0:
        return 0
    if b >= nb:
        return H
    total = H * ROW_COST
    for r in range(runs.shape[0]):
        total += np.int64(runs[r, 1] - runs[r, 0])
    cum = 0
    for i in range(H):
        if cum * nb >= b * total:
            return i
        cum += ROW_COST
        for r in range(run_ptr[i], run_ptr[i + 1]):
            cum += np.int64(runs[r, 1] - runs[r, 0])
    return H


@njit(parallel=True, cache=True, nogil=True)
def grid_forces_soa(x, rest, kx, ky, kd1, kd2, kbx, kby, f, XS, FB, run_ptr, runs, bending=True, blocks=0):
    """The grid's internal forces (each link evaluated once), in structure-of-arrays rows.

    XS (4, H + 2, W + 2): positions per component and the live mask, with a zero border (it also
    feeds grid_normals afterwards); FB: force_scratch(H, W), row buffers. Pass 1 copies x into XS
    (in the blocks' loop instead, each row just before use, it was 0.92-0.93x on full sheets). Pass
    2 splits the rows into contiguous blocks of equal work (`blocks`; 0: FB.shape[0], one per
    thread it was made for; _block_start); a block walks its rows once, keeping three rows'
    terms (_row_terms: unit-stride, branch-free loops, SIMD) in a rolling buffer that stays in cache, and gathers each row's f as soon as the row below is done. A
    block also evaluates the row above it and the row below it (for their warp/diagonal links and
    bending): 2 rows per block computed twice, and no row is shared between threads, so every
    force is the same expression evaluated in the same order whatever the thread count: results
    are bit-identical with 1, 2 or n threads (and to the earlier full-grid FB form of this kernel).
    Only the nodes in the runs (row_spans of the live mask, or full_spans), widened to multiples
    of 4 (_hi: the dead nodes added give 0), are computed and written (a row buffer's columns that held an earlier
    row are zeroed, _clear_stale; FB may hold anything on entry: a block zeroes its buffers whole
    unless its last call left them zero, each row's runs cleared at its end and marked FB_CLEAN; the
    whole zeroing was ~10 % of the pass on 654-column atlases). Every link with k > 0 starts at a
    node of a run; XS and f must come zeroed (as simulate allocates them) so dead nodes read as 0.
    The elastic energy is not computed here (see grid_energy), to keep the loops reduction-free.
    """
    H, W = rest.shape
    for i0 in prange(H):
        _copy_row(x, rest, XS, run_ptr, runs, np.int64(i0))
    # blocks <= 0: one per row-buffer set of FB. Never numba.get_num_threads() here: a function that
    # reads it holds a dynamic global and numba cannot cache it (nor run_steps, which calls it)
    nb = max(1, min(blocks if blocks > 0 else FB.shape[0], FB.shape[0], H))
    for b0 in prange(nb):
        b = np.int64(b0)
        r0 = _block_start(run_ptr, runs, b, nb)
        r1 = _block_start(run_ptr, runs, b + 1, nb)
        if FB[b, 3, 0, 0] != FB_CLEAN:  # whatever an earlier call or the caller left
            for s in range(3):
                for o in range(FB.shape[2]):
                    for J in range(FB.shape[3]):
                        FB[b, s, o, J] = 0.0
        if r0 >= r1:  # an empty block (more blocks than rows with work)
            FB[b, 3, 0, 0] = FB_CLEAN
            continue
        for i in range(r0 - 1, r1 + 1):
            q0, q1 = _row_runs(run_ptr, i, H)
            if i - 3 >= r0 - 1:
                p0, p1 = _row_runs(run_ptr, i - 3, H)
                _clear_stale(FB[b, (i + 3) % 3], runs, p0, p1, q0, q1, W)
            _row_terms(XS, FB[b, (i + 3) % 3], i, runs, q0, q1, rest, kx, ky, kd1, kd2, kbx, kby, bending)
            g = i - 1
            if g >= r0:
                for r in range(run_ptr[g], run_ptr[g + 1]):
                    _row_gather(f, FB[b, (g + 2) % 3], FB[b, g % 3], FB[b, i % 3], FB[b, 3], g,
                                _lo(runs, r), _hi(runs, r, W))
        for i in range(max(r0 - 1, r1 - 2), r1 + 1):  # the three rows the buffers hold: left zero
            q0, q1 = _row_runs(run_ptr, i, H)
            for r in range(q0, q1):
                _zero_cols(FB[b, (i + 3) % 3], _lo(runs, r), _hi(runs, r, W))
        FB[b, 3, 0, 0] = FB_CLEAN


@njit(parallel=True, cache=True, nogil=True)
def grid_normals(XS, normals, run_ptr, runs):
    """Unit normal per grid node from central differences of the positions in XS (as left by
    grid_forces_soa); an absent neighbour is replaced by the node itself (one-sided difference),
    branch-free through the 0/1 live mask XS[3]. normals: (H, W, 3), written on the nodes of the
    runs (row_spans) only: the others keep what they hold (0 from buffers: dead nodes need none)."""
    H = normals.shape[0]
    one = np.uint64(1)
    for i0 in prange(H):
        i = np.int64(i0)
        I = i + 1
        for r in range(run_ptr[i], run_ptr[i + 1]):
            for j in range(runs[r, 0], runs[r, 1]):
                J = j + one
                Jr = J + one
                Jl = J - one
                mr, ml, mu, md = XS[3, I, Jr], XS[3, I, Jl], XS[3, I + 1, J], XS[3, I - 1, J]
                ux = mr * XS[0, I, Jr] + (1.0 - mr) * XS[0, I, J] - ml * XS[0, I, Jl] - (1.0 - ml) * XS[0, I, J]
                uy = mr * XS[1, I, Jr] + (1.0 - mr) * XS[1, I, J] - ml * XS[1, I, Jl] - (1.0 - ml) * XS[1, I, J]
                uz = mr * XS[2, I, Jr] + (1.0 - mr) * XS[2, I, J] - ml * XS[2, I, Jl] - (1.0 - ml) * XS[2, I, J]
                wx = mu * XS[0, I + 1, J] + (1.0 - mu) * XS[0, I, J] - md * XS[0, I - 1, J] - (1.0 - md) * XS[0, I, J]
                wy = mu * XS[1, I + 1, J] + (1.0 - mu) * XS[1, I, J] - md * XS[1, I - 1, J] - (1.0 - md) * XS[1, I, J]
                wz = mu * XS[2, I + 1, J] + (1.0 - mu) * XS[2, I, J] - md * XS[2, I - 1, J] - (1.0 - md) * XS[2, I, J]
                nx = uy * wz - uz * wy
                ny = uz * wx - ux * wz
                nz = ux * wy - uy * wx
                inv = XS[3, I, J] / (math.sqrt(nx * nx + ny * ny + nz * nz) + 1e-300)
                normals[i, j, 0] = nx * inv
                normals[i, j, 1] = ny * inv
                normals[i, j, 2] = nz * inv


@njit(cache=True, nogil=True)
def grid_energy(x, rest, kx, ky, kd1, kd2, kbx, kby):
    """Elastic energy of the grid links and bending stencils (for the guard and the metrics)."""
    H, W = rest.shape
    e = 0.0
    for i in range(H):
        for j in range(W):
            for di, dj, k, l0f in ((0, 1, kx, 1.0), (1, 0, ky, 1.0), (1, 1, kd1, SQRT2), (1, -1, kd2, SQRT2)):
                kk = k[i, j]
                if kk > 0.0:
                    dx = x[i + di, j + dj, 0] - x[i, j, 0]
                    dy = x[i + di, j + dj, 1] - x[i, j, 1]
                    dz = x[i + di, j + dj, 2] - x[i, j, 2]
                    d = math.sqrt(dx * dx + dy * dy + dz * dz) - l0f * rest[i, j]
                    e += 0.5 * kk * d * d
            if kbx[i, j] > 0.0:
                for c in range(3):
                    lc = x[i, j - 1, c] - 2.0 * x[i, j, c] + x[i, j + 1, c]
                    e += 0.5 * kbx[i, j] * lc * lc
            if kby[i, j] > 0.0:
                for c in range(3):
                    lc = x[i - 1, j, c] - 2.0 * x[i, j, c] + x[i + 1, j, c]
                    e += 0.5 * kby[i, j] * lc * lc
    return e


@njit(cache=True, nogil=True, inline="always")
def _weight2(idx, w, inv_mass, e):
    s = 0.0
    for t in range(idx.shape[1]):
        q = idx[e, t]
        if q < 0:
            break
        s += w[e, t] * w[e, t] * inv_mass[q]
    return s


@njit(cache=True, nogil=True, inline="always")
def _shift(y, idx, w, inv_mass, e, sx, sy, sz):
    """Move the ties of embedded point e by im_t w_t (sx, sy, sz) in y (positions or velocities)."""
    for t in range(idx.shape[1]):
        q = idx[e, t]
        if q < 0:
            break
        a = inv_mass[q] * w[e, t]
        y[q, 0] += a * sx
        y[q, 1] += a * sy
        y[q, 2] += a * sz


@njit(cache=True, nogil=True)
def project_seams(x, v, inv_mass, idx, w, pair_a, pair_b, welded, chain_a, chain_b, chain_rest,
                  chains_on, h, iters, relax, max_move):
    """Hard seam constraints, projected after each leapfrog step (Gauss-Seidel, `iters` sweeps).

    Welded pairs: x_e(a) = x_e(b); eased seams (chains_on): consecutive bonding particles at R_s.
    The correction of an embedded point goes to its ties weighted by w_t / m_t (the mass-weighted
    least-norm change that satisfies the constraint). Velocities are made consistent inelastically:
    the constraint's rate (relative velocity of a welded pair; of a chain along its direction) is
    removed the same way, so neither a closing correction nor a collision pushing a tie back makes
    speed out of nothing. `relax` (0..1] is the fraction removed per sweep and no sweep moves a
    constraint by more than max_move (metres): a kick guard. This keeps a welded seam closed under
    gravity without seam springs so stiff that they would shrink h.
    """
    for _ in range(iters):
        for p in range(pair_a.shape[0]):
            if welded[p] == 0:
                continue
            a = pair_a[p]
            b = pair_b[p]
            W = _weight2(idx, w, inv_mass, a) + _weight2(idx, w, inv_mass, b)
            if W <= 0.0:
                continue
            for y, is_x in ((x, True), (v, False)):
                ax, ay, az = _embedded(y, idx, w, a)
                bx, by, bz = _embedded(y, idx, w, b)
                r = relax
                if is_x:
                    gap = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2 + (bz - az) ** 2)
                    if relax * gap > max_move:
                        r = max_move / gap
                lx = r * (bx - ax) / W
                ly = r * (by - ay) / W
                lz = r * (bz - az) / W
                _shift(y, idx, w, inv_mass, a, lx, ly, lz)
                _shift(y, idx, w, inv_mass, b, -lx, -ly, -lz)
        if not chains_on:
            continue
        for c in range(chain_a.shape[0]):
            a = chain_a[c]
            b = chain_b[c]
            W = _weight2(idx, w, inv_mass, a) + _weight2(idx, w, inv_mass, b)
            ax, ay, az = _embedded(x, idx, w, a)
            bx, by, bz = _embedded(x, idx, w, b)
            dx = bx - ax
            dy = by - ay
            dz = bz - az
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d < 1e-12 or W <= 0.0:
                continue
            r = relax
            if relax * abs(d - chain_rest[c]) > max_move:
                r = max_move / abs(d - chain_rest[c])
            s = r * (d - chain_rest[c]) / (d * W)
            _shift(x, idx, w, inv_mass, a, s * dx, s * dy, s * dz)
            _shift(x, idx, w, inv_mass, b, -s * dx, -s * dy, -s * dz)
            nx, ny, nz = dx / d, dy / d, dz / d
            vax, vay, vaz = _embedded(v, idx, w, a)
            vbx, vby, vbz = _embedded(v, idx, w, b)
            rate = relax * ((vbx - vax) * nx + (vby - vay) * ny + (vbz - vaz) * nz) / W
            _shift(v, idx, w, inv_mass, a, rate * nx, rate * ny, rate * nz)
            _shift(v, idx, w, inv_mass, b, -rate * nx, -rate * ny, -rate * nz)
