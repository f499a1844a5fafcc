"""Sew and drape: the staged leapfrog run from a Model to a settled garment.

Stages (as real garment simulators do): SEW with gravity off and heavy damping while the seams
close under a ramped, capped pull; once every bonding pair has closed to `weld_tol` it is welded;
then DRAPE under full gravity until static equilibrium or the time cap. The result says which
stop happened. Equilibrium: for eq_time of simulated time, over every window of eq_window (20 ms, whatever the
step), the particles' drift speed |x_end - x_start| / window has its eq_quantile (99 %) below eq_speed (1 cm/s) and its
max below eq_speed_max (10 cm/s). Why drift, not the instantaneous speed, and not the max alone: a
particle ticking against the body or another layer (a contact resolved each step) or ringing in a
stiff, nearly undamped mode keeps its instantaneous speed at cm/s to dm/s long after the garment
has stopped moving, while its position stays put; the bound on the max still rules out any real
sliding or swinging.

Sleeping (freezing settled regions) is measured, not built: every drape window the run counts the
8 x 8 grid tiles whose particles all drifted below SLEEP_SPEED over this window and the one before,
and reports the share of particle-steps spent in such tiles (`sleep_potential`): an upper bound on
the work sleeping could save. On the bundled garments it is a few percent (the whole garment settles
together, only the last tenths of a second have still tiles), too little for the error a frozen
region brings (it stops creeping, so the result depends on when it fell asleep).

Step size: Gershgorin bound on the stiffness of every particle (grid links, bending stencil,
seam springs through the embedding weights), h = safety * 2 / sqrt(max_i lambda_i / m_i);
Gershgorin over-estimates the largest eigenvalue, so safety = 0.9 keeps a real margin.

Guard: every chunk of steps checks for non-finite values and runaway speed (> max_speed), and
engine.guard judges such a chunk: a numerical blow-up (energy doubling, positions really moving
that fast, non-finite values) is thrown away and the run resumes from the last good state with h
halved (a back-off), at most `max_backoffs` times, then fails with SimulationError saying which;
a contact that resists (fast particles pressed on the body that do not move) keeps the chunk, its
velocities set to what the particles moved. Every verdict is in SimResult.guard_events (metrics
`guard_events`). Nothing non-finite is ever returned.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
import numba
from numba import njit

from . import kernels
from .model import Model
from .guard import judge_chunk
from .pushout import push_out_start

G = 9.81
PARALLEL_MIN_PARTICLES = 30_000
PROJECTION_RELAX = 1.0  # fraction of a seam constraint's violation removed per sweep
WELD_CLOSE_SPEED = 5.0  # m/s: a seam constraint never closes faster (guards against a kick)
SEAM_DEADBAND = 5e-5  # m: seam multipliers stop learning below this violation (kernels.seam_forces)
NORMAL_EVERY = 8  # steps between updates of the node normals used by air drag (they turn slowly)
GUARD_EVENTS_KEPT = 50  # the first this many guard verdicts are kept in SimResult.guard_events
SLEEP_TILE = 8  # grid nodes per side of a tile that could sleep (sleep_potential)
SLEEP_SPEED = 2e-3  # m/s: drift below which a tile counts as settled


class SimulationError(RuntimeError):
    pass


class Cancelled(RuntimeError):
    pass


@dataclass
class SimOptions:
    dt: Optional[float] = None  # None: automatic (CFL-type bound)
    mass_scaling: float = 0.9  # quantile of stiffness/mass the step is set by (see inertia); 0: off
    safety: float = 0.9
    gravity: float = G
    free_space_gravity: bool = False  # with no body there is nothing to hang on: drape without gravity
    sew_gravity: float = 0.0  # fraction of gravity while sewing
    sew_damping: float = 6.0  # 1/s, mass-proportional (the paper's C = c m)
    drape_damping: float = 8.0  # 1/s: settles fast; the static equilibrium does not depend on it
    air_drag: bool = True
    self_collision: bool = True
    sew_time_max: float = 1.0  # s of simulated time; pairs still open then keep pulling (and weld) while draping
    # opt-in: sewing also ends when it stalls, a few pairs (at most sew_stall_open of them) still open
    # and the largest gap not 10 % smaller for sew_stall_time s; they keep pulling, and weld, while
    # draping. Off by default: on the T-shirt it saves 21 % of the steps (10 % of the wall time) but
    # moves the drape (p95 4.9 mm, max 29 mm) and the outline deviation max goes 2.4 -> 3.7 mm
    sew_stall_time: Optional[float] = None  # None: off (0.15 is the measured setting)
    sew_stall_open: float = 0.02  # fraction of the pairs
    drape_time_max: float = 6.0
    drape_time_min: float = 0.3
    ramp_time: float = 0.15  # s to ramp the seam pull and the chain rest length
    close_speed: float = 0.5  # m/s: the seam pull cap drives a piece at about this speed
    cap_doubling_time: float = 0.1  # s: the cap doubles this often while sewing (see simulate)
    seam_strain_cap: float = 0.1  # and never strains the fabric by more than this
    weld_tol: float = 1e-3  # m
    weld_factor: float = 0.5  # weld stiffness / stiffest structural spring of the two pieces
    seam_integral_rate: float = 10.0  # 1/s: welded pairs' and chains' multipliers learn their load at this rate
    seam_thread: bool = True  # equal seams get a chain too: a sewn seam keeps its length l_s
    # seam chains: their multipliers pull (up to the cap) to keep the seam from stretching; with
    # seam_line_compression their spring also resists compression (a stitched seam hardly gathers),
    # and their multipliers push with at most seam_line_push x the cap (0: the spring alone; pushing
    # multipliers buckle the fabric beside a compressed seam and the dress then never settles)
    seam_line_compression: bool = True
    seam_line_push: float = 0.0
    weld_load_factor: float = 4.0  # welded pairs and chains may carry this x the seam's strain-cap force
    projection_iters: int = 0  # Gauss-Seidel sweeps of the welded-pair / eased-chain constraints per step
    seam_dt_budget: float = 4.0  # seam springs may raise a tie's stiffness/mass to (1 + this) x the fabric's max
    chain_factor: float = 3.0  # eased seams: chain stiffness / stiffest spring, per 5 % of ease
    skin: float = 0.004  # m, collision offset from the body surface
    friction: Optional[float] = None  # None: the fabric's
    sew_friction: float = 0.0  # pieces slide freely over the body while sewing (and while any pair is open)
    eq_speed: float = 0.01  # m/s, for the eq_quantile of particle speeds
    eq_quantile: float = 0.99
    eq_speed_max: float = 0.1  # m/s, for the fastest particle
    eq_window: float = 0.02  # s of simulated time over which drift speeds are measured
    eq_time: float = 0.2  # s
    chunk: int = 64  # steps between checks
    max_speed: float = 50.0  # m/s: beyond this the run is unstable
    max_backoffs: int = 4
    wall_cap_s: Optional[float] = None
    # numba threads for the step: 0 = automatic (all cores only for big scenes: below
    # PARALLEL_MIN_PARTICLES the fork/join of a parallel region costs more than it saves, and on a
    # busy machine a parallel region can stall for a scheduler tick)
    threads: int = 0


@dataclass
class Progress:
    stage: str
    t: float
    steps: int
    steps_per_s: float
    seam_gap_max_mm: float
    max_speed: float
    fraction: float
    x: np.ndarray  # (N, 3) current positions (a view: copy if kept)


@dataclass
class SimResult:
    x: np.ndarray  # (H*W, 3)
    v: np.ndarray
    xe: np.ndarray  # embedded points (bonding + hem)
    welded: np.ndarray
    steps: int
    dt: float
    sim_time: float
    wall_s: float
    converged: bool
    stop_reason: str
    backoffs: int
    seam_gap_max: float
    seam_gap_mean: float
    energy_elastic: float
    energy_kinetic: float
    passes: list[str]
    lam_pair: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # welded pairs' learnt load, N
    mass_scaled: int = 0  # particles whose inertial mass was raised (see inertia)
    sleep_potential: float = 0.0  # share of particle-steps in settled tiles (see SleepMeter)
    sew_end: str = ""  # how sewing ended: "all welded", "stalled" (SewProgress), "time cap", "no seams"
    sew_time: float = 0.0  # s of simulated time spent sewing
    warnings: list[str] = field(default_factory=list)  # e.g. pieces pushed out of the body (engine.pushout)
    guard_events: list[str] = field(default_factory=list)  # stability guard verdicts: blow-ups, held contacts
    history: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class SeamArrays:
    pair_a: np.ndarray
    pair_b: np.ndarray
    k_pair: np.ndarray
    cap: np.ndarray  # initial (post-ramp) cap per pair, N: drives a piece at about close_speed
    cap_max: np.ndarray  # the cap never exceeds this: the fabric strained by seam_strain_cap
    chain_a: np.ndarray
    chain_b: np.ndarray
    chain_r0: np.ndarray  # initial rest (the side's own R^p)
    chain_r1: np.ndarray  # final rest R_s
    k_chain: np.ndarray
    chain_cap: np.ndarray  # |multiplier| cap per chain link, N (as cap_max)


def seam_arrays(model: Model, opt: SimOptions) -> SeamArrays:
    pts = model.pts
    S = len(model.seam_names)
    kmax = np.array([max(p.lattice.kx, p.lattice.ky) for p in model.pieces])
    emin = np.array([min(p.lattice.tensile()) for p in model.pieces])
    pmass = np.array([p.mass for p in model.pieces])
    k_seam = np.zeros(S)
    cap_seam = np.zeros(S)
    capmax_seam = np.zeros(S)
    for s, (a, b) in enumerate(model.seam_pieces):
        k_seam[s] = opt.weld_factor * max(kmax[a], kmax[b])
        n = pts.seam_n[s]
        cap_speed = opt.sew_damping * opt.close_speed * min(pmass[a], pmass[b]) / n
        cap_strain = opt.seam_strain_cap * min(emin[a], emin[b]) * pts.seam_Rs[s]
        cap_seam[s] = min(cap_speed, cap_strain)
        capmax_seam[s] = cap_strain
    ca, cb, r0, r1, kc, cc = [], [], [], [], [], []
    for s in range(S):
        ratio = max(pts.seam_R[s]) / pts.seam_Rs[s]
        eased = ratio > 1.0 + 1e-9
        if not eased and not opt.seam_thread:
            continue  # equal sides: consecutive bonding particles already rest at R_s
        # eased seam: both sides' consecutive bonding particles are pulled to R_s; the stiffness grows
        # with the ease so that compressing the long side leaves a similar small length error.
        # Equal seam: one side's chain is the stitch thread (the welded pairs carry it to the other)
        kfac = max(1.0, opt.chain_factor * (ratio - 1.0) / 0.05) if eased else 1.0
        for side in ((0, 1) if eased else (0,)):
            sel = np.nonzero((pts.seam == s) & (pts.side == side))[0]
            sel = sel[np.argsort(pts.order[sel])]
            ca.append(sel[:-1])
            cb.append(sel[1:])
            r0.append(np.full(len(sel) - 1, pts.seam_R[s, side]))
            r1.append(np.full(len(sel) - 1, pts.seam_Rs[s]))
            kc.append(np.full(len(sel) - 1, kfac * max(kmax[model.seam_pieces[s][side]], 1e-9)))
            cc.append(np.full(len(sel) - 1, capmax_seam[s]))
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    sa = SeamArrays(pair_a=pts.pair_a.astype(np.int64), pair_b=pts.pair_b.astype(np.int64),
                    k_pair=k_seam[pts.pair_seam], cap=cap_seam[pts.pair_seam], cap_max=capmax_seam[pts.pair_seam],
                    chain_a=cat(ca, np.int64), chain_b=cat(cb, np.int64), chain_r0=cat(r0, np.float64),
                    chain_r1=cat(r1, np.float64), k_chain=cat(kc, np.float64), chain_cap=cat(cc, np.float64))
    _fit_seam_stiffness(model, sa, opt.seam_dt_budget)
    return sa


def _fit_seam_stiffness(model: Model, sa: SeamArrays, budget: float) -> None:
    """Lower seam spring constants where they would shrink the time step.

    A seam spring acting through embedding weights adds k |w_t| (sum|w_a| + sum|w_b|) to the
    Gershgorin bound of each tie t. Each tie gets a stiffness budget of `budget` times what the
    fabric's stiffest particle has per unit mass (omega^2_max m_t), shared by the seam terms that
    touch it; a spring is capped by its tightest tie. The step is then at most 1/sqrt(1 + budget)
    of the fabric's own (instead of several times smaller at light, heavily extrapolated corners).
    """
    empty = SeamArrays(*(np.zeros(0, np.int64) if f in ("pair_a", "pair_b", "chain_a", "chain_b") else np.zeros(0)
                         for f in SeamArrays.__dataclass_fields__))
    lam = stiffness_bound(model, empty)
    m = model.mass.reshape(-1)
    live = m > 0
    w2 = (lam[live] / m[live]).max()
    cap = budget * w2 * m  # N/m each particle may take from seam springs
    idx, w = model.emb.idx, model.emb.w
    absw = np.abs(w).sum(axis=1)
    terms = [(sa.pair_a, sa.pair_b, sa.k_pair), (sa.chain_a, sa.chain_b, sa.k_chain)]
    uses = np.zeros_like(lam)
    for a, b, _ in terms:
        for e in (a, b):
            rows = idx[e]
            np.add.at(uses, rows[rows >= 0], 1.0)
    share = np.where(uses > 0, cap / np.maximum(uses, 1.0), np.inf)
    for a, b, k in terms:
        if len(k) == 0:
            continue
        allowed = np.full(len(k), np.inf)
        for e, other in ((a, b), (b, a)):
            rows = idx[e]
            per_k = np.abs(w[e]) * (absw[e] + absw[other])[:, None]  # contribution per unit k
            lim = np.where((rows >= 0) & (per_k > 0), share[np.maximum(rows, 0)] / np.where(per_k > 0, per_k, 1.0),
                           np.inf)
            allowed = np.minimum(allowed, lim.min(axis=1))
        np.minimum(k, allowed, out=k)


def drift_speed(x: np.ndarray, x_prev: np.ndarray, dt: float) -> np.ndarray:
    """|x - x_prev| / dt per particle (N,): the speed over a window."""
    d = x - x_prev
    return np.sqrt(np.einsum("ij,ij->i", d, d)) / dt


def _drift_speeds(speed: np.ndarray, free: np.ndarray, q: float) -> tuple[float, float]:
    """(q-quantile, max) over free particles of the window speeds (drift_speed)."""
    sp = speed[free]
    if len(sp) == 0:
        return 0.0, 0.0
    k = min(len(sp) - 1, int(q * len(sp)))
    return float(np.partition(sp, k)[k]), float(sp.max())


class SewProgress:
    """Ends a sewing stage that has stalled: at most `open_frac` of the pairs still open and the
    largest gap not 10 % smaller for `stall_time` (s of simulated time). The last pairs are then
    often held apart by the fabric pressed on the body (the T-shirt's armhole at the shoulder blade,
    1.7-2.4 mm for 0.6 s) and close once gravity drapes the garment; they keep pulling, and weld,
    in the drape stage."""

    def __init__(self, stall_time: float, open_frac: float, min_time: float):
        self.stall_time, self.open_frac, self.min_time = stall_time, open_frac, min_time
        self.best, self.t_best = math.inf, 0.0

    def stalled(self, t: float, gap_max: float, n_open: int, n_pairs: int) -> bool:
        if gap_max < 0.9 * self.best:
            self.best, self.t_best = gap_max, t
        return (t >= self.min_time and t - self.t_best >= self.stall_time and 0 < n_open
                and n_open <= self.open_frac * n_pairs)


class SleepMeter:
    """Measures what sleeping could save: the share of particle-steps spent in SLEEP_TILE-square
    tiles of the grid whose live particles all drifted below SLEEP_SPEED over two windows in a row."""

    def __init__(self, H: int, W: int, live: np.ndarray, tile: int = SLEEP_TILE):
        self.H, self.W, self.tile = H, W, tile
        self.ph, self.pw = (-H) % tile, (-W) % tile
        self.live = live.reshape(H, W)
        self.count = self._tiles(self.live.astype(np.float64), np.sum)  # live particles per tile
        self.total = float(self.count.sum())
        self.prev = np.zeros_like(self.count, dtype=bool)
        self.sleepy = 0.0  # particle-steps in settled tiles

    def _tiles(self, a: np.ndarray, reduce) -> np.ndarray:
        a = np.pad(a, ((0, self.ph), (0, self.pw)))
        t = self.tile
        return reduce(a.reshape(a.shape[0] // t, t, a.shape[1] // t, t), axis=(1, 3))

    def window(self, speed: np.ndarray, steps: int) -> None:
        """One drift window of `steps` steps; speed (N,): each particle's drift speed (drift_speed)."""
        sp = speed.reshape(self.H, self.W)
        still = (self._tiles(np.where(self.live, sp, 0.0), np.max) < SLEEP_SPEED) & (self.count > 0)
        if self.total > 0:
            self.sleepy += steps * self.count[still & self.prev].sum() / self.total
        self.prev = still

    def potential(self, steps: int) -> float:
        return self.sleepy / steps if steps > 0 else 0.0


