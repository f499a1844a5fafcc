"""Sew and drape: the staged leapfrog run from a Model to a settled garment.

Stages (as real garment simulators do): SEW with gravity off and heavy damping while the seams
close under a ramped, capped pull; once every bonding pair has closed to `weld_tol` it is welded.
Sewing ends when every pair is welded; past `sew_patience` (1 s) also once the seams stop closing
(the largest gap not 10 % smaller for `sew_progress_window`) while every open pair already pulls at
its strain cap (a pull still doubling may close its seam yet), at the latest at `sew_time_max` (5 s).
Why not a fixed 1 s: GarmentCode places panels 45-55 cm apart around its body, and the last seam
to close (a centre back: the garment pulled tight around the torso under the 10 % strain cap)
was still closing, 14 -> 4 -> 0.7 mm per 0.1 s, when a 1 s cap cut it off. Pairs still open when
sewing ends keep pulling, and weld, while draping. Then DRAPE under full gravity until static equilibrium or the time cap. The result says which
stop happened. Equilibrium: for eq_time of simulated time, over every window of eq_window (20 ms, whatever the
step), the particles' drift speed |x_end - x_start| / window has its eq_quantile (99 %) below eq_speed (1 cm/s) and its
max below eq_speed_max (10 cm/s). Why drift, not the instantaneous speed, and not the max alone: a
particle ticking against the body or another layer (a contact resolved each step) or ringing in a
stiff, nearly undamped mode keeps its instantaneous speed at cm/s to dm/s long after the garment
has stopped moving, while its position stays put; the bound on the max still rules out any real
sliding or swinging. In free space with nothing pinned the drift is measured relative to the
garment's best-fit rigid motion over the window (engine.drift): nothing holds it, so its slow
drift and spin are not a lack of equilibrium. With a body and `eq_span` (engine.drift.SpanDrift,
default 0.1 s) the quantile and the max are those of the drift over the last eq_span, still checked
every window (the window's own max stays bounded): a ring of a few tenths of a mm near the window's
period is not drift. There (no gravity either) the seam multipliers also
stop learning once the drape has closed the gaps below FREE_LEARN_GAP x weld_tol: no outside load
is left for them to take up, and learning on they kept the floppy garment changing shape at
~40 mm/s (the T-shirt never settled; now: equilibrium at 4.0 s, gap 0.50 mm). The chains' multipliers go
on learning: an eased seam needs them for its length.
With a body too, a welded pair's multiplier learns in the drape only while its gap is above
DRAPE_LEARN_GAP x weld_tol (0.5 mm; while sewing: above SEAM_DEADBAND, 0.05 mm). Why: a pair held
a few tenths of a mm open by what it is sewn into (a junction of four pieces at GarmentCode's
pants crotch, fabric pressed on the hips) never reaches the 0.05 mm deadband, so its multiplier
kept learning (3-8 N/s per pair, windup towards its cap) and its seam kept moving: s037's pants
drifted at 5-20 cm/s (99th percentile) until the 60 s cap at 4.2 s simulated; with the drape's
deadband: equilibrium at 1.90 s, gap 0.47 mm (the T-shirt: 5,632 -> 5,504 steps, gap 0.39 -> 0.50 mm).

Opt-in (`drape_relaxation`, engine.relax): the drape by dynamic relaxation, every velocity zeroed
once the kinetic energy of the chunks' mean motion has passed a peak, under relax_damping (2/s)
instead of drape_damping, until the drift first passes the test; the calm that ends the run is
then measured with the real dynamics, as for `kinetic_damping` (measured, relaxation held to the
end: GarmentCode's s031 resumed at 2.3 s passed the test at 3.07 s and then moved on 3.1 mm mean,
21 mm max, to the real equilibrium). The multipliers learn at the drape_damping rate either way.
Not the default: it ends a swing at once (steps: the dress 35,904 -> 27,200, the tube 22,848 ->
17,472, the trousers 39,360 -> 34,240; s031 from 2.3 s: equilibrium at 3.67 s instead of 4.14 s)
but holds up a creep (the skirt 35,328 -> 43,392, the T-shirt 7,296 -> 9,472).

Sleeping (freezing settled regions) is measured, not built: every drape window the run counts the
8 x 8 grid tiles whose particles all drifted below SLEEP_SPEED over this window and the one before,
and reports the share of particle-steps spent in such tiles (`sleep_potential`): an upper bound on
the work sleeping could save. On the bundled garments it is a few percent (the whole garment settles
together, only the last tenths of a second have still tiles), too little for the error a frozen
region brings (it stops creeping, so the result depends on when it fell asleep).

The step itself, and everything it needs that stays fixed during a run (the time step with mass
scaling, seam springs, contact set-up), is engine.integrator.Integrator; the State (engine.state)
holds what changes. This module is the staging loop: each chunk of steps gets its Control from
Stages (seam ramp and cap growth, gravity, damping, friction), then Stages decides whether the
stage, or the run, is over.

Guard: every chunk of steps checks for non-finite values and runaway speed (> max_speed), and
engine.guard judges such a chunk: a numerical blow-up (energy doubling, positions really moving
that fast, non-finite values) is thrown away and the run resumes from the last good state
(state.restore) with h halved (a back-off), at most `max_backoffs` times, then fails with
SimulationError saying which; a contact that resists (fast particles pressed on the body that do
not move) keeps the chunk, its velocities set to what the particles moved. Every verdict is in
SimResult.guard_events (metrics `guard_events`). Nothing non-finite is ever returned.

Height band (`sew_height_band`, engine.hold): with a body, sewing keeps every piece placed on the body
(median clearance <= 12 cm) within the band of the height it starts at, so that seams closing first
cannot hinge far-placed panels round and drag the garment up or down the body (GarmentCode's s016
was sewn inside out, its waistband at knee height); `sew_height_group`: one band for the common
centre of those pieces. Measured on every run with a body (engine.hold.SewTravel): how far that
centre travelled while sewing (SimResult.sew_travel, a warning past 20 cm). Opt-in `sew_centre_band`:
the whole garment's centre of mass held from sliding down the body, moved back rigidly
(engine.hold: the body's push slid GarmentCode's pants down it). engine.assemble sets a
0.1 m band (and, opt-in, ring_sew_gravity) for a garment that engine.ringfit moved to where its top
ring fits (ringfit.sew_options).

Start: pieces placed up to 3 cm inside the body are pushed out first (engine.pushout, a warning
in SimResult.warnings); deeper starts are refused.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from . import kernels
from .drift import SpanDrift, garment_groups, shape_drift_speed
from .guard import judge_chunk, on_body
from .heldopen import run_warnings
from .legcleft import run_warnings as cleft_run_warnings
from .hold import HeightHold, SewTravel, held_pieces
from .integrator import Control, Integrator, StepStats
from .model import Model
from .pushout import push_out_start
from .relax import ChunkRelaxation
from .skinramp import SkinRamp
from .softpath import start_soft_path
from .options import SimOptions
from .state import State
from .windup import WindupWatch

GUARD_EVENTS_KEPT = 50  # the first this many guard verdicts are kept in SimResult.guard_events
SEW_PROGRESS_ABS = 0.01  # m: a gap this much smaller counts as closing (SewClosing), whatever its size
SKIN_CLOSE_GAP = 0.01  # m: a sew not closing with every gap below this thins the skin and sews on (SewClosing.thin_skin)
SLEEP_TILE = 8  # grid nodes per side of a tile that could sleep (sleep_potential)
SLEEP_SPEED = 2e-3  # m/s: drift below which a tile counts as settled
FREE_LEARN_GAP = 0.25  # free space: the seam multipliers stop learning once the gaps are below this x weld_tol
DRAPE_LEARN_GAP = 0.5  # draping: a bonding pair's multiplier learns only while its gap is above this x weld_tol


class SimulationError(RuntimeError):
    pass


class Cancelled(RuntimeError):
    pass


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
    sew_end: str = ""  # how sewing ended: "all welded", "not closing" (past sew_patience), "stalled"
    # (opt-in SewProgress), "time cap" (sew_time_max), "no seams"
    sew_time: float = 0.0  # s of simulated time spent sewing
    sew_travel: float = 0.0  # m: largest vertical travel of the pieces placed on the body while sewing (hold.SewTravel)
    warnings: list[str] = field(default_factory=list)  # e.g. pieces pushed out of the body (engine.pushout)
    held_open: list[str] = field(default_factory=list)  # seams the body holds open at the end (engine.heldopen)
    guard_events: list[str] = field(default_factory=list)  # stability guard verdicts: blow-ups, held contacts
    history: dict[str, list[float]] = field(default_factory=dict)
    levels: list[dict] = field(default_factory=list)  # coarse-to-fine (engine.multilevel): each level's own figures
    skin: Optional[float] = None  # m: the body contact's skin at the end (engine.skinramp; None: SimOptions.skin)
    soft_path: dict = field(default_factory=dict)  # engine.softpath: alpha, switch time, steps and h on the soft path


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


class SewClosing:
    """Far seams: past `patience` (s of sewing) the stage goes on only while the largest gap keeps
    closing, by 10 % of its best so far or SEW_PROGRESS_ABS (whichever is less: a 50 cm gap
    closing at 7 cm/s is progress) within `window`."""

    def __init__(self, patience: float, window: float):
        self.patience, self.window = patience, window
        self.best, self.t_best = math.inf, 0.0

    def closing(self, t: float, gap_max: float) -> bool:
        if gap_max < self.best - min(0.1 * self.best, SEW_PROGRESS_ABS):
            self.best, self.t_best = gap_max, t
        return t < self.patience or t - self.t_best < self.window

    def restart(self, t: float, gap_max: float) -> None:
        """Sewing goes on from t as if the gaps had last closed then (to gap_max)."""
        self.best, self.t_best = gap_max, t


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


def grid_energy_of(model: Model, x: np.ndarray) -> float:
    """Elastic energy of the grid (links + bending) at positions x (N, 3)."""
    return float(kernels.grid_energy(x.reshape(model.H, model.W, 3), model.rest, model.kx, model.ky,
                                     model.kd1, model.kd2, model.kbx, model.kby))


class Stages:
    """The sew/drape schedule (module docstring): each chunk's Control, and when a stage ends.

    Holds the equilibrium test's window (positions at its start) and its calm time, the stall
    watch and the sleep meter; what the State holds (stage, its time, t_sew) is read from it."""

    def __init__(self, model: Model, body, opt: SimOptions, free: np.ndarray, x0: Optional[np.ndarray] = None):
        self.opt, self.free = opt, free
        self.has_seams = len(model.pts.pair_a) > 0
        self.g_drape = 1.0 if (body is not None or opt.free_space_gravity) else 0.0
        self.fabric_mu = float(np.median(model.friction[model.mass > 0])) if opt.friction is None else opt.friction
        self.sew_watch = SewProgress(opt.sew_stall_time, opt.sew_stall_open, opt.ramp_time) if opt.sew_stall_time \
            else None
        self.closing = SewClosing(opt.sew_patience, opt.sew_progress_window)
        # free space with nothing pinned: the garment's rigid drift and spin are not motion (engine.drift)
        live = model.mass.reshape(-1) > 0
        self.groups = garment_groups(model) if body is None and bool(free[live].all()) else None
        self.mass = model.mass.reshape(-1)
        self.mass_free = self.mass * free  # the moving particles' true masses (the garment's mean velocity)
        self.live_mass = float(self.mass_free.sum())
        self.sleep = SleepMeter(model.H, model.W, free)
        self.window: Optional[tuple[np.ndarray, float, int]] = None  # (x, t, steps) at the window's start
        self.calm = 0.0  # s of simulated time the drift has stayed below the bounds
        self.stills = 0  # drape windows that passed the test (engine.softpath switches at the first)
        # the drift over the last eq_span too (engine.drift.SpanDrift; None: over each window alone).
        # With a body only: in free space nothing loads the garment, and an eased seam's chains go on
        # shortening it at ~2 mm/s, below eq_speed either way; the window test stopped the 1.3x eased
        # two-panel seam 0.23 s later only because its ring lasted (0.83 % long, gap 0.475 mm, against
        # the span's 1.32 %, 0.502 mm)
        self.span = SpanDrift(opt.eq_span, opt.eq_window) if opt.eq_span is not None and body is not None else None
        # kinetic damping until the drift first passes the equilibrium test: the calm that ends the
        # run is then measured with the real dynamics (a relaxation that only froze the garment,
        # resets every step while it slid, starts moving again and resets the calm)
        self.kinetic = opt.kinetic_damping
        # dynamic relaxation of the drape (engine.relax), with a body (or gravity) only: in free space
        # the garment's rigid drift is no swing to end
        self.relax = ChunkRelaxation(self.mass) if opt.drape_relaxation and self.g_drape > 0.0 else None
        # with a body, sewing keeps each piece near the height it is placed at (engine.hold)
        # and measures how far the pieces placed on the body travel while sewing (engine.hold.SewTravel)
        self.hold, self.travel, self.centre_hold = None, None, None
        if body is not None and x0 is not None and hasattr(body, "sample"):
            live = model.mass.reshape(-1) > 0
            held = held_pieces(model.piece_id, live, body.sample(x0)[0], len(model.pieces))
            self.travel = SewTravel(model.piece_id, model.mass, free, x0, held, [p.name for p in model.pieces])
            if opt.sew_height_band is not None:
                self.hold = HeightHold(model.piece_id, model.mass, free, x0, opt.sew_height_band, held,
                                       opt.sew_height_group)
            if opt.sew_centre_band is not None:
                self.centre_hold = HeightHold(model.piece_id, model.mass, free, x0, opt.sew_centre_band,
                                              np.ones(len(model.pieces), bool), grouped=True, pin=True,
                                              below_only=True)
        self.windup: Optional[Callable[[State], None]] = None  # per drape window (simulate: engine.windup)
        self.converged = False
        self.stop_reason = ""
        self.learnt = False  # free space: the multipliers have learnt what they need (see control)
        # the body contact's skin, thinned to skin_drape in the drape (engine.skinramp; off: fixed)
        self.skin = SkinRamp(opt.skin, opt.skin_drape if body is not None else None, opt.skin_ramp_time)

    def control(self, s: State) -> Control:
        opt = self.opt
        sewing = s.stage == "sew"
        ramp = min(1.0, s.t_stage / opt.ramp_time) if sewing else 1.0
        # the pull starts gentle (speed cap, ramped in) and doubles every cap_doubling_time while
        # seams stay open (easing: the long side must be compressed), up to the strain cap
        grow = 2.0 ** (s.t_stage / opt.cap_doubling_time) if sewing else 2.0 ** (s.t_sew / opt.cap_doubling_time)
        # friction only once the garment is closed: an open seam whose sides lie on the body would
        # otherwise be held open by the friction of the fabric pressed around it (the trousers' waist)
        mu = opt.sew_friction if (sewing or not s.welded.all()) else self.fabric_mu
        # free space without gravity: a sewn garment has no outside load for the pairs' multipliers
        # to take up, so they stop learning once the drape has closed the seams to FREE_LEARN_GAP x
        # weld_tol; learning on, they fed back on the floppy, unheld garment (a few hundredths of a
        # newton move it at dm/s) and kept the T-shirt changing shape at ~40 mm/s as long as it ran.
        # The chains' multipliers go on learning (the seam length of an eased seam needs them)
        learn = not self.learnt
        # draping: a pair's multiplier learns only while its gap is above DRAPE_LEARN_GAP x weld_tol
        # (module docstring): the gap criterion is met without more, and a pair that its own fabric,
        # a junction or the body holds a few tenths of a mm open wound its multiplier up for seconds
        damping = opt.sew_damping if sewing else (opt.drape_damping if self.relax is None else opt.relax_damping)
        gravity = -opt.gravity * (opt.sew_gravity if sewing else self.g_drape)
        if not sewing and opt.drape_damping_relative and self.g_drape > 0.0 and self.live_mass > 0.0:
            # the damping c m (v - V) on the vertical velocity relative to the garment's mean V:
            # c m v in the step, its c m V added back as a uniform push (gravity is per unit mass)
            gravity += damping * float(self.mass_free @ s.v[:, 1]) / self.live_mass
        return Control(ramp=ramp, grow=grow, gravity=gravity, damping=damping,
                       push=not sewing or opt.seam_line_push_sew,
                       friction=mu, learn=learn,
                       kinetic=self.kinetic and not sewing, damped_learning=not sewing,
                       pair_deadband=0.0 if sewing else DRAPE_LEARN_GAP * opt.weld_tol,
                       learn_damping=None if sewing else opt.drape_damping,
                       held=sewing and ramp >= 1.0, skin=self.skin.at(s.t) if self.skin.active else None,
                       top_hold=sewing)

    def backed_off(self) -> None:
        """The state went back to a snapshot: the drift windows start afresh."""
        self.window, self.calm = None, 0.0
        if self.span is not None:
            self.span.reset()
        self.sleep.prev[:] = False
        if self.relax is not None:
            self.relax.restart()

    def sewn_chunk(self, s: State) -> None:
        """After a kept sewing chunk: the height holds act, the travel meter reads."""
        for hold in (self.hold, self.centre_hold):
            if hold is not None:
                hold.apply(s.x, s.v)
        if self.travel is not None:
            self.travel.update(s.x)

    def relax_now(self, s: State) -> bool:
        """After a good drape chunk: True if every velocity is to be zeroed now (engine.relax)."""
        return self.relax is not None and s.stage == "drape" and self.relax.after_chunk(s.x, s.t)

    def after_chunk(self, s: State, gap_max: float, growing: bool = False) -> bool:
        """After a good chunk: sewing ends once every pair is welded (or it stalled, or ran out of
        time); draping once the garment is at rest or out of time. True: the run is over.
        growing: an open pair's pull is still below its cap (Integrator.pulls_growing): sewing
        goes on past sew_patience even if the gaps stopped closing for a while."""
        if s.stage == "sew":
            self._end_sewing(s, gap_max, growing)
            return False
        return self._drape_over(s, gap_max)

    def wall_capped(self, s: State, reason: str) -> None:
        """The run ends here, out of wall time: not converged, `reason` says where it stopped."""
        if s.stage == "sew":
            s.sew_end, s.sew_time = "wall-time cap", s.t_stage
        self.converged, self.stop_reason = False, reason

    def _end_sewing(self, s: State, gap_max: float, growing: bool = False) -> None:
        opt = self.opt
        stalled = self.sew_watch is not None and self.sew_watch.stalled(s.t_stage, gap_max, int((s.welded == 0).sum()),
                                                                       len(s.welded))
        done = s.welded.all() and s.t_stage >= opt.ramp_time
        closed = (not done and opt.sew_close_tol is not None and gap_max <= opt.sew_close_tol
                  and s.t_stage >= opt.ramp_time)
        # past sew_patience, gaps that stopped closing end the stage only once the open pairs pull
        # their hardest: a pull still at a fraction of its cap may close them yet (GarmentCode's s007:
        # its underarm seams 88 mm open at 1 s, their pulls at 21 % of the cap; the drape keeps the
        # caps where sewing left them, and they stayed open)
        not_closing = not self.closing.closing(s.t_stage, gap_max) and not growing
        if not_closing and self._thin_skin_to_close(s, gap_max):
            not_closing = False
        if done or closed or stalled or not_closing or s.t_stage >= opt.sew_time_max:
            s.sew_end = ("all welded" if done else "closed" if closed else "stalled" if stalled
                         else "not closing" if not_closing else "time cap")
            s.sew_time = s.t_stage
            # a stalled or closed sew drapes with the caps it would have reached at sew_time_max
            s.stage, s.t_sew, s.t_stage = "drape", (opt.sew_time_max if (stalled or closed) else s.t_stage), 0.0
            self.calm = 0.0
            self.window = (s.x.copy(), s.t, s.steps)

    def _thin_skin_to_close(self, s: State, gap_max: float) -> bool:
        """The last pairs held open by the sewing skin: a sew not closing with every gap below
        SKIN_CLOSE_GAP starts the skin's thinning now (engine.skinramp, once) and sews on for the
        ramp and a progress window. True: it does. Why: on the 4 mm skin a tight band wraps the body
        2.5 cm long, and the last pair of a side seam where it meets the band carries the band's
        hoop tension alone. GarmentCode's s019 ended sewing "not closing" with 2 pairs at its
        waistband junction 1.2-1.3 mm open at 4x the strain cap (16x: 1.4-1.5 mm; self-contact off:
        1.3-1.4), the fabric there stretched 14-15 %; sewn on a 1 mm skin, every pair welded. Opt-in
        (sew_thin_skin): with it s019 sews "all welded" but still finishes 3.9 % long (73,344 steps,
        63,424 without), and s008 sews "all welded" but its drape is still 1.37 mm open at the 60 s
        CPU cap (README, Status)."""
        if not self.opt.sew_thin_skin or gap_max > SKIN_CLOSE_GAP or not self.skin.active or self.skin.t0 is not None:
            return False
        self.skin.start(s.t)
        self.closing.restart(s.t_stage + self.opt.skin_ramp_time, gap_max)
        return True

    def _drift(self, x: np.ndarray, x0: np.ndarray, dt: float) -> np.ndarray:
        """Each particle's drift speed from x0 to x over dt (free space: its group's rigid motion out)."""
        return (drift_speed(x, x0, dt) if self.groups is None
                else shape_drift_speed(x, x0, dt, self.groups, self.mass))

    def _still(self, s: State, speed: np.ndarray) -> bool:
        """Does this window pass the equilibrium test? speed: the drift speeds over the window.
        With eq_span (engine.drift.SpanDrift) the quantile and the max are those of the drift over
        the last span, and the window's own max stays below eq_speed_max too (a jolt within it)."""
        opt = self.opt
        sq, smax = _drift_speeds(speed, self.free, opt.eq_quantile)
        if self.span is None:
            return sq < opt.eq_speed and smax < opt.eq_speed_max
        then = self.span.push(s.t, s.x)
        if then is None or smax >= opt.eq_speed_max:
            return False
        lq, lmax = _drift_speeds(self._drift(s.x, then[1], s.t - then[0]), self.free, opt.eq_quantile)
        return lq < opt.eq_speed and lmax < opt.eq_speed_max

    def _drape_over(self, s: State, gap_max: float) -> bool:
        opt = self.opt
        if self.g_drape == 0.0 and gap_max < FREE_LEARN_GAP * opt.weld_tol:
            self.learnt = True  # (free space: see control)
        if s.t_stage >= opt.skin_ramp_after:
            self.skin.start(s.t)  # (engine.skinramp; off: a no-op)
        if self.window is None:
            self.window = (s.x.copy(), s.t, s.steps)
        x0, t0, steps0 = self.window
        if self.span is not None and not self.span.marks:
            self.span.push(t0, x0)
        if s.t - t0 >= opt.eq_window * (1 - 1e-9):
            speed = self._drift(s.x, x0, s.t - t0)
            still = self._still(s, speed)
            if still:  # settled on the thick skin: it starts to thin (engine.skinramp; off: a no-op)
                self.skin.start(s.t)
                self.stills += 1
            # the calm counts only windows stepped on the final skin throughout
            self.calm = self.calm + (s.t - t0) if still and self.skin.settled_skin(t0) else 0.0
            if still and (self.kinetic or self.relax is not None):
                # the calm that ends the run is measured with the real dynamics: a relaxation
                # (either kind) can pass the test by freezing a creep that goes on without it
                # (s031 from 2.3 s: "equilibrium" at 3.07 s, then 3.1 mm mean, 21 mm max on to the
                # real one)
                self.kinetic, self.relax, self.calm = False, None, 0.0
            self.sleep.window(speed, s.steps - steps0)
            if self.windup is not None:
                self.windup(s)
            self.window = (s.x.copy(), s.t, s.steps)
        if self.calm >= opt.eq_time and s.t_stage >= opt.drape_time_min:
            self.converged = bool(s.welded.all()) or not self.has_seams
            self.stop_reason = "equilibrium" if self.converged else "equilibrium with open seams"
            return True
        if s.t_stage >= opt.drape_time_max:
            self.stop_reason = "time cap"
            return True
        return False


