"""Sew and drape: seams close, physics against closed-form answers, contact, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.body import body_from_arrays, penetration
from engine.integrator import Integrator
from engine.model import build_model
from engine.pattern import load_pattern
from engine.simulate import (SEW_PROGRESS_ABS, SLEEP_SPEED, SLEEP_TILE, SewClosing, SewProgress, SimulationError, SimOptions, SleepMeter,
                             drift_speed, simulate)

SOFT = {"name": "soft", "areal_density": 0.2, "stretch_warp": 20.0, "stretch_weft": 20.0, "shear": 5.0,
        "bending_warp": 1e-6, "bending_weft": 1e-6, "friction": 0.5}


def _rect(name, w, h, tx=0.0, ty=0.0, tz=0.0, ry=0.0):
    return {"name": name, "outline": [[0, 0], [w, 0], [w, h], [0, h]],
            "placement": {"translation": [tx, ty, tz], "rotation_deg": [0, ry, 0]}}


def _two_panels(h_a: float, h_b: float, gap_cm: float = 4.0, fabric=None):
    """Panel a's right edge (1->2) sewn to panel b's left edge (0->3), b placed gap_cm to the right."""
    return {"units": "cm", "fabric": fabric or "gray-interlock",
            "pieces": [_rect("a", 12, h_a), _rect("b", 12, h_b, tx=12 + gap_cm, ty=(h_a - h_b) / 2)],
            "seams": [{"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}]}


def _seam_length(model, res) -> float:
    pts = model.pts
    mid = 0.5 * (res.xe[pts.pair_a] + res.xe[pts.pair_b])
    return float(np.linalg.norm(np.diff(mid, axis=0), axis=1).sum())


@pytest.mark.parametrize("h_b", [10.0, 13.0], ids=["equal", "unequal-1.3x"])
def test_seam_closes_to_length(h_b):
    model = build_model(load_pattern(_two_panels(10.0, h_b)))
    res = simulate(model, None, SimOptions(drape_time_max=2.0))
    gap = np.linalg.norm(res.xe[model.pts.pair_a] - res.xe[model.pts.pair_b], axis=1)
    assert res.welded.all()
    assert res.sew_end == "all welded" and 0 < res.sew_time < SimOptions().sew_time_max
    assert gap.max() * 1e3 < 0.5
    ls = model.pts.seam_ls[0]
    assert ls == pytest.approx(0.10)
    assert abs(_seam_length(model, res) - ls) / ls < 0.01
    assert np.isfinite(res.x).all()


def _pinned(model, rows):
    """The live particles of grid rows, as simulate's `pinned` mask: a clamp for the physics checks."""
    pin = np.zeros((model.H, model.W), bool)
    pin[rows] = model.mass[rows] > 0
    return pin


def test_hanging_strip_stretches_as_closed_form():
    """A strip of length L hanging from its top edge: elongation rho g L^2 / (2 E)."""
    L, w = 0.30, 0.04
    pat = {"units": "m", "cell_size": 0.01, "fabric": SOFT,
           "pieces": [{"name": "strip", "outline": [[0, 0], [w, 0], [w, L], [0, L]]}]}
    model = build_model(load_pattern(pat))
    top = model.H - 1
    res = simulate(model, None, SimOptions(free_space_gravity=True, drape_damping=8.0, air_drag=False,
                                           drape_time_max=8.0, eq_speed=1e-4), pinned=_pinned(model, [top]))
    x = res.x.reshape(model.H, model.W, 3)
    live = model.mass > 0
    y_bottom = x[0][live[0]][:, 1].mean()
    y_top = x[top][live[top]][:, 1].mean()
    expected = SOFT["areal_density"] * 9.81 * L ** 2 / (2 * SOFT["stretch_warp"])
    # the lowest node carries only half a cell: its row hangs from L - b/2 of fabric
    got = (y_top - y_bottom) - L
    assert got == pytest.approx(expected, rel=0.07)