def stiffness_bound(model: Model, sa: SeamArrays) -> np.ndarray:
    """Gershgorin row sums of the stiffness matrix per particle (N/m), flat (H*W,)."""
    H, W = model.H, model.W
    lam = np.zeros((H, W))
    for k, di, dj in ((model.kx, 0, 1), (model.ky, 1, 0), (model.kd1, 1, 1), (model.kd2, 1, -1)):
        lam += 2 * k
        tgt = np.zeros((H, W))  # the link's other end
        tgt[di:, max(dj, 0):W + min(dj, 0)] = k[:H - di, max(-dj, 0):W - max(dj, 0)]
        lam += 2 * tgt
    for kb, di, dj in ((model.kbx, 0, 1), (model.kby, 1, 0)):
        # node j gets |a| row sums: centre 2*4, each neighbour 1*4
        lam += 8 * kb
        lam[di:, dj:] += 4 * kb[:H - di, :W - dj]
        lam[:H - di, :W - dj] += 4 * kb[di:, dj:]
    lam = lam.reshape(-1)
    idx, w = model.emb.idx, model.emb.w
    absw = np.abs(w).sum(axis=1)
    for a, b, k in ((sa.pair_a, sa.pair_b, sa.k_pair), (sa.chain_a, sa.chain_b, sa.k_chain)):
        for e, other in ((a, b), (b, a)):
            rows = idx[e]
            contrib = k[:, None] * np.abs(w[e]) * (absw[e] + absw[other])[:, None]
            np.add.at(lam, rows[rows >= 0], contrib[rows >= 0])
    return lam


