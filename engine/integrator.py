"""The integrator of a run: everything the steps need that stays fixed for the run, built once,
and `step(state, n, control)` (Warp's integrator.simulate(model, state_in, state_out, dt), MuJoCo's
mj_step(model, data)).

Built once per run: the seam springs (seam_arrays, fitted to the step: _fit_seam_stiffness), the
inertia and the step h (inertia: Gershgorin bound, selective mass scaling), air drag per particle,
the body's distance field and its clearance cache, the self-contact lists, scratch buffers. Per
chunk of steps the staging loop (engine.simulate) passes a Control: the seam ramp and cap growth,
gravity, damping, friction. The steps run in engine.step.run_steps.

Step size: h = safety * 2 / sqrt(lambda_max(M^-1 K)), lambda_max by Lanczos on the stiffness at
the start (engine.stepbound: grid links, bending stencil, seam springs through the embedding
weights); the Gershgorin row sums per particle (about 2x lambda_max on the lattice) set the
selective mass scaling, and bound lambda_max from above (SimOptions.step_bound "gershgorin": the
step from them alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numba
import numpy as np

from . import kernels
from .bandcontact import band_group
from .model import Model
from .options import SimOptions
from .route import fabric_probes, fabric_sides, pair_neighbours, seam_partners, seam_tangents, update_routes
from .seamhinge import empty_group, stencil
from .selfcontact import SelfContact
from .state import State
from .step import buffers, control, grid_group, run_steps
from .stepbound import Stiffness, max_eigenvalue
from .threads import ThreadPicker
from .tophold import TopHold
from .untangle import Untangle, band_faces, cell_faces, vertex_terms
from .weld import closed_seams

# The Lanczos step is safety x NONLINEAR_MARGIN x 2 / omega_max: leapfrog's linear limit h omega < 2
# is not the limit of a stretched cloth. Undamped, a cotton sheet stretched 3 % with a 1 mm ripple
# (bench section 3's energy-drift scene) stayed bounded for 40,000 steps at 0.8 x 2 / omega_max, its
# energy crept up at 0.85 and blew up at 0.9 (the row-sum step was ~0.64 x)
NONLINEAR_MARGIN = 0.85
LEARN_DAMPING_RATIO = 1.0  # the seam multipliers learn at most this x the damping rate (learn_rate)
# an open pair nearer than this many cells may pull as hard as a welded pair holds (Integrator.step)
NEAR_CELLS = 1.0


def learn_rate(rate: float, damping: float) -> float:
    """The seam multipliers' learning rate (1/s) under mass-proportional damping `damping` (1/s).

    Why capped: learning lam' = r k d is integral feedback on the seam springs. On a mode of
    frequency w whose stiffness is a share phi of seam springs, lam lags d by 90 degrees and acts
    as a negative damping r phi M (per unit velocity), against the damping c m: the mode grows
    once r phi > c (Routh-Hurwitz for M s^3 + c M s^2 + K s + r phi K = 0). A light corner tied to
    a welded seam (phi ~ 0.9) rang from 8 to 53 m/s in 1.2 s of drape (c = 8/s, r = 10/s:
    GarmentCode's s002 cuff) and no halving of the step could help. r <= LEARN_DAMPING_RATIO * c
    (1: r <= c) keeps every mode with phi < 1 damped (0.9 x c cost the T-shirt its 1 % length margin:
    1.005 %; at 1 x c 0.976 %, 11,328 steps). Applied while draping (engine.simulate.Stages), the long
    stage where such a ring builds up; while sewing (short, the welds' loads changing fast) capping it
    slowed the welds' hold: GarmentCode's s004 went from 73,920 steps and 0 self-crossings to 168,768
    and 54 (cap in the drape only: 76,480 and 0)."""
    return min(rate, LEARN_DAMPING_RATIO * damping)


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
    near: np.ndarray  # m per pair: nearer than this, its cap may grow to what a welded pair holds
    chain_sel: Optional[np.ndarray] = None  # the chains' indices in Model.seam_chains if not all of them
    hinges: Optional[tuple] = None  # the step's hinge group (engine.seamhinge; SimOptions.seam_bending), None: off


def pull_width(Rs: float, n: int, cell: float) -> float:
    """The width of fabric one bonding pair of a seam pulls on (m), for the strain caps of its pull
    and its chains: its share R_s of the seam, and at least its share of one cell (the smaller of the
    two pieces' cells), max(l_s, b) / (N_s - 1). Why: a seam shorter than a cell is tied to a
    cell's worth of edge particles, not to a strip l_s wide. With R_s alone GarmentCode's 0.75 mm
    side-seam stub beside a dart (s002, s005, s014, s017, s027) capped its pull at 0.30 N, 13 x
    below its neighbours': it closed only into a 0.2 mm linear range, never welded within its
    0.76 mm gap, and the run ended with open seams. The same as R_s for every seam whose finished
    length l_s is at least a cell (R_s (N_s - 1) = l_s)."""
    return max(Rs, cell / max(n - 1, 1))


def seam_arrays(model: Model, opt: SimOptions) -> SeamArrays:
    """The seam springs of a run: stiffness, pull caps and the chains' rest lengths per pair and per
    chain link (Model.seam_chains, less the equal seams' threads without opt.seam_thread)."""
    pts = model.pts
    S = len(model.seam_names)
    kmax = np.array([max(p.lattice.kx, p.lattice.ky) for p in model.pieces])
    emin = np.array([min(p.lattice.tensile()) for p in model.pieces])
    pmass = np.array([p.mass for p in model.pieces])
    cell = np.array([p.grid.cell for p in model.pieces])
    k_seam = np.zeros(S)
    cap_seam = np.zeros(S)
    capmax_seam = np.zeros(S)
    near_seam = np.array([min(cell[a], cell[b]) for a, b in model.seam_pieces]).reshape(-1)
    for s, (a, b) in enumerate(model.seam_pieces):
        k_seam[s] = opt.weld_factor * max(kmax[a], kmax[b])
        n = pts.seam_n[s]
        cap_speed = opt.sew_damping * opt.close_speed * min(pmass[a], pmass[b]) / n
        width = pull_width(float(pts.seam_Rs[s]), int(n), min(cell[a], cell[b]))
        cap_strain = opt.seam_strain_cap * min(emin[a], emin[b]) * width
        cap_seam[s] = min(cap_speed, cap_strain)
        capmax_seam[s] = cap_strain
    ch = model.seam_chains
    sel = np.nonzero(np.ones(len(ch.a), bool) if opt.seam_thread else ~ch.thread)[0]
    cs, side = ch.seam[sel], ch.side[sel]
    ratio = pts.seam_R.max(axis=1) / pts.seam_Rs if S else np.zeros(0)
    # eased seam: both sides' consecutive bonding particles are pulled to R_s; the stiffness grows
    # with the ease so that compressing the long side leaves a similar small length error.
    # Equal seam: one side's chain is the stitch thread (the welded pairs carry it to the other)
    kfac = np.where(ratio > 1.0 + 1e-9, np.maximum(1.0, opt.chain_factor * (ratio - 1.0) / 0.05), 1.0)
    piece = np.asarray(model.seam_pieces, np.int64).reshape(-1, 2)[cs, side]
    sa = SeamArrays(pair_a=pts.pair_a.astype(np.int64), pair_b=pts.pair_b.astype(np.int64),
                    k_pair=k_seam[pts.pair_seam], cap=cap_seam[pts.pair_seam], cap_max=capmax_seam[pts.pair_seam],
                    near=NEAR_CELLS * near_seam[pts.pair_seam],
                    chain_a=ch.a[sel].copy(), chain_b=ch.b[sel].copy(),
                    chain_r0=pts.seam_R[cs, side].astype(np.float64), chain_r1=pts.seam_Rs[cs].astype(np.float64),
                    k_chain=kfac[cs] * np.maximum(kmax[piece], 1e-9) if len(sel) else np.zeros(0),
                    chain_cap=capmax_seam[cs], chain_sel=sel if len(sel) < len(ch.a) else None,
                    hinges=model.seam_hinges.scaled(opt.seam_bending, opt.seam_bending_open, opt.seam_bending_rest,
                                                    len(pts.pair_a)) if opt.seam_bending > 0 else None)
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
                         for f in SeamArrays.__dataclass_fields__ if f not in ("chain_sel", "hinges")))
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
    if sa.hinges is not None and len(sa.hinges[0]):  # each hinge's row sums k |c_t| sum_s |c_s|
        r, c, wv, k = stencil(sa.hinges, idx, w, sa.pair_a, sa.pair_b)
        absrow = np.bincount(r, np.abs(wv), len(k))
        np.add.at(lam, c, k[r] * np.abs(wv) * absrow[r])
    return lam


def inertia(model: Model, sa: SeamArrays, opt: SimOptions,
            pinned: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Inertial inverse masses, the weight/damping factor m / M and the step h.

    Selective mass scaling (why: only the run's end state, a static equilibrium, is reported, and
    it does not depend on inertia): a few particles (light outline corners, seam ties) are much
    stiffer per unit mass than the rest and would set the step alone. Their inertial mass M is
    raised to lambda_i / omega_t^2, omega_t^2 the `mass_scaling` quantile of lambda_i / m_i over
    the live particles, so that no particle needs a smaller step than that quantile; weight
    (m g), damping (c m v) and air drag keep the true mass. mass_scaling = 0 (or a user step
    opt.dt) keeps the paper's M = m everywhere. The metric `mass_scaled` counts the particles.
    pinned (H, W) or (N,) bool: particles held where they are for this run (inverse mass 0).
    """
    N = model.H * model.W
    inv_mass = model.inv_mass.reshape(N).copy()
    if pinned is not None:
        inv_mass[np.asarray(pinned, bool).reshape(N)] = 0.0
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
    if opt.step_bound == "lanczos":  # the largest eigenvalue itself (never above the row-sum bound;
        # 0 when nothing is free to move: the row-sum step then stands)
        lam_max = max_eigenvalue(Stiffness(model, model.x0, sa), inv_mass) / NONLINEAR_MARGIN ** 2
        target = min(target, lam_max) if lam_max > 0 else target
    return inv_mass, gscale, float(opt.safety * 2.0 / math.sqrt(target))


def auto_dt(model: Model, sa: SeamArrays, safety: float, bound: str = "lanczos") -> float:
    """safety x the stability bound 2 / sqrt(lambda_max(M^-1 K)) with the true masses (no mass
    scaling): lambda_max by Lanczos at x0, or Gershgorin's row sums."""
    lam = stiffness_bound(model, sa)
    m = model.mass.reshape(-1)
    live = m > 0
    omega2 = (lam[live] / m[live]).max()
    if bound == "lanczos":
        lam_max = max_eigenvalue(Stiffness(model, model.x0, sa), model.inv_mass.reshape(-1)) / NONLINEAR_MARGIN ** 2
        omega2 = min(omega2, lam_max) if lam_max > 0 else omega2
    return float(safety * 2.0 / math.sqrt(omega2))


HELD_SPEED = 0.25  # an open pair closing slower than this x close_speed is held (HeldGrowth)


class HeldGrowth:
    """Per open pair, an extra growth factor of its pull cap while sewing: it doubles every
    held_doubling_time while the pair closes slower than HELD_SPEED x close_speed (measured from
    chunk to chunk). Why: the common schedule (the cap doubles every cap_doubling_time from the
    speed cap) brings a pull to its strain cap only after 1.1-1.5 s of sewing on GarmentCode's
    designs (log2(strain cap / speed cap) ~ 11-15 doublings), and a pair pressed on the body or held
    by its fabric waits that long whatever it needs; on 15-33k particles 1.2 s of sewing is a
    minute of CPU (s000, s001, s032, s036, the jumpsuit were still sewing at the 60 s cap). A pair
    still closing at close_speed keeps the common schedule: the speed cap is what keeps a far piece
    from slamming into the body. So does a pair routed round the body (engine.route): with theirs
    grown so, GarmentCode's s000 reached its cuffs' strain caps at 0.6 s instead of 1.3 s, 70 mm
    open on the forearm, and blew up at 0.66 s (as s006's routed cuff pulls did at their cap)."""

    def __init__(self, n_pairs: int, doubling: float, close_speed: float):
        self.doubling, self.speed = doubling, HELD_SPEED * close_speed
        self.factor = np.ones(n_pairs)
        self.gap: Optional[np.ndarray] = None
        self.t = 0.0

    def update(self, gap: np.ndarray, t: float, open_: np.ndarray, below: np.ndarray) -> np.ndarray:
        """The factors for the next chunk, from the pairs' gaps (P,) at time t; open_ (P,) bool the
        pairs that may grow (not welded, not routed), below (P,) bool those whose cap is still below
        its limit."""
        if self.gap is not None and t > self.t:
            dt = t - self.t
            held = open_ & below & ((self.gap - gap) < self.speed * dt)
            self.factor[held] *= 2.0 ** (dt / self.doubling)
        self.gap, self.t = gap, t
        return self.factor


@dataclass
class Control:
    """What the staging loop (engine.simulate) sets for the next chunk of steps."""

    ramp: float  # 0..1: the seam pull ramps in (and the chains' rest goes from R^p to R_s)
    grow: float  # the seam pull cap's growth factor (it doubles while seams stay open)
    gravity: float  # m/s^2, the y component (negative: down)
    damping: float  # 1/s, mass-proportional (C = c m)
    friction: float  # Coulomb coefficient against the body (kinetic; static 1.2 x)
    learn: bool = True  # the welded pairs' multipliers learn (off: they keep what they have learnt; chains
    # always learn)
    kinetic: bool = False  # kinetic damping: velocities zeroed at each peak of the kinetic energy
    damped_learning: bool = False  # the multipliers' learning rate is capped by the damping (learn_rate)
    pair_deadband: float = 0.0  # m: the pairs' multipliers learn only above this gap (0: SEAM_DEADBAND alone)
    learn_damping: Optional[float] = None  # 1/s: the damping that caps the learning rate (None: `damping`)
    held: bool = False  # sewing past the ramp: held pairs' caps grow besides (SimOptions.held_doubling_time)
    skin: Optional[float] = None  # m: the body contact's offset for this chunk (None: SimOptions.skin; engine.skinramp)
    push: bool = True  # the seam lines may push (SimOptions.seam_line_push); False: their bound is 0 (sewing)
    top_hold: bool = False  # the top edge's vertical hold acts (SimOptions.sew_top_hold, engine.tophold: sewing)


@dataclass
class StepStats:
    max_speed: float  # m/s, after the last step
    gap_max: float  # m, the widest bonding pair (before the last step's update)
    gap_mean: float
    finite: bool


class Integrator:
    """The fixed part of a run (module docstring), and step(state, n, control).

    pinned (H, W) or (N,) bool: particles held fixed in this run (a clamp in a test). The Model
    is only read. Threads: SimOptions.threads if > 0; 0 = 1 or the caller's numba thread count
    (numba.get_num_threads() when the Integrator is built: NUMBA_NUM_THREADS, or less where a
    service runs several jobs at once), whichever its own chunks measure faster (engine.threads).
    Each chunk sets the count for the calling thread and restores the caller's afterwards.
    """

    def __init__(self, model: Model, body, opt: SimOptions, pinned: Optional[np.ndarray] = None):
        self.model, self.body, self.opt = model, body, opt
        N = model.H * model.W
        self.seams = sa = seam_arrays(model, opt)
        self.inv_mass, self.gscale, self.h = inertia(model, sa, opt, pinned)
        self.free = self.inv_mass > 0
        self.threads = ThreadPicker(opt.threads, numba.get_num_threads())
        drag = 0.5 * kernels.RHO_AIR * kernels.CD_PLATE if opt.air_drag else 0.0
        self.grid = grid_group(model.rest, model.kx, model.ky, model.kd1, model.kd2, model.kbx, model.kby,
                               model.spans)
        self.parts = (self.inv_mass, self.gscale, (drag * model.area).reshape(N))
        self.bufs = buffers(model.H, model.W, len(model.pts.uv))
        self.cap = np.zeros_like(sa.cap)
        self.cap_lim = sa.cap_max  # what the caps may grow to in the last chunk (_cap_limit)
        self.held = (HeldGrowth(len(sa.pair_a), opt.held_doubling_time, opt.close_speed)
                     if opt.held_doubling_time is not None else None)
        self.chain_rest = sa.chain_r0.copy()
        # waypoints of the pulls routed around the body (engine.route), set before every chunk
        self.route = np.zeros((len(sa.pair_a), 3))
        self.routed = np.zeros(len(sa.pair_a), np.uint8)
        # each pair's neighbours along its seam: routes go round square to the seam (opt.route_square)
        self.nbrs = (pair_neighbours(model.pts.pair_seam, model.pts.order[model.pts.pair_a])
                     if body is not None and len(sa.pair_a) and opt.route_square else None)
        # each routed pair's last way round (opt.route_keep; engine.route: Kept)
        self.way = np.zeros((len(sa.pair_a), 3)) if body is not None and opt.route_keep else None
        # the strip between touching thighs, where routes take their shortest way (opt.route_cleft; on first use)
        self._cleft: object = False
        # which side of the body each routed seam closes on (engine.route: fabric_sides)
        self.sides = None
        if body is not None and len(sa.pair_a) and opt.route_side:
            self.sides = (fabric_probes(model), model.pts.pair_seam, seam_partners(model),
                          np.array([a == b for a, b in model.seam_pieces]))
        chain_cap = opt.weld_load_factor * sa.chain_cap
        # > 0: tension only (a thread); <= 0: the chain spring also resists compression, its multiplier
        # pushing with at most -chain_floor (0: the spring alone)
        chain_floor = np.full_like(chain_cap, 1.0) if not opt.seam_line_compression else -opt.seam_line_push * chain_cap
        # the pairs' multiplier caps (engine.windup lowers a wound-up pair's in place)
        self.lam_cap = opt.weld_load_factor * np.asarray(sa.cap_max, np.float64)
        # the seam lines' push bound (-chain_floor) per chain, held at 0 in a chunk whose Control says
        # push=False (engine.simulate: while sewing); None: no seam line pushes
        self.push_floor = chain_floor.copy() if opt.seam_line_compression and opt.seam_line_push > 0 else None
        self.chain_floor = chain_floor
        self.seam_group = (model.emb.idx, model.emb.w, sa.pair_a, sa.pair_b, sa.k_pair, self.cap,
                           self.lam_cap, sa.chain_a, sa.chain_b, self.chain_rest, sa.k_chain,
                           chain_cap, chain_floor, self.route, self.routed,
                           float(opt.seam_line_push_slack),
                           sa.hinges if sa.hinges is not None else empty_group()) if len(sa.pair_a) else None
        self._lam_chain = np.zeros(len(sa.chain_a))  # the used chains' multipliers (sa.chain_sel)
        if body is not None:  # + the collision clearance cache (engine.body.collide_body_serial)
            self._body = (body.sdf, np.asarray(body.origin, np.float64), 1.0 / body.spacing, float(opt.skin),
                          float(body.lipschitz), np.zeros(N, np.uint8), np.zeros((N, 3)), np.full(N, -1.0),
                          np.full((N, 4) if opt.contact_plane > 0 else (0, 4), -1.0))
            self._live = np.flatnonzero(model.inv_mass.ravel() > 0)  # the nodes body contact walks
            # the outline points that collide too (engine.outline_contact)
            on = opt.outline_contact and len(model.emb.idx) > 0
            self._outline = (np.ascontiguousarray(model.emb.idx if on else np.zeros((0, 1), np.int64)),
                             np.ascontiguousarray(model.emb.w if on else np.zeros((0, 1))))
        # the top edge's vertical hold while sewing (opt.sew_top_hold, engine.tophold; none held: off)
        self.top_hold = TopHold(model, body, float(opt.skin), opt.sew_top_hold, opt.sew_top_hold_depth, self.free) \
            if body is not None else None
        self.self_contact = SelfContact(model, enabled=opt.self_collision, inv_mass=self.inv_mass,
                                        band=opt.self_contact_band,
                                        fold_gap=opt.fold_guard)
        self.selfc = self.self_contact.args() if len(self.self_contact.live) else None
        # the ICM passes after every chunk (SimOptions.untangle_iters; engine.untangle)
        self.untangle = Untangle(cell_faces(model), self.inv_mass, skip=None if opt.untangle_excluded else
                                 (self.self_contact.ex_ptr, self.self_contact.ex_nbr)) if opt.untangle_iters > 0 else None
        self._untangle_d = opt.untangle_step * float(model.rest[model.rest > 0].min()) if self.untangle else 0.0
        self._untangle_seams = None  # with untangle_band: the closed seams its mesh welds
        self._chunks = 0
        self._tangled = False  # the last detection found crossings: the next chunk looks again
        # the band's contact for the sew stage only (SimOptions.self_contact_band_sew_only): the empty group
        self._band_drape = band_group(model, self.inv_mass, False, 0) \
            if opt.self_contact_band and opt.self_contact_band_sew_only and self.selfc is not None else None
        self.passes = self._passes(drag > 0)

    def _passes(self, drag: bool) -> list[str]:
        """The force and contact passes this run's step makes, in order (reported in the metrics)."""
        opt, body = self.opt, self.body
        return (["stretch", "shear"] + (["bending"] if self.grid[-1] else []) + (["air_drag"] if drag else [])
                + ["damping"]
                + (["gravity"] if body is not None or opt.free_space_gravity or opt.sew_gravity > 0 else [])
                + (["seams"] if self.seam_group is not None else [])
                + (["seam_bending"] if self.seam_group is not None and self.seams.hinges is not None else [])
                + (["self_collision"] if self.selfc is not None else [])
                + (["body_collision"] if body is not None else []))

    def step(self, state: State, n: int, ctrl: Control) -> StepStats:
        """n steps from state, in place (time and step count advanced too)."""
        opt, sa, h = self.opt, self.seams, self.h
        lim = self._cap_limit(state)
        self.cap[:] = np.minimum(sa.cap * ctrl.ramp * ctrl.grow * self._held_factor(state, ctrl, lim), lim)
        self.chain_rest[:] = sa.chain_r0 + (sa.chain_r1 - sa.chain_r0) * ctrl.ramp
        c_learn = ctrl.damping if ctrl.learn_damping is None else ctrl.learn_damping
        rate = learn_rate(opt.seam_integral_rate, c_learn) if ctrl.damped_learning else opt.seam_integral_rate
        ctl = control(h, ctrl.gravity, ctrl.damping, min(0.01, rate * h), opt.weld_tol,
                      ctrl.ramp >= 1.0, opt.projection_iters, ctrl.kinetic, ctrl.learn,
                      ctrl.pair_deadband)
        body = self.body_group(ctrl)
        if self._band_drape is not None and state.stage != "sew":  # once, at the drape's first step
            self.selfc, self._band_drape = self.selfc[:-1] + (self._band_drape,), None
        if self.body is not None and self.seam_group is not None and not state.welded.all():
            xe = self.embedded(state)
            update_routes(self.body, xe, sa.pair_a, sa.pair_b, self.model.pts.pair_seam, len(self.model.seam_names),
                          state.welded, float(opt.skin), self.route, self.routed,
                          None if self.sides is None else
                          fabric_sides(state.x, xe, self.sides[0], sa.pair_a, sa.pair_b, *self.sides[1:]),
                          None if self.nbrs is None else seam_tangents(xe, sa.pair_a, sa.pair_b, *self.nbrs),
                          self.way, self._leg_cleft())
        lam_chain = state.lam_chain if sa.chain_sel is None else self._lam_chain
        if sa.chain_sel is not None:
            lam_chain[:] = state.lam_chain[sa.chain_sel]
        if self.push_floor is not None:
            self.chain_floor[:] = self.push_floor if ctrl.push else 0.0
        rest = self.seam_group[-1][5] if self.seam_group is not None else np.zeros(0)
        if len(rest):  # the hinges' weld-time rest (SimOptions.seam_bending_rest) lives in the State
            rest[:] = state.hinge_rest
        caller = numba.get_num_threads()
        ctl = ctl[:-1] + (self.threads.use(),)  # the grid pass's row blocks: one per thread of this chunk
        try:
            vmax, gmax, gmean, finite = run_steps(n, (state.x, state.v, state.welded, state.lam_pair, lam_chain),
                                                  self.grid, self.parts, self.bufs, ctl, self.seam_group, body,
                                                  self.selfc, None)
        finally:
            self.threads.done(n)
            numba.set_num_threads(caller)
        if sa.chain_sel is not None:
            state.lam_chain[sa.chain_sel] = lam_chain
        if len(rest):
            state.hinge_rest[:] = rest
        self._chunks += 1
        if self.untangle is not None and finite and (self._chunks % self.opt.untangle_every == 0 or self._tangled):
            self._untangle(state)
        state.steps += n
        state.t += n * h
        state.t_stage += n * h
        return StepStats(vmax, gmax, gmean, finite)

    def _untangle(self, state: State) -> None:
        """The ICM passes after a chunk (SimOptions.untangle_iters); with untangle_band on the exported
        mesh of the seams closed now (its Untangle rebuilt when that set changes)."""
        if self.opt.untangle_band:
            seams = closed_seams(self.model, self.embedded(state))
            if seams != self._untangle_seams:
                topo = self.model.welded_topology(seams)
                stats = (self.untangle.passes, self.untangle.found, self.untangle.left)
                self.untangle = Untangle(band_faces(self.model, topo, seams), self.inv_mass,
                                         vertex_terms(self.model, topo))
                self.untangle.passes, self.untangle.found, self.untangle.left = stats
                self._untangle_seams = seams
        self._tangled = self.untangle.untangle(state.x, self.opt.untangle_iters, self._untangle_d)[0] > 0

    def body_group(self, ctrl: Control) -> Optional[tuple]:
        """run_steps' body group for a chunk under ctrl (its friction), None without a body."""
        if self.body is None:
            return None
        sdf, origin, inv_h, skin, lipschitz, contact, x_ref, clear, plane = self._body
        skin = skin if ctrl.skin is None else float(ctrl.skin)
        return (sdf, origin, inv_h, skin, self.opt.static_friction * ctrl.friction, ctrl.friction, lipschitz,
                contact, x_ref, clear) + self._outline + (plane, float(self.opt.contact_plane) * 1e-3, self._live) \
            + self.top_hold.group(ctrl.top_hold)

    def _cap_limit(self, state: State) -> np.ndarray:
        """(P,) what each pair's cap may grow to this chunk: the strain cap (cap_max), or, for an open
        pair nearer than sa.near (NEAR_CELLS cells), weld_load_factor x that: what a welded pair holds.
        Why: the last pairs to close sit at junctions and corners beside welded pairs that hold up to
        that much; pulled at the strain cap alone they stayed balanced a few mm open (GarmentCode's
        s019: its waistband side seam 2.6 mm and its shoulder seam 2.4 mm open at the cap, for
        seconds of drape). Only near pairs: the work such a pull does is bounded by its gap."""
        sa = self.seams
        if self.seam_group is None or state.welded.all():
            self.cap_lim = sa.cap_max
            return self.cap_lim
        xe = self.embedded(state)
        d = xe[sa.pair_b] - xe[sa.pair_a]
        near = (state.welded == 0) & (np.einsum("ij,ij->i", d, d) < sa.near * sa.near)
        self.cap_lim = np.where(near, self.opt.weld_load_factor * sa.cap_max, sa.cap_max)
        return self.cap_lim

    def _held_factor(self, state: State, ctrl: Control, lim: np.ndarray) -> np.ndarray | float:
        """The held pairs' extra cap growth (HeldGrowth) for this chunk; 1 when off."""
        if self.held is None or self.seam_group is None:
            return 1.0
        if not ctrl.held:
            return self.held.factor
        sa = self.seams
        xe = self.embedded(state)
        d = xe[sa.pair_b] - xe[sa.pair_a]
        gap = np.sqrt(np.einsum("ij,ij->i", d, d))
        below = sa.cap * ctrl.ramp * ctrl.grow * self.held.factor < lim * (1.0 - 1e-9)
        return self.held.update(gap, state.t, (state.welded == 0) & (self.routed == 0), below)

    def pulls_growing(self, state: State) -> bool:
        """Whether an open pair pulled straight has its cap still below its strain cap (it doubles
        every cap_doubling_time while sewing: the seam may close yet), as set for the last chunk.
        Pairs routed round the body (engine.route) do not count: their pulls ride on waypoints
        that move every chunk. (With route_side on, GarmentCode's s006 sewed on until its routed
        cuff pulls were at their strain cap, 81 mm open, and blew up 0.2 s into the drape: one
        cuff particle at 58 m/s, still so at h / 16; this exclusion alone did not prevent that,
        route_side off did: 1.68 mm, all welded, at the 60 s CPU cap.)"""
        open_ = (state.welded == 0) & (self.routed == 0)
        return bool(open_.any() and (self.cap[open_] < self.cap_lim[open_] * (1.0 - 1e-9)).any())

    @property
    def contact(self) -> np.ndarray:
        """(N,) uint8: 1 for the particles in contact with the body at the last step (none without one)."""
        if self.body is None:
            return np.zeros(self.model.H * self.model.W, np.uint8)
        return self._body[5]

    def carry_contacts(self, other: "Integrator") -> None:
        """The body contacts of another Integrator on the same particles copied in (contact flags,
        stuck particles' anchors, clearances, contact planes: engine.softpath's switch of fabric mid-run)."""
        if self.body is not None:
            for a, b in zip(self._body[5:9], other._body[5:9]):
                if a.shape == b.shape:
                    a[...] = b

    def start_from_rest(self, state: State) -> None:
        """Every velocity zeroed; the next step starts from rest with half a velocity step (as
        kinetic damping's reset: kernels.leapfrog's hv, engine.step._kinetic_damping)."""
        state.v[:] = 0.0
        self.bufs[6][2] = 1.0

    def halve_step(self) -> None:
        """A back-off: the step h is halved for the rest of the run."""
        self.h *= 0.5

    def _leg_cleft(self):
        """The body's engine.legcleft.Cleft for engine.route (opt.route_cleft), computed once; None."""
        if self._cleft is False:
            self._cleft = None
            if self.opt.route_cleft and len(getattr(self.body, "faces", ())):
                from .legcleft import leg_cleft
                self._cleft = leg_cleft(self.body.vertices, self.body.faces, float(self.opt.skin), self.self_contact.r)
        return self._cleft

    def pair_gaps(self, state: State) -> np.ndarray:
        """(P,) the bonding pairs' gaps at state.x, m."""
        xe, pts = self.embedded(state), self.model.pts
        return np.linalg.norm(xe[pts.pair_a] - xe[pts.pair_b], axis=1)

    def embedded(self, state: State) -> np.ndarray:
        """The embedded points' positions (bonding + hem) at state.x, (k, 3)."""
        xe = np.zeros((len(self.model.pts.uv), 3))
        kernels.embedded_positions(state.x, self.model.emb.idx, self.model.emb.w, xe)
        return xe