class _Watch:
    """What a run reports on the way: cancellation, the wall-time cap, history samples, progress."""

    def __init__(self, opt: SimOptions, progress: Optional[Callable[[Progress], None]],
                 should_stop: Optional[Callable[[], bool]], every_s: float,
                 out_of_time: Optional[Callable[[], str]] = None):
        self.opt, self.progress, self.should_stop, self.every_s = opt, progress, should_stop, every_s
        self.out_of_time = out_of_time
        self.t0 = time.perf_counter()
        self.last_report = -1.0
        self.hist: dict[str, list[float]] = {"t": [], "gap_max": [], "vmax": [], "energy": []}

    def wall(self) -> float:
        return time.perf_counter() - self.t0

    def check(self, s: State, gap_max: float) -> str:
        """Raises Cancelled if the caller cancels; returns why the run must end now ("" : it goes on).

        A wall-time cap (SimOptions.wall_cap_s, or a caller's out_of_time limit) ends the run like the
        time cap does: a result of where it stopped (converged false, its gaps and metrics), not
        an error with nothing."""
        if self.should_stop is not None and self.should_stop():
            raise Cancelled("cancelled")
        cap = self.opt.wall_cap_s
        what = f"wall-time cap of {cap:g} s" if cap is not None and self.wall() > cap else ""
        if not what and self.out_of_time is not None:
            what = self.out_of_time()
        if what:
            return f"{what} reached at t = {s.t:.3f} s ({s.stage} stage, seam gap {gap_max * 1e3:.2f} mm)"
        return ""

    def record(self, model: Model, s: State, st: StepStats, sewing: bool) -> None:
        opt, wall = self.opt, self.wall()
        if s.steps % (opt.chunk * 8) == 0:
            for k, val in (("t", s.t), ("gap_max", st.gap_max), ("vmax", st.max_speed),
                           ("energy", grid_energy_of(model, s.x))):
                self.hist[k].append(val)
        if self.progress is not None and wall - self.last_report >= self.every_s:
            self.last_report = wall
            frac = (min(s.t_stage / min(opt.sew_time_max, max(opt.sew_patience, 1e-9)), 1.0) * 0.3 if sewing else
                    0.3 + 0.7 * min(s.t_stage / opt.drape_time_max, 1.0))
            self.progress(Progress(stage=s.stage, t=s.t, steps=s.steps, steps_per_s=s.steps / max(wall, 1e-9),
                                   seam_gap_max_mm=st.gap_max * 1e3, max_speed=st.max_speed, fraction=frac, x=s.x))