def inertia(model: Model, sa: SeamArrays, opt: SimOptions) -> tuple[np.ndarray, np.ndarray, float]:
    """Inertial inverse masses, the weight/damping factor m / M and the step h.

    Selective mass scaling (why: only the run's end state, a static equilibrium, is reported, and
    it does not depend on inertia): a few particles (light outline corners, seam ties) are much
    stiffer per unit mass than the rest and would set the step alone. Their inertial mass M is
    raised to lambda_i / omega_t^2, omega_t^2 the `mass_scaling` quantile of lambda_i / m_i over
    the live particles, so that no particle needs a smaller step than that quantile; weight
    (m g), damping (c m v) and air drag keep the true mass. mass_scaling = 0 (or a user step
    opt.dt) keeps the paper's M = m everywhere. The metric `mass_scaled` counts the particles.
    """
    N = model.H * model.W
    inv_mass = model.inv_mass.reshape(N).copy()
    gscale = np.ones(N)
    if opt.dt:
        return inv_mass, gscale, float(opt.dt)
    lam = stiffness_bound(model, sa)
    m = model.mass.reshape(-1)
    live = m > 0
    omega2 = lam[live] / m[live]
    q = opt.mass_scaling
    target = float(np.quantile(omega2, q)) if 0.0 < q < 1.0 else float(omega2.max())
    free = live & (inv_mass > 0)
    big = free & (lam > target * m)
    M = lam[big] / target
    inv_mass[big] = 1.0 / M
    gscale[big] = m[big] / M
    return inv_mass, gscale, float(opt.safety * 2.0 / math.sqrt(target))