def test_stretched_sheet_force_matches_tensile_stiffness():
    """Stretch a sheet by 2 % along the warp, sides free: the clamp force is E_warp * width * strain."""
    from engine import kernels
    Lw, Lh = 0.10, 0.30
    fab = dict(SOFT, stretch_warp=120.0, stretch_weft=60.0, shear=30.0)
    pat = {"units": "m", "cell_size": 0.01, "fabric": fab,
           "pieces": [{"name": "s", "outline": [[0, 0], [Lw, 0], [Lw, Lh], [0, Lh]]}]}
    model = build_model(load_pattern(pat))
    eps = 0.02
    start = model.state()
    start.x.reshape(model.H, model.W, 3)[..., 1] = model.uv[..., 1] * (1 + eps)
    top = model.H - 1
    res = simulate(model, None, SimOptions(air_drag=False, drape_damping=20.0, drape_time_max=3.0, eq_speed=1e-5),
                   state=start, pinned=_pinned(model, [0, top]))
    H, W = model.H, model.W
    f = np.zeros((H, W, 3))
    kernels.grid_forces_soa(res.x.reshape(H, W, 3), model.rest, model.kx, model.ky, model.kd1, model.kd2,
                            model.kbx, model.kby, f, np.zeros((4, H + 2, W + 2)), kernels.force_scratch(H, W),
                            *model.spans)
    pull = -f[top][model.mass[top] > 0][:, 1].sum()  # force the top clamp exerts
    width = np.ptp(res.x.reshape(H, W, 3)[H // 2][model.mass[H // 2] > 0][:, 0])
    assert pull == pytest.approx(fab["stretch_warp"] * Lw * eps, rel=0.07)
    assert width < Lw  # the free sides contracted (Poisson effect of the shear springs)


def test_cantilever_tip_deflection():
    """A short strip clamped horizontally: small-deflection tip drop q L^4 / (8 B)."""
    L, w, b = 0.03, 0.01, 0.001
    B = 2e-5
    fab = dict(SOFT, stretch_warp=2000.0, stretch_weft=2000.0, shear=500.0, bending_warp=B, bending_weft=B,
               areal_density=0.15)
    # the strip lies along +y in its plane; rotate it to be horizontal: x-rotation by -90 deg maps v -> -z
    pat = {"units": "m", "cell_size": b, "fabric": fab,
           "pieces": [{"name": "c", "outline": [[0, -b], [w, -b], [w, L], [0, L]],
                       "placement": {"rotation_deg": [90, 0, 0]}}]}
    model = build_model(load_pattern(pat))
    res = simulate(model, None, SimOptions(free_space_gravity=True, air_drag=False, drape_damping=30.0,
                                           drape_time_max=3.0, eq_speed=1e-5),
                   pinned=_pinned(model, [0, 1]))  # rows at v = -b and 0: zero slope at the root
    x = res.x.reshape(model.H, model.W, 3)
    tip = x[model.H - 1][model.mass[model.H - 1] > 0][:, 1].mean()
    root = x[1][model.mass[1] > 0][:, 1].mean()
    q = fab["areal_density"] * 9.81
    expected = q * L ** 4 / (8 * B)
    assert root - tip == pytest.approx(expected, rel=0.1)


def _sphere_body():
    import trimesh
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    return body_from_arrays(np.asarray(s.vertices), np.asarray(s.faces), name="sphere", spacing=0.005)


def test_sheet_dropped_on_sphere_does_not_penetrate(tmp_path, monkeypatch):
    monkeypatch.setenv("SEAMSIM_CACHE_DIR", str(tmp_path))
    body = _sphere_body()
    pat = {"units": "cm", "cell_size": 1.0, "fabric": "gray-interlock",
           "pieces": [{"name": "sheet", "outline": [[-15, -15], [15, -15], [15, 15], [-15, 15]],
                       "placement": {"translation": [0, 0.13 * 100, 0], "rotation_deg": [-90, 0, 0]}}]}
    model = build_model(load_pattern(pat))
    res = simulate(model, body, SimOptions(drape_time_max=2.0))
    live = model.inv_mass.reshape(-1) > 0
    depth, count = penetration(res.x[live], body.sdf, body.origin, body.inv_h, 1e-4)
    assert count == 0
    # it came to rest draped over the sphere: the centre sits on top of it
    centre = res.x.reshape(model.H, model.W, 3)[model.H // 2, model.W // 2]
    assert 0.10 < centre[1] < 0.11


def test_piece_starting_inside_the_body_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("SEAMSIM_CACHE_DIR", str(tmp_path))
    body = _sphere_body()
    pat = {"units": "cm", "cell_size": 1.0, "fabric": "gray-interlock",
           "pieces": [{"name": "through", "outline": [[-15, -15], [15, -15], [15, 15], [-15, 15]],
                       "placement": {"rotation_deg": [-90, 0, 0]}}]}  # a sheet through the sphere's centre
    model = build_model(load_pattern(pat))
    with pytest.raises(SimulationError, match=r"pieces start inside the body \(sphere\): .through. \(\d+ particles, \d+\.\d cm deep\)"):
        simulate(model, body, SimOptions(drape_time_max=0.1))


def test_same_inputs_same_result_bit_for_bit():
    pat = _two_panels(10.0, 11.0)
    r1 = simulate(build_model(load_pattern(pat)), None, SimOptions(drape_time_max=0.3))
    r2 = simulate(build_model(load_pattern(pat)), None, SimOptions(drape_time_max=0.3))
    assert r1.steps == r2.steps
    assert np.array_equal(r1.x, r2.x) and np.array_equal(r1.v, r2.v)


def test_sleep_meter_counts_tiles_settled_two_windows_in_a_row():
    """sleep_potential: particle-steps in SLEEP_TILE-square tiles whose live particles all drifted
    below SLEEP_SPEED over this window and the one before, over all steps."""
    T = SLEEP_TILE
    H, W = 2 * T, T + 3  # the right column of tiles is partial (3 nodes wide)
    live = np.ones((H, W), bool)
    live[T:, :T] = False  # the lower-left tile has no live particle: never counted
    meter = SleepMeter(H, W, live.reshape(-1))
    x0 = np.zeros((H * W, 3))
    dt = 0.02
    moving = np.zeros((H, W, 3))
    moving[1, 1, 0] = 1.5 * SLEEP_SPEED * dt  # one particle of the upper-left tile drifts too fast
    moving[T + 1, T + 1, 1] = 0.5 * SLEEP_SPEED * dt  # slow drift: still settled
    moving[T + 2, 2, 2] = 10.0  # a pinned (dead) particle may move: ignored
    x1 = x0 + moving.reshape(-1, 3)
    meter.window(drift_speed(x1, x0, dt), steps=100)  # first window: nothing had settled before
    assert meter.sleepy == 0.0
    meter.window(drift_speed(x1 + moving.reshape(-1, 3), x1, dt), steps=50)
    n_live = live.sum()
    settled = n_live - T * T  # all but the upper-left tile (64 live particles)
    assert meter.sleepy == pytest.approx(50 * settled / n_live)
    assert meter.potential(150) == pytest.approx(50 * settled / n_live / 150)
    meter.window(drift_speed(x1 + 50 * moving.reshape(-1, 3), x1, dt), steps=10)  # now the slow one is fast too
    assert meter.sleepy == pytest.approx(50 * settled / n_live + 10 * (settled - 3 * T) / n_live)


def test_sewing_stalls_only_with_few_pairs_open_and_no_progress():
    """SewProgress: the stage ends once at most open_frac of the pairs are open and the largest gap
    has not fallen by 10 % for stall_time; never before min_time (the ramp) and never with none open."""
    w = SewProgress(stall_time=0.15, open_frac=0.02, min_time=0.15)
    gaps = {0.00: 0.20, 0.05: 0.10, 0.10: 0.01, 0.15: 0.0021, 0.20: 0.0020, 0.25: 0.0022, 0.29: 0.0019}
    for t, g in gaps.items():
        assert not w.stalled(t, g, n_open=1, n_pairs=100), t  # still closing, or not stalled long enough
    assert w.stalled(0.30, 0.0020, n_open=1, n_pairs=100)  # 0.15 s since the gap last fell 10 % (2.1 mm)
    assert not w.stalled(0.31, 0.0020, n_open=3, n_pairs=100)  # too many open: keep sewing
    assert not w.stalled(0.32, 0.0020, n_open=0, n_pairs=100)  # all welded is the ordinary end
    assert not w.stalled(0.33, 0.0017, n_open=1, n_pairs=100)  # progress again (-15 %) resets the clock
    assert w.stalled(0.49, 0.0017, n_open=1, n_pairs=100)
    early = SewProgress(stall_time=0.0, open_frac=1.0, min_time=0.15)
    assert not early.stalled(0.1, 0.05, n_open=1, n_pairs=1)  # inside the ramp


# ---------------------------------------------------------------------------------------------
# Far seams: sewing ends because the seams are closed (or stopped closing), not at a fixed 1 s


def test_sew_closing_rule():
    """Before `patience` sewing always goes on; after it only while the largest gap got 10 % (or
    SEW_PROGRESS_ABS) smaller within `window`."""
    c = SewClosing(patience=1.0, window=0.15)
    t = np.arange(0.0, 3.0, 0.01)
    # a gap closing steadily from 60 cm at 15 cm/s: 1 cm per 0.067 s, always closing until closed
    assert all(c.closing(ti, max(0.6 - 0.15 * ti, 0.001)) for ti in t[t < 3.9])
    c = SewClosing(patience=1.0, window=0.15)
    # stuck at 2 cm from 0.4 s on: sewing ends at the first check past 1 s
    verdict = [c.closing(ti, max(0.6 - 1.45 * ti, 0.02)) for ti in t]
    assert all(verdict[:100]) and not any(verdict[100:])
    c = SewClosing(patience=1.0, window=0.15)
    # slow but steady in the tail: 10 % every 0.1 s
    assert all(c.closing(ti, 0.05 * 0.9 ** (ti / 0.1)) for ti in t)
    assert SEW_PROGRESS_ABS == pytest.approx(0.01)



def test_a_sew_held_just_open_thins_the_skin_and_sews_on():
    """With sew_thin_skin: past patience, a sew not closing with every gap below SKIN_CLOSE_GAP starts the skin's
    thinning (once) and goes on for the ramp and a progress window; a wider gap, or no skin to
    thin, ends it "not closing" at once."""
    from engine.simulate import SKIN_CLOSE_GAP, Stages

    model = build_model(load_pattern(_two_panels(10.0, 10.0)))
    free = (model.mass > 0).reshape(-1)
    opt = SimOptions(sew_patience=0.3, sew_thin_skin=True)
    dt = 0.01

    def run(gap: float, body, t_end: float = 1.0, opt: SimOptions = opt):
        st = Stages(model, body, opt, free)  # any body: Stages only asks whether there is one
        s = model.state()
        s.t = s.t_stage = 0.0
        while s.stage == "sew" and s.t < t_end:
            s.t += dt
            s.t_stage += dt
            st.after_chunk(s, gap)
        return st, s

    st, s = run(0.5 * SKIN_CLOSE_GAP, object())
    # not closing from 0.3 s (the gap never changed): the skin starts to thin then, and sewing goes
    # on through the ramp (skin_ramp_time) and one more window before it ends
    assert st.skin.t0 == pytest.approx(opt.sew_patience, abs=dt + 1e-9)
    end = st.skin.t0 + opt.skin_ramp_time + opt.sew_progress_window
    assert s.stage == "drape" and s.sew_end == "not closing"
    assert end - 1e-9 <= s.sew_time <= end + dt + 1e-9
    assert st.skin.at(st.skin.t0 + opt.skin_ramp_time) == pytest.approx(opt.skin_drape)
    st, s = run(2.0 * SKIN_CLOSE_GAP, object())  # too wide for the skin to be what holds it
    assert st.skin.t0 is None and s.sew_end == "not closing" and s.sew_time < opt.sew_patience + 2 * dt
    st, s = run(0.5 * SKIN_CLOSE_GAP, None)  # no body: no skin to thin
    assert st.skin.t0 is None and s.sew_end == "not closing" and s.sew_time < opt.sew_patience + 2 * dt
    st, s = run(0.5 * SKIN_CLOSE_GAP, object(), opt=SimOptions(sew_patience=0.3))  # off by default
    assert st.skin.t0 is None and s.sew_end == "not closing" and s.sew_time < opt.sew_patience + 2 * dt


def test_sewing_that_cannot_close_ends_after_patience():
    model = build_model(load_pattern(_two_panels(10.0, 10.0, gap_cm=20.0)))
    pinned = model.mass > 0  # nothing can move: the seam never closes
    opt = SimOptions(sew_patience=0.3, drape_time_max=0.01, drape_time_min=0.0)
    res = simulate(model, None, opt, pinned=pinned)
    # past sew_patience it goes on while the pull is still growing (doubling every cap_doubling_time
    # from its speed cap): it ends once the pull has reached its strain cap
    integ = Integrator(model, None, opt, pinned)
    t_full = opt.cap_doubling_time * math.log2((integ.seams.cap_max / integ.seams.cap).max())
    assert t_full > 0.4
    # (the caps are set at each chunk's start and the stage is judged after it: up to two chunks late)
    assert res.sew_end == "not closing" and t_full <= res.sew_time <= t_full + 2 * opt.chunk * integ.h + 1e-9
    res = simulate(model, None, SimOptions(sew_patience=0.3, drape_time_max=0.01, drape_time_min=0.0,
                                           cap_doubling_time=0.01), pinned=pinned)
    assert res.sew_end == "not closing" and 0.3 <= res.sew_time < 0.32  # at its cap by then
    res = simulate(model, None, SimOptions(sew_patience=0.3, sew_time_max=0.2, drape_time_max=0.01,
                                           drape_time_min=0.0), pinned=pinned)
    assert res.sew_end == "time cap" and 0.2 <= res.sew_time < 0.22


@pytest.mark.parametrize("gap_cm", [0.5, 20.0])
def test_a_near_open_pair_may_pull_as_hard_as_a_welded_pair_holds(gap_cm):
    """Past its strain cap a pull grows on only while its pair is nearer than a cell (NEAR_CELLS),
    to weld_load_factor x the strain cap: what a welded neighbour holds; a far pair stays at the
    strain cap. Sewing waits while such a cap still grows (pulls_growing)."""
    from engine.integrator import NEAR_CELLS, Control

    model = build_model(load_pattern(_two_panels(10.0, 10.0, gap_cm=gap_cm)))
    pinned = model.mass > 0
    opt = SimOptions()
    integ = Integrator(model, None, opt, pinned)
    sa, s = integ.seams, model.state()
    assert (sa.near == NEAR_CELLS * model.pieces[0].grid.cell).all() and 0.005 < sa.near.min() < 0.2
    ctrl = Control(ramp=1.0, grow=2.0 ** 12, gravity=0.0, damping=opt.sew_damping, friction=0.0)
    integ.step(s, 1, ctrl)
    lim = opt.weld_load_factor * sa.cap_max if gap_cm < 1.0 else sa.cap_max
    assert (sa.cap * 2.0 ** 12 > lim).all() and integ.cap == pytest.approx(lim)
    assert not integ.pulls_growing(s)
    integ.step(s, 1, Control(ramp=1.0, grow=1.0, gravity=0.0, damping=opt.sew_damping, friction=0.0))
    assert integ.pulls_growing(s)


def test_seam_lines_push_only_while_draping_against_a_compression_beyond_the_slack():
    """The default seam lines push back against a compression beyond seam_line_push_slack, by at most
    seam_line_push x their cap, only once the drape has started (Stages.control: push); pushing
    while sewing lengthened the drapes (the T-shirt 7,296 steps against 5,376). A clamped pattern
    shrunk 3 % about its centre: every chain link is 3 % short."""
    from engine.integrator import Control
    from engine.simulate import Stages

    model = build_model(load_pattern(_two_panels(10.0, 10.0)))
    opt = SimOptions()
    assert (opt.seam_line_push, opt.seam_line_push_slack, opt.seam_line_push_sew) == (0.25, 0.005, False)
    st, s = Stages(model, None, opt, (model.mass > 0).reshape(-1)), model.state()
    assert not st.control(s).push
    assert Stages(model, None, SimOptions(seam_line_push_sew=True), (model.mass > 0).reshape(-1)).control(s).push
    s.stage = "drape"
    assert st.control(s).push
    lam = {}
    for push in (False, True):
        integ, s = Integrator(model, None, opt, model.mass > 0), model.state()
        c = s.x[model.mass.reshape(-1) > 0].mean(axis=0)
        s.x[:] = c + 0.97 * (s.x - c)
        integ.step(s, 200, Control(ramp=1.0, grow=1.0, gravity=0.0, damping=8.0, friction=0.0, push=push))
        lam[push] = s.lam_chain.copy()
    cap = opt.weld_load_factor * integ.seams.chain_cap
    assert (lam[False] == 0.0).all()
    assert (lam[True] < 0.0).all() and (lam[True] >= -opt.seam_line_push * cap * (1 + 1e-12)).all()


def test_free_space_multipliers_stop_learning_once_the_drape_has_closed_the_seams():
    from engine.simulate import FREE_LEARN_GAP, Stages

    model = build_model(load_pattern(_two_panels(10.0, 10.0)))
    free = (model.mass > 0).reshape(-1)
    opt = SimOptions()
    for body, gravity, learns_after in ((None, False, False), (None, True, True)):
        st = Stages(model, body, SimOptions(free_space_gravity=gravity), free)
        s = model.state()
        assert st.control(s).learn  # sewing: always
        s.stage = "drape"
        st.after_chunk(s, 2 * FREE_LEARN_GAP * opt.weld_tol)
        assert st.control(s).learn  # gaps still closing
        st.after_chunk(s, 0.5 * FREE_LEARN_GAP * opt.weld_tol)
        assert st.control(s).learn is learns_after  # free space without gravity: nothing left to take up
        st.after_chunk(s, 2 * FREE_LEARN_GAP * opt.weld_tol)
        assert st.control(s).learn is learns_after  # and stays so


def test_relative_drape_damping_leaves_the_garments_mean_vertical_motion_undamped():
    """drape_damping_relative: the drape's gravity per chunk gains c V (V the moving particles'
    mass-weighted mean vertical velocity), so that the damping c m (v - V) sums to nothing: a
    garment falling as a whole is not held at g/c. Off, or while sewing, or in free space: plain g."""
    from engine.simulate import Stages

    model = build_model(load_pattern(_two_panels(10.0, 10.0)))
    free = (model.mass > 0).reshape(-1)
    m = model.mass.reshape(-1)
    s = model.state()
    s.v[:, 1] = np.where(np.arange(len(m)) % 2 == 0, -1.0, -0.2)  # mean by mass, not by count
    V = float((m * free) @ s.v[:, 1]) / float(m[free].sum())
    opt = SimOptions(drape_damping_relative=True)
    ball = object()  # Stages only asks whether there is a body (no height band set)
    st = Stages(model, ball, opt, free)
    assert st.control(s).gravity == 0.0  # sewing: no gravity (sew_gravity 0), nothing added
    s.stage = "drape"
    c = st.control(s)
    assert c.gravity == pytest.approx(-opt.gravity + opt.drape_damping * V, rel=1e-12)
    assert float((m * free) @ (c.gravity - c.damping * s.v[:, 1])) == pytest.approx(-opt.gravity * m[free].sum())
    assert Stages(model, ball, SimOptions(), free).control(s).gravity == -opt.gravity
    assert Stages(model, None, opt, free).control(s).gravity == 0.0  # free space: no gravity, nothing added


def test_wall_time_cap_ends_with_the_result_of_where_it_stopped():
    model = build_model(load_pattern(_two_panels(10.0, 10.0, gap_cm=20.0)))
    pinned = model.mass > 0  # nothing moves: without the cap it would sew for sew_patience
    calls = []
    res = simulate(model, None, SimOptions(sew_patience=30.0, sew_time_max=60.0),
                   pinned=pinned, out_of_time=lambda: "CPU-time cap" if calls.append(1) or len(calls) > 3 else "")
    assert not res.converged and res.stop_reason.startswith("CPU-time cap reached at t = ")
    assert "(sew stage, seam gap 200." in res.stop_reason and res.sew_end == "wall-time cap"
    assert res.steps == 3 * SimOptions().chunk and res.seam_gap_max == pytest.approx(0.2, abs=1e-3)
    res = simulate(model, None, SimOptions(wall_cap_s=1e-9), pinned=pinned)
    assert res.stop_reason.startswith("wall-time cap of 1e-09 s reached at t = 0.000 s") and res.steps == 0


@pytest.mark.parametrize("gap_cm", [45.0, 60.0])
def test_far_seams_around_a_body_close(tmp_path, monkeypatch, gap_cm):
    """GarmentCode's placement: a front and a back panel gap_cm apart across a body (a 30 cm
    cylinder), sewn at both sides: the panels wrap around it and every pair welds while sewing."""
    import trimesh

    monkeypatch.setenv("SEAMSIM_CACHE_DIR", str(tmp_path))
    c = trimesh.creation.cylinder(radius=0.15, height=0.6, sections=48)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # axis along y
    body = body_from_arrays(c.vertices, c.faces, name="cylinder")
    w, h, z = 50.0, 30.0, gap_cm / 2
    rect = [[0, 0], [w, 0], [w, h], [0, h]]
    pat = {"units": "cm", "cell_size": 2.0, "fabric": "gray-interlock",
           "pieces": [{"name": "front", "outline": rect, "placement": {"translation": [-w / 2, -h / 2, z]}},
                      {"name": "back", "outline": rect,
                       "placement": {"translation": [w / 2, -h / 2, -z], "rotation_deg": [0, 180, 0]}}],
           "seams": [{"name": "left", "a": {"piece": "front", "from": 0, "to": 3, "dir": "-"},
                      "b": {"piece": "back", "from": 1, "to": 2, "dir": "+"}},
                     {"name": "right", "a": {"piece": "front", "from": 1, "to": 2, "dir": "+"},
                      "b": {"piece": "back", "from": 0, "to": 3, "dir": "-"}}]}
    model = build_model(load_pattern(pat))
    gap0 = np.linalg.norm(model.emb_x0[model.pts.pair_a] - model.emb_x0[model.pts.pair_b], axis=1)
    assert gap0.max() == pytest.approx(gap_cm / 100, abs=1e-3)
    res = simulate(model, body, SimOptions(drape_time_max=0.05, drape_time_min=0.0))
    assert res.sew_end == "all welded" and res.welded.all() and res.sew_time < 1.0
    gap = np.linalg.norm(res.xe[model.pts.pair_a] - res.xe[model.pts.pair_b], axis=1)
    assert gap.max() < 2e-3  # welded pairs still carry the wrap's load (the multipliers take it over while draping)


def test_warm_up_in_background_leaves_nothing_for_the_first_job():
    """A service starts the warm-up when it starts (engine.simulate.warm_up_in_background); a job's
    own warm_up() then waits for nothing (its compile_s is 0)."""
    from engine.simulate import warm_up, warm_up_in_background
    t = warm_up_in_background()
    t.join(600)
    assert not t.is_alive()
    assert warm_up() == 0.0


def test_pairs_learn_above_the_drape_deadband_only_while_draping():
    """Sewing: the pairs learn down to SEAM_DEADBAND (pair_deadband 0); draping: only above
    DRAPE_LEARN_GAP x weld_tol, with a body and in free space."""
    from engine.simulate import DRAPE_LEARN_GAP, WARM_PATTERN, Stages
    model = build_model(load_pattern(WARM_PATTERN))
    free = (model.mass > 0).reshape(-1)
    opt = SimOptions(weld_tol=2e-3)
    stages = Stages(model, None, opt, free)
    s = model.state()
    assert s.stage == "sew" and stages.control(s).pair_deadband == 0.0
    s.stage = "drape"
    assert stages.control(s).pair_deadband == pytest.approx(DRAPE_LEARN_GAP * 2e-3)
    assert DRAPE_LEARN_GAP * opt.weld_tol < opt.weld_tol  # below the gap a pass allows (weld_tol)


def test_learning_rate_is_capped_by_the_damping_while_draping_only():
    """Stages asks for the damped learning rate (integrator.learn_rate) in the drape, not while
    sewing; the Integrator's multiplier step beta follows it."""
    from engine.integrator import Integrator, learn_rate
    from engine.simulate import WARM_PATTERN, Stages
    model = build_model(load_pattern(WARM_PATTERN))
    opt = SimOptions(seam_integral_rate=50.0)
    integ = Integrator(model, None, opt)
    stages = Stages(model, None, opt, integ.free)
    s = model.state()
    assert s.stage == "sew" and not stages.control(s).damped_learning
    s.stage = "drape"
    ctrl = stages.control(s)
    assert ctrl.damped_learning and ctrl.damping == opt.drape_damping
    assert learn_rate(opt.seam_integral_rate, ctrl.damping) == pytest.approx(opt.drape_damping)


def test_eq_span_tells_a_ring_from_a_creep():
    """eq_span (engine.drift.SpanDrift): 5 % of the particles ringing at 27 Hz, 0.15 mm, drift
    ~1.5 cm/s over a 20 ms window but 0.24 cm/s over 0.1 s: only the span's test settles. A creep
    at 1.5 cm/s fails it either way, and so does a swing that the span's ends miss (the
    window's max)."""
    from engine.simulate import Stages

    model = build_model(load_pattern(_two_panels(10.0, 10.0)))
    free = (model.mass > 0).reshape(-1)
    rng = np.random.default_rng(3)
    ring = free & (rng.uniform(size=free.size) < 0.05)
    phase = rng.uniform(0, 2 * np.pi, free.size)

    def run(opt: SimOptions, motion, t_end: float = 1.0) -> bool:
        st, s = Stages(model, object(), opt, free), model.state()  # any body: Stages only asks whether there is one
        base = s.x.copy()
        s.stage, s.t = "drape", 0.0
        s.welded[:] = 1
        while s.t < t_end - 1e-9:
            s.t += 0.0025
            s.t_stage = s.t
            s.x[:] = base + motion(s.t)
            if st.after_chunk(s, 0.0):
                return st.converged
        return False

    def ringing(t):
        d = np.zeros_like(model.state().x)
        d[ring, 2] = 1.5e-4 * np.sin(2 * np.pi * 27.0 * t + phase[ring])
        return d

    def creep(t):
        return np.array([0.015 * t, 0.0, 0.0])

    def swing(t):  # one particle swinging 5 mm at 10 Hz: no drift over exactly 0.1 s
        d = np.zeros_like(model.state().x)
        d[np.nonzero(free)[0][0], 2] = 5e-3 * np.sin(2 * np.pi * 10.0 * t)
        return d

    span, window = SimOptions(eq_span=0.1), SimOptions(eq_span=None)
    assert not run(window, ringing)
    assert run(span, ringing)
    assert not run(span, creep) and not run(window, creep)
    assert not run(span, swing)  # the window's own max bound
    assert run(SimOptions(eq_span=0.1, eq_speed_max=1.0), swing)
