"""The step loop (numba): one leapfrog step of the whole scene, n times, without leaving compiled code.

The one loop of the engine: engine.integrator.Integrator drives it for a run; the benchmarks and
the kernel tests call it on bare grids (grid_only). Its arguments are a few groups (tuples of
arrays and numbers, unpacked inside: no cost per step), each built once per run:

    state   (x, v, welded, lam_pair, lam_chain)         what the State holds (engine.state)
    grid    (rest, kx, ky, kd1, kd2, kbx, kby, run_ptr, runs, bending)   the Model's grid (grid_group)
    parts   (inv_mass, gscale, drag_area)               per particle, for this run (mass scaling, pins)
    bufs    (f, XS, FB, normals, speed2, xe, ke)        scratch (buffers); ke: kinetic damping's memory
    ctl     (h, gy, damping, beta, weld_tol, chains_on, proj_iters, kinetic, pairs_learn, pair_deadband,
             blocks)  this chunk's settings
    seams   (emb_idx, emb_w, pair_a, pair_b, k_pair, cap, lam_cap,
             chain_a, chain_b, chain_rest, k_chain, chain_cap, chain_floor,
             route, routed, push_slack, hinges)  or None (route: engine.route's waypoints; push_slack:
            SimOptions.seam_line_push_slack; hinges: engine.seamhinge's (pair, idx, w, k, l0, rest, mode),
            0 rows: off)
    body    (sdf, origin, inv_h, skin, mu_s, mu_k, lipschitz, contact, x_ref, clear, emb_idx, emb_w, plane,
             plane_r, live, hold_idx, hold_y0, hold_m, hold_par)  or None (emb_idx, emb_w: the embedded
            points that collide too, engine.outline_contact; 0 rows: none; plane, plane_r: the contact
            plane cache, body.collide_body_planes, plane_r 0: off;
            live: the fabric nodes, the only ones body contact walks, body.collide_body_live; hold_*: the
            top edge's vertical hold, engine.tophold, 0 rows: off)
    selfc   SelfContact.args() or None
    trace   (probe, out): out[s] = (x, v) of particle `probe` after step s, or None

None switches a part off at compile time (numba prunes the branch), so a bare grid compiles
without the seam, contact and self-contact code.

One step (docs/METHOD.md section 1, the paper's order): grid forces (links, bending); every
NORMAL_EVERY steps the node normals for air drag; seam forces and multipliers on the embedded
bonding particles; leapfrog V += h M^-1 F, r += h V; seam projection (optional); self-contact;
body contact last (the body has the last word).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit

from . import kernels
from .body import NEAR_LIMIT, collide_body_live
from .outline_contact import OUTLINE_FLOOR_M, collide_outline
from .seamhinge import hinge_forces
from .selfcontact import self_contact
from .tophold import top_hold_forces

# run_steps (serial, cached) calls parallel kernels. Loaded from numba's cache it does not start
# numba's threading layer itself (numba issue 8578), and its first parallel region then crashed
# (a segfault in every second run of tools/step_profile.py, which calls run_steps before anything
# else parallel; the Integrator sets the thread count, and so starts the layer, before each chunk).
# Asking for the thread count starts it.
numba.get_num_threads()

PROJECTION_RELAX = 1.0  # fraction of a seam constraint's violation removed per sweep
WELD_CLOSE_SPEED = 5.0  # m/s: a seam constraint never closes faster (guards against a kick)
SEAM_DEADBAND = 5e-5  # m: seam multipliers stop learning below this violation (kernels.seam_forces)
NORMAL_EVERY = 8  # steps between updates of the node normals used by air drag (they turn slowly)


@njit(cache=True, nogil=True)
def _seam_step(x, f, xe, welded, lam_pair, lam_chain, seams, beta, weld_tol, chains_on, pairs_learn, pair_deadband):
    (idx, w, pair_a, pair_b, k_pair, cap, lam_cap, chain_a, chain_b, chain_rest, k_chain, chain_cap, chain_floor,
     route, routed, push_slack, hinges) = seams
    gmax, gmean, _ = kernels.seam_forces(x, idx, w, xe, pair_a, pair_b, k_pair, cap, weld_tol, welded, chain_a,
                                         chain_b, chain_rest, k_chain, f, lam_pair, lam_chain, chain_floor,
                                         lam_cap, chain_cap, beta, chains_on, SEAM_DEADBAND, route, routed,
                                         pairs_learn, pair_deadband, push_slack)
    h_pair, h_idx, h_w, h_k, h_l0, h_rest, h_mode = hinges
    if h_pair.shape[0] > 0:
        hinge_forces(x, f, xe, idx, w, pair_a, pair_b, welded, h_pair, h_idx, h_w, h_k, h_l0, h_rest, h_mode)
    return gmax, gmean


@njit(cache=True, nogil=True)
def _project(x, v, inv_mass, welded, seams, chains_on, h, iters):
    idx, w, pair_a, pair_b, _, _, _, chain_a, chain_b, chain_rest, _, _, _, _, _, _, _ = seams
    if iters > 0 and pair_a.shape[0] > 0:
        kernels.project_seams(x, v, inv_mass, idx, w, pair_a, pair_b, welded, chain_a, chain_b, chain_rest,
                              chains_on, h, iters, PROJECTION_RELAX, WELD_CLOSE_SPEED * h / iters)


@njit(cache=True, nogil=True)
def _collide(x, v, inv_mass, h, body):
    (sdf, origin, inv_h, skin, mu_s, mu_k, lipschitz, contact, x_ref, clear, emb_idx, emb_w, plane, plane_r, live,
     _, _, _, _) = body
    collide_body_live(x, v, inv_mass, sdf, origin, inv_h, skin, mu_s, mu_k, h, contact, x_ref, clear,
                      lipschitz, NEAR_LIMIT, plane, plane_r, live)
    if emb_idx.shape[0] > 0:
        collide_outline(x, v, inv_mass, emb_idx, emb_w, sdf, origin, inv_h, OUTLINE_FLOOR_M, mu_s, mu_k, clear)


@njit(cache=True, nogil=True)
def _kinetic_damping(v, inv_mass, ke, W, run_ptr, runs):
    """Kinetic damping (dynamic relaxation): once the kinetic energy 1/2 sum M v^2 (inertial mass)
    has passed a peak, every velocity is set to zero. ke = (kinetic energy after the last step,
    resets so far, 1 if the next step starts from rest: kernels.leapfrog's hv). Walks the runs
    (particles i * W + j, in index order: the sum of the whole grid's, dead nodes adding nothing)."""
    e = 0.0
    for i in range(run_ptr.shape[0] - 1):
        row = np.uint64(i) * np.uint64(W)
        for r in range(run_ptr[i], run_ptr[i + 1]):
            for p in range(row + runs[r, 0], row + runs[r, 1]):
                im = inv_mass[p]
                if im > 0.0:
                    e += (v[p, 0] * v[p, 0] + v[p, 1] * v[p, 1] + v[p, 2] * v[p, 2]) / im
    e *= 0.5
    if e < ke[0]:
        for p in range(v.shape[0]):
            if inv_mass[p] > 0.0:
                v[p, 0] = 0.0
                v[p, 1] = 0.0
                v[p, 2] = 0.0
        ke[1] += 1.0
        ke[2] = 1.0
        e = 0.0
    ke[0] = e


@njit(cache=True, nogil=True)
def run_steps(n, state, grid, parts, bufs, ctl, seams, body, selfc, trace):
    """n steps; returns (max speed, max seam gap, mean seam gap, finite). Stops early, finite False,
    when a speed is no longer finite."""
    x, v, welded, lam_pair, lam_chain = state
    rest, kx, ky, kd1, kd2, kbx, kby, run_ptr, runs, bending = grid
    inv_mass, gscale, drag_area = parts
    f, XS, FB, normals, speed2, xe, ke = bufs
    h, gy, damping, beta, weld_tol, chains_on, proj_iters, kinetic, pairs_learn, pair_deadband, blocks = ctl
    H, W = rest.shape
    x3, f3, normals3 = x.reshape(H, W, 3), f.reshape(H, W, 3), normals.reshape(H, W, 3)
    vmax = 0.0
    gmax = 0.0
    gmean = 0.0
    drag_on = drag_area.shape[0] > 0 and drag_area.max() > 0.0
    for step in range(n):
        kernels.grid_forces_soa(x3, rest, kx, ky, kd1, kd2, kbx, kby, f3, XS, FB, run_ptr, runs, bending, blocks)
        if drag_on and step % NORMAL_EVERY == 0:
            kernels.grid_normals(XS, normals3, run_ptr, runs)
        if seams is not None:
            if welded.shape[0] > 0:
                gmax, gmean = _seam_step(x, f, xe, welded, lam_pair, lam_chain, seams, beta, weld_tol, chains_on,
                                         pairs_learn, pair_deadband)
        if body is not None and body[15].shape[0] > 0:  # the top edge's hold (engine.tophold; sewing, opt-in)
            top_hold_forces(x, v, f, body[15], body[16], body[17], body[18])
        vmax = kernels.leapfrog(x, v, f, inv_mass, 0.0, gy, 0.0, damping, h, speed2, normals, drag_area, gscale,
                                0.5 * h if ke[2] > 0.0 else h, run_ptr, runs)
        ke[2] = 0.0
        if seams is not None:
            _project(x, v, inv_mass, welded, seams, chains_on, h, proj_iters)
        if selfc is not None:
            self_contact(x, v, h, *selfc)
        if body is not None:
            _collide(x, v, inv_mass, h, body)
        if kinetic:
            _kinetic_damping(v, inv_mass, ke, W, run_ptr, runs)
        if trace is not None:
            probe, out = trace
            for c in range(3):
                out[step, c] = x[probe, c]
                out[step, 3 + c] = v[probe, c]
        if not (vmax < 1e30):
            return vmax, gmax, gmean, False
    # the speed that counts is after the contact response (a particle pressed onto the body gains
    # h * F/m in leapfrog and loses it again in the collision)
    return kernels.max_speed(v, inv_mass), gmax, gmean, kernels.all_finite(x, v)


def grid_group(rest, kx, ky, kd1, kd2, kbx, kby, spans) -> tuple:
    """The grid group of run_steps; spans: (run_ptr, runs) of kernels.row_spans or full_spans."""
    bending = bool((kbx > 0).any() or (kby > 0).any())
    return (rest, kx, ky, kd1, kd2, kbx, kby, spans[0], spans[1], bending)


def buffers(H: int, W: int, n_embedded: int) -> tuple:
    """Zeroed scratch of run_steps (grid_forces_soa needs XS, FB and f zeroed once: dead nodes stay 0)."""
    N = H * W
    return (np.zeros((N, 3)), np.zeros((4, H + 2, W + 2)), kernels.force_scratch(H, W), np.zeros((N, 3)),
            np.zeros(N), np.zeros((n_embedded, 3)), np.zeros(3))


def control(h: float, gy: float = 0.0, damping: float = 0.0, beta: float = 0.0, weld_tol: float = 0.0,
            chains_on: bool = False, proj_iters: int = 0, kinetic: bool = False, pairs_learn: bool = True,
            pair_deadband: float = 0.0, blocks: int = 0) -> tuple:
    """The ctl group of run_steps (types fixed: one compiled loop whatever the values). pair_deadband
    (m): the pairs' multipliers learn only above this gap (and SEAM_DEADBAND; kernels.seam_forces).
    blocks: the grid pass's row blocks, the thread count of the chunk (0: one per row-buffer set of FB)."""
    return (float(h), float(gy), float(damping), float(beta), float(weld_tol), bool(chains_on), int(proj_iters),
            bool(kinetic), bool(pairs_learn), float(pair_deadband), int(blocks))


def grid_only(x: np.ndarray, v: np.ndarray, grid: tuple, inv_mass: np.ndarray, h: float,
              damping: float = 0.0, kinetic: bool = False) -> tuple:
    """run_steps' (state, grid, parts, bufs, ctl) for a bare grid: no seams, drag or gravity, true
    inertia (call run_steps(n, *grid_only(...), None, None, None, trace))."""
    N = x.shape[0]
    H, W = grid[0].shape
    return ((x, v, np.zeros(0, np.uint8), np.zeros((0, 3)), np.zeros(0)), grid,
            (inv_mass, np.ones(N), np.zeros(N)), buffers(H, W, 0),
            control(h, damping=damping, kinetic=kinetic))