def auto_dt(model: Model, sa: SeamArrays, safety: float) -> float:
    lam = stiffness_bound(model, sa)
    m = model.mass.reshape(-1)
    live = m > 0
    omega2 = (lam[live] / m[live]).max()
    return float(safety * 2.0 / math.sqrt(omega2))


@njit(cache=True, nogil=True)
def run_chunk(n, x, v, f, x3, f3, inv_mass, gscale, rest, kx, ky, kd1, kd2, kbx, kby, drag_area, normals, normals3,
              emb_idx, emb_w, xe, pair_a, pair_b, k_pair, cap, weld_tol, welded,
              chain_a, chain_b, chain_rest, k_chain, lam_pair, lam_chain, lam_cap, chain_cap, chain_floor, beta, gy, damping, h, XS, FB, spans, bending, chains_on, proj_iters,
              self_on, sc_args, has_body, sdf, origin, inv_h, skin, mu_s, mu_k, contact, x_ref, clear, lipschitz,
              speed2):
    """n leapfrog steps; returns (max speed, max seam gap, mean seam gap, finite)."""
    vmax = 0.0
    gmax = 0.0
    gmean = 0.0
    drag_on = drag_area.shape[0] > 0 and drag_area.max() > 0.0
    for step in range(n):
        kernels.grid_forces_soa(x3, rest, kx, ky, kd1, kd2, kbx, kby, f3, XS, FB, spans[0], spans[1], bending)
        if drag_on and step % NORMAL_EVERY == 0:
            kernels.grid_normals(XS, normals3)
        if pair_a.shape[0] > 0:
            gmax, gmean, es = kernels.seam_forces(x, emb_idx, emb_w, xe, pair_a, pair_b, k_pair, cap, weld_tol,
                                                  welded, chain_a, chain_b, chain_rest, k_chain, f,
                                                  lam_pair, lam_chain, chain_floor, lam_cap, chain_cap, beta,
                                                  chains_on, SEAM_DEADBAND)
        vmax = kernels.leapfrog(x, v, f, inv_mass, 0.0, gy, 0.0, damping, h, speed2, normals, drag_area, gscale)
        if proj_iters > 0 and pair_a.shape[0] > 0:
            kernels.project_seams(x, v, inv_mass, emb_idx, emb_w, pair_a, pair_b, welded, chain_a, chain_b,
                                  chain_rest, chains_on, h, proj_iters, PROJECTION_RELAX,
                                  WELD_CLOSE_SPEED * h / proj_iters)
        if self_on:
            self_contact(x, v, h, *sc_args)
        if has_body:
            kernels_collide(x, v, inv_mass, sdf, origin, inv_h, skin, mu_s, mu_k, h, contact, x_ref, clear,
                            lipschitz, NEAR_LIMIT)
        if not (vmax < 1e30):
            return vmax, gmax, gmean, False
    # the speed that counts is after the contact response (a particle pressed onto the body gains
    # h * F/m in leapfrog and loses it again in the collision)
    return kernels.max_speed(v, inv_mass), gmax, gmean, kernels.all_finite(x, v)