def simulate(model: Model, body=None, opt: Optional[SimOptions] = None,
             progress: Optional[Callable[[Progress], None]] = None,
             should_stop: Optional[Callable[[], bool]] = None,
             progress_every_s: float = 1 / 30, state: Optional[State] = None,
             pinned: Optional[np.ndarray] = None,
             out_of_time: Optional[Callable[[], str]] = None) -> SimResult:
    """Run SEW then DRAPE on the model (free space when body is None) from `state` (default
    model.state(): at rest, no jitter), advancing it in place; `pinned` (H, W) bool particles stay
    where they are (see Integrator). The wall-time cap (opt.wall_cap_s), or the caller's own limit
    (out_of_time() returning its name, e.g. "wall-time cap of 60 s": a server's clock with pauses
    left out; "" while there is time), ends the run with the result of where it stopped: converged
    false, stop_reason "<the limit> reached at t = ...", converged false."""
    opt = opt or SimOptions()
    integ, soft = start_soft_path(model, body, opt, pinned)  # (engine.softpath; off: the model's own Integrator)
    state = model.state() if state is None else state
    start_warnings, refused = push_out_start(model, body, state.x, integ.free, opt.skin) if body is not None \
        else ([], "")
    if refused:
        raise SimulationError(refused)
    stages = Stages(model, body, opt, integ.free, state.x)
    stages.windup = _windup_watch(integ, opt)
    watch = _Watch(opt, progress, should_stop, progress_every_s, out_of_time)
    good = state.copy()
    backoffs = 0
    guard_events: list[str] = []  # the stability guard's verdicts (engine.guard), one line each
    cloth_mass = float(model.mass.sum())
    st = StepStats(0.0, 0.0, 0.0, True)
    while True:
        capped = watch.check(state, st.gap_max)
        if capped:
            stages.wall_capped(state, capped)
            break
        sewing = state.stage == "sew"
        st = integ.step(state, opt.chunk, stages.control(state))
        verdict = None
        if not st.finite or st.max_speed > opt.max_speed:
            pressed = on_body(integ.contact, state.x, state.v, integ.free, opt.max_speed, body,
                              stages.skin.at(good.t)) \
                if st.finite else integ.contact
            verdict = judge_chunk(good.x, state.x, state.v, pressed, integ.free, state.t - good.t, st.finite,
                                  opt.max_speed, grid_energy_of(integ.model, good.x),
                                  grid_energy_of(integ.model, state.x) if st.finite else math.inf, cloth_mass)
            if len(guard_events) < GUARD_EVENTS_KEPT:
                guard_events.append(f"t = {good.t:.4f} s: {verdict.detail}")
        if verdict is not None and verdict.blowup:
            backoffs += 1
            if backoffs > opt.max_backoffs:
                raise SimulationError(f"unstable ({verdict.detail}) at t = {good.t:.4f} s after {opt.max_backoffs} "
                                      f"back-offs (h = {integ.h:.3g} s)")
            state.restore(good)
            stages.backed_off()
            integ.halve_step()
            continue
        if sewing:
            stages.sewn_chunk(state)
        if stages.relax_now(state):
            integ.start_from_rest(state)
        good = state.copy()
        if stages.after_chunk(state, st.gap_max, sewing and integ.pulls_growing(state)):
            break
        if soft is not None and soft.due(state, stages.stills > 0, st.gap_max):
            integ = soft.switch(integ, model, body, opt, pinned, state, stages)
        watch.record(model, state, st, sewing)
    m = model.mass.reshape(-1)
    result = SimResult(x=state.x, v=state.v, xe=integ.embedded(state), welded=state.welded, steps=state.steps,
                     dt=integ.h, sim_time=state.t, wall_s=watch.wall(), converged=stages.converged,
                     stop_reason=stages.stop_reason, backoffs=backoffs, seam_gap_max=st.gap_max,
                     seam_gap_mean=st.gap_mean, energy_elastic=grid_energy_of(model, state.x),
                     energy_kinetic=float(0.5 * (m[:, None] * state.v * state.v).sum()), passes=integ.passes,
                     lam_pair=state.lam_pair, mass_scaled=int((integ.gscale < 1.0).sum()),
                     sleep_potential=stages.sleep.potential(state.steps), sew_end=state.sew_end,
                     sew_time=state.sew_time, sew_travel=stages.travel.travel if stages.travel is not None else 0.0,
                     warnings=start_warnings + (stages.travel.warnings() if stages.travel is not None else []),
                     held_open=run_warnings(model, integ, state) + (  # a seam still closing is not held open
                         [] if state.stage == "sew" else cleft_run_warnings(model, integ, state, integ.self_contact.r)),
                     guard_events=guard_events, soft_path={} if soft is None else soft.report,
                     history=watch.hist)
    result.skin = stages.skin.at(state.t)  # the skin the run ended on (engine.skinramp)
    return result