from .body import NEAR_LIMIT, collide_body_serial as kernels_collide  # noqa: E402
from .selfcontact import SelfContact, self_contact  # noqa: E402


def grid_energy_of(model: Model, x: np.ndarray) -> float:
    """Elastic energy of the grid (links + bending) at positions x (N, 3)."""
    return float(kernels.grid_energy(x.reshape(model.H, model.W, 3), model.rest, model.kx, model.ky,
                                     model.kd1, model.kd2, model.kbx, model.kby))


def simulate(model: Model, body=None, opt: Optional[SimOptions] = None,
             progress: Optional[Callable[[Progress], None]] = None,
             should_stop: Optional[Callable[[], bool]] = None,
             progress_every_s: float = 1 / 30) -> SimResult:
    """Run SEW then DRAPE on the model (free space when body is None)."""
    opt = opt or SimOptions()
    threads = opt.threads or (numba.config.NUMBA_NUM_THREADS if model.n_particles >= PARALLEL_MIN_PARTICLES else 1)
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    sa = seam_arrays(model, opt)
    N = model.H * model.W
    inv_mass, gscale, h = inertia(model, sa, opt)
    x = np.ascontiguousarray(model.x0.reshape(N, 3).copy())
    v = np.zeros((N, 3))
    f = np.zeros((N, 3))
    x3, f3 = x.reshape(model.H, model.W, 3), f.reshape(model.H, model.W, 3)
    xe = np.zeros((len(model.pts.uv), 3))
    welded = np.zeros(len(sa.pair_a), np.uint8)
    chain_rest = sa.chain_r0.copy()
    lam_pair = np.zeros((len(sa.pair_a), 3))  # seam multipliers (kernels.seam_forces)
    lam_chain = np.zeros(len(sa.chain_a))
    lam_cap = opt.weld_load_factor * sa.cap_max
    chain_cap = opt.weld_load_factor * sa.chain_cap
    # > 0: tension only (a thread); <= 0: the chain spring also resists compression, its multiplier
    # pushing with at most -chain_floor (0: the spring alone)
    chain_floor = np.full_like(chain_cap, 1.0) if not opt.seam_line_compression else -opt.seam_line_push * chain_cap
    cap = np.zeros_like(sa.cap)
    XS = np.zeros((4, model.H + 2, model.W + 2))
    spans = model.grid_runs()  # grid_forces_soa skips the atlas's dead nodes
    FB = np.zeros((18, model.H + 2, model.W + 2))
    normals = np.zeros((N, 3))
    normals3 = normals.reshape(model.H, model.W, 3)
    speed2 = np.zeros(N)
    contact = np.zeros(N, np.uint8)
    drag = 0.5 * kernels.RHO_AIR * kernels.CD_PLATE if opt.air_drag else 0.0
    drag_area = (drag * model.area).reshape(N)
    if body is not None:
        sdf, origin, inv_h = body.sdf, np.asarray(body.origin, np.float64), 1.0 / body.spacing
        lipschitz = body.lipschitz
    else:
        sdf, origin, inv_h, lipschitz = np.ones((2, 2, 2), np.float32), np.zeros(3), 1.0, 2.0
    free = inv_mass > 0
    cloth_mass = float(model.mass.sum())
    guard_events: list[str] = []  # the stability guard's verdicts (engine.guard), one line each
    start_warnings = push_out_start(model, body, x, free, opt.skin) if body is not None else []
    x_ref = np.zeros((N, 3))  # collision clearance cache (engine.body.collide_body_serial)
    clear = np.full(N, -1.0)
    fabric_mu = float(np.median(model.friction[model.mass > 0])) if opt.friction is None else opt.friction
    passes = ["stretch", "shear"]
    has_bending = bool((model.kbx > 0).any() or (model.kby > 0).any())
    if has_bending:
        passes.append("bending")
    if drag > 0:
        passes.append("air_drag")
    passes.append("damping")
    if body is not None or opt.free_space_gravity or opt.sew_gravity > 0:
        passes.append("gravity")
    if len(sa.pair_a):
        passes.append("seams")
    sc = SelfContact(model, enabled=opt.self_collision)
    sc.inv_mass[:] = inv_mass
    sc_args = sc.args()
    self_on = len(sc.live) > 0
    if self_on:
        passes.append("self_collision")
    if body is not None:
        passes.append("body_collision")
    has_seams = len(sa.pair_a) > 0
    stage = "sew" if has_seams else "drape"
    t_stage = 0.0
    t_sew = 0.0
    sew_watch = SewProgress(opt.sew_stall_time, opt.sew_stall_open, opt.ramp_time) if opt.sew_stall_time else None
    sew_end, sew_time = ("", 0.0) if has_seams else ("no seams", 0.0)
    t = 0.0
    steps = 0
    backoffs = 0
    calm = 0.0
    win_x: Optional[np.ndarray] = None  # positions at the start of the current equilibrium window
    win_t = 0.0
    win_steps = 0
    sleep = SleepMeter(model.H, model.W, free)
    converged = False
    stop_reason = ""
    t_wall0 = time.perf_counter()
    last_report = -1.0
    hist: dict[str, list[float]] = {"t": [], "gap_max": [], "vmax": [], "energy": []}
    good = (x.copy(), v.copy(), welded.copy(), t, t_stage, stage, steps, lam_pair.copy(), lam_chain.copy())
    vmax = gmax = gmean = 0.0
    while True:
        if should_stop is not None and should_stop():
            raise Cancelled("cancelled")
        if opt.wall_cap_s is not None and time.perf_counter() - t_wall0 > opt.wall_cap_s:
            raise SimulationError(f"wall-time cap of {opt.wall_cap_s:g} s reached at t = {t:.3f} s "
                                  f"({stage} stage, seam gap {gmax * 1e3:.2f} mm)")
        ramp = min(1.0, t_stage / opt.ramp_time) if stage == "sew" else 1.0
        # the pull starts gentle (speed cap, ramped in) and doubles every cap_doubling_time while
        # seams stay open (easing: the long side must be compressed), up to the strain cap
        grow = 2.0 ** (t_stage / opt.cap_doubling_time) if stage == "sew" else 2.0 ** (t_sew / opt.cap_doubling_time)
        cap[:] = np.minimum(sa.cap * ramp * grow, sa.cap_max)
        chain_rest[:] = sa.chain_r0 + (sa.chain_r1 - sa.chain_r0) * ramp
        sewing = stage == "sew"
        g_drape = 1.0 if (body is not None or opt.free_space_gravity) else 0.0
        gy = -opt.gravity * (opt.sew_gravity if sewing else g_drape)
        damping = opt.sew_damping if sewing else opt.drape_damping
        # friction only once the garment is closed: an open seam whose sides lie on the body would
        # otherwise be held open by the friction of the fabric pressed around it (the trousers' waist)
        mu = opt.sew_friction if (sewing or not welded.all()) else fabric_mu
        n = opt.chunk
        vmax, gmax, gmean, finite = run_chunk(
            n, x, v, f, x3, f3, inv_mass, gscale, model.rest, model.kx, model.ky, model.kd1, model.kd2,
            model.kbx, model.kby, drag_area, normals, normals3, model.emb.idx, model.emb.w, xe, sa.pair_a,
            sa.pair_b, sa.k_pair, cap, opt.weld_tol, welded, sa.chain_a, sa.chain_b, chain_rest, sa.k_chain,
            lam_pair, lam_chain, lam_cap, chain_cap, chain_floor, min(0.01, opt.seam_integral_rate * h), gy, damping, h, XS, FB, spans, has_bending, ramp >= 1.0, opt.projection_iters, self_on, sc_args,
            body is not None, sdf, origin, inv_h, opt.skin, 1.2 * mu, mu, contact, x_ref, clear, lipschitz, speed2)
        verdict = None
        if not finite or vmax > opt.max_speed:
            verdict = judge_chunk(good[0], x, v, contact, free, n * h, finite, opt.max_speed,
                                  grid_energy_of(model, good[0]), grid_energy_of(model, x) if finite else math.inf,
                                  cloth_mass)
            if len(guard_events) < GUARD_EVENTS_KEPT:
                guard_events.append(f"t = {t:.4f} s: {verdict.detail}")
        if verdict is not None and verdict.blowup:
            backoffs += 1
            if backoffs > opt.max_backoffs:
                raise SimulationError(f"unstable ({verdict.detail}) at t = {t:.4f} s after {opt.max_backoffs} "
                                      f"back-offs (h = {h:.3g} s)")
            x[:], v[:], welded[:] = good[0], good[1], good[2]
            t, t_stage, stage, steps = good[3], good[4], good[5], good[6]
            lam_pair[:], lam_chain[:] = good[7], good[8]
            win_x, calm = None, 0.0
            sleep.prev[:] = False
            h *= 0.5
            continue
        steps += n
        t += n * h
        t_stage += n * h
        good = (x.copy(), v.copy(), welded.copy(), t, t_stage, stage, steps, lam_pair.copy(), lam_chain.copy())
        if sewing:
            stalled = sew_watch is not None and sew_watch.stalled(t_stage, gmax, int((welded == 0).sum()), len(welded))
            done = welded.all() and t_stage >= opt.ramp_time
            if done or stalled or t_stage >= opt.sew_time_max:
                sew_end = "all welded" if done else ("stalled" if stalled else "time cap")
                sew_time = t_stage
                # a stalled sew drapes with the caps it would have reached at sew_time_max
                stage, t_sew, t_stage, calm = "drape", (opt.sew_time_max if stalled else t_stage), 0.0, 0.0
                win_x, win_t, win_steps = x.copy(), t, steps
        else:
            if win_x is None:
                win_x, win_t, win_steps = x.copy(), t, steps
            if t - win_t >= opt.eq_window * (1 - 1e-9):
                speed = drift_speed(x, win_x, t - win_t)
                sq, smax = _drift_speeds(speed, free, opt.eq_quantile)
                still = sq < opt.eq_speed and smax < opt.eq_speed_max
                calm = calm + (t - win_t) if still else 0.0
                sleep.window(speed, steps - win_steps)
                win_x, win_t, win_steps = x.copy(), t, steps
            if calm >= opt.eq_time and t_stage >= opt.drape_time_min:
                converged = bool(welded.all()) or not has_seams
                stop_reason = "equilibrium" if converged else "equilibrium with open seams"
                break
            if t_stage >= opt.drape_time_max:
                stop_reason = "time cap"
                break
        wall = time.perf_counter() - t_wall0
        if steps % (opt.chunk * 8) == 0:
            hist["t"].append(t)
            hist["gap_max"].append(gmax)
            hist["vmax"].append(vmax)
            hist["energy"].append(grid_energy_of(model, x))
        if progress is not None and wall - last_report >= progress_every_s:
            last_report = wall
            frac = (min(t_stage / opt.sew_time_max, 1.0) * 0.3 if sewing else
                    0.3 + 0.7 * min(t_stage / opt.drape_time_max, 1.0))
            progress(Progress(stage=stage, t=t, steps=steps, steps_per_s=steps / max(wall, 1e-9),
                              seam_gap_max_mm=gmax * 1e3, max_speed=vmax, fraction=frac, x=x))
    kernels.embedded_positions(x, model.emb.idx, model.emb.w, xe)
    m = model.mass.reshape(-1)
    ke = float(0.5 * (m[:, None] * v * v).sum())
    return SimResult(x=x, v=v, xe=xe, welded=welded, steps=steps, dt=h, sim_time=t,
                     wall_s=time.perf_counter() - t_wall0, converged=converged, stop_reason=stop_reason,
                     backoffs=backoffs, seam_gap_max=gmax, seam_gap_mean=gmean,
                     energy_elastic=grid_energy_of(model, x),
                     energy_kinetic=ke, passes=passes, lam_pair=lam_pair,
                     mass_scaled=int((gscale < 1.0).sum()), sleep_potential=sleep.potential(steps),
                     sew_end=sew_end, sew_time=sew_time, warnings=start_warnings, guard_events=guard_events,
                     history=hist)