def _windup_watch(integ: Integrator, opt: SimOptions) -> Optional[Callable[[State], None]]:
    """The drape's anti-windup of the pairs' multipliers (engine.windup), or None (off, no seams)."""
    if opt.pair_windup_time is None or integ.seam_group is None:
        return None
    watch = WindupWatch(integ.lam_cap, DRAPE_LEARN_GAP * opt.weld_tol, opt.weld_tol, span=opt.pair_windup_time)

    def update(s: State) -> None:
        watch.update(s.t, integ.pair_gaps(s), s.lam_pair, s.welded)
    return update


_WARM = {"done": False}
_WARM_LOCK = threading.Lock()

WARM_PATTERN = {
    "units": "cm", "cell_size": 2.0,
    "pieces": [{"name": "a", "outline": [[0, 0], [6, 0], [6, 6], [0, 6]]},
               {"name": "b", "outline": [[0, 0], [6, 0], [6, 6], [0, 6]],
                "placement": {"translation": [0, 0, 2]}}],
    "seams": [{"a": {"piece": "a", "from": 0, "to": 1, "dir": "+"},
               "b": {"piece": "b", "from": 0, "to": 1, "dir": "+"}}],
}


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel a job runs, on a tiny scene; returns the
    seconds this call spent or waited (0 once done).

    Called before the first run so the run's wall time excludes compilation and the metrics can
    report it separately (compile_s). Thread-safe: a service starts it in the background when it
    starts (warm_up_in_background) and its first job waits only for what is left. Covered: the
    step loop with a body and in free space (each its own compiled specialisation of run_steps),
    and the metrics' kernels (penetration, self-crossings).
    """
    if _WARM["done"]:
        return 0.0
    t0 = time.perf_counter()
    with _WARM_LOCK:
        if not _WARM["done"]:
            _compile_kernels()
            _WARM["done"] = True
    return time.perf_counter() - t0


def warm_up_in_background() -> threading.Thread:
    """warm_up() in a daemon thread (started); numba's on-disk cache keeps the result for later
    processes."""
    t = threading.Thread(target=warm_up, name="seamsim-warm-up", daemon=True)
    t.start()
    return t


def _compile_kernels() -> None:
    from .body import Body, penetration
    from .crossings import self_crossings
    from .export import export_topology
    from .model import build_model
    from .pattern import load_pattern
    model = build_model(load_pattern(WARM_PATTERN))
    tiny = Body(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), np.int32), content_hash="", name="warm-up",
                sdf=np.ones((4, 4, 4), np.float32), origin=np.full(3, -10.0), spacing=1.0)
    opt = SimOptions(sew_time_max=1e-4, drape_time_max=1e-4, drape_time_min=0.0, chunk=2)
    for body in (tiny, None):
        res = simulate(model, body, opt)
    # the metrics' kernels (engine.metrics.compute_metrics)
    penetration(np.ascontiguousarray(res.x[:4]), tiny.sdf, np.asarray(tiny.origin, np.float64), 1.0, 1e-4)
    topo = export_topology(model, res.xe, "welded")
    self_crossings(topo.positions(res.x, res.xe), topo.faces)