_WARM = {"done": False}

WARM_PATTERN = {
    "units": "cm", "cell_size": 2.0,
    "pieces": [{"name": "a", "outline": [[0, 0], [6, 0], [6, 6], [0, 6]]},
               {"name": "b", "outline": [[0, 0], [6, 0], [6, 6], [0, 6]],
                "placement": {"translation": [0, 0, 2]}}],
    "seams": [{"a": {"piece": "a", "from": 0, "to": 1, "dir": "+"},
               "b": {"piece": "b", "from": 0, "to": 1, "dir": "+"}}],
}


def warm_up() -> float:
    """Compile (or load from numba's cache) every step kernel on a tiny scene; returns seconds.

    Called once per process before the first run so the run's wall time excludes compilation
    and the metrics can report it separately (compile_s).
    """
    if _WARM["done"]:
        return 0.0
    from .body import Body
    from .model import build_model
    from .pattern import load_pattern
    t0 = time.perf_counter()
    model = build_model(load_pattern(WARM_PATTERN))
    tiny = Body(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int32), content_hash="", name="warm-up",
                sdf=np.ones((4, 4, 4), np.float32), origin=np.full(3, -10.0), spacing=1.0)
    simulate(model, tiny, SimOptions(sew_time_max=1e-4, drape_time_max=1e-4, drape_time_min=0.0, chunk=2))
    _WARM["done"] = True
    return time.perf_counter() - t0
