"""The step kernels: leapfrog's energy behaviour and order, and the two force kernels agreeing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import kernels
from engine.step import grid_group, grid_only, run_steps


def _oscillator(h: float, n: int, damping: float = 0.0, k: float = 10.0, m: float = 1e-3, a: float = 1e-3,
                half_step_start: bool = False, kinetic: bool = False, rest_start: bool = False):
    """One x-link between a pinned node and a free one: a harmonic oscillator, via the real kernels."""
    H, W = 1, 2
    b = 0.01
    rest = np.full((H, W), b)
    z = np.zeros((H, W))
    kx = z.copy()
    kx[0, 0] = k
    x = np.zeros((H, W, 3))
    x[0, 1, 0] = b + a
    v = np.zeros((H, W, 3))
    w = math.sqrt(k / m)
    if half_step_start:  # leapfrog's V_0 is the velocity at t = -h/2
        v[0, 1, 0] = a * w * math.sin(w * h / 2)
    if rest_start:  # at rest at t = 0, leapfrog's way: V_{1/2} = h/2 a(r_0)
        v[0, 1, 0] = h / 2 * w * w * a
    inv_mass = np.array([0.0, 1.0 / m])
    # the engine's step loop on a bare grid, tracing the free node: (x, v) after every step
    trace = np.empty((n, 6))
    grid = grid_group(rest, kx, z, z, z, z, z, kernels.full_spans(H, W))
    xf, vf = x.reshape(-1, 3), v.reshape(-1, 3)
    x_start, v_start = xf[1].copy(), vf[1].copy()
    run_steps(n, *grid_only(xf, vf, grid, inv_mass, h, damping, kinetic), None, None, None, (1, trace))
    xs, vs = trace[:, 0] - b, trace[:, 3]
    # energy of (r_n, V_n), the state before step n: the link's 1/2 k (l - b)^2 plus 1/2 m V^2
    xn = np.vstack([x_start, trace[:-1, :3]])
    vn = np.vstack([v_start, trace[:-1, 3:]])
    es = 0.5 * k * (np.linalg.norm(xn, axis=1) - b) ** 2 + 0.5 * m * (vn ** 2).sum(axis=1)
    return xs, vs, es, w


def test_undamped_energy_bounded_over_1e5_steps():
    h = 0.1 / 100.0  # omega = 100 rad/s: h omega = 0.1
    xs, vs, es, w = _oscillator(h, 100_000)
    e0 = 0.5 * 10.0 * 1e-6
    # symplectic: the energy oscillates by O(h omega) but does not drift
    assert np.abs(es / e0 - 1).max() < 0.1
    first, last = es[:10_000], es[-10_000:]
    assert abs(last.mean() - first.mean()) / e0 < 1e-3


def test_damped_energy_decays():
    h = 1e-3
    xs, vs, es, w = _oscillator(h, 20_000, damping=5.0)
    assert es[-1] < 1e-3 * es[0]
    # decays monotonically when sampled once per period
    per = int(round(2 * math.pi / w / h))
    assert np.all(np.diff(es[::per][:30]) < 0)


@pytest.mark.parametrize("h_omega, rests", [(0.1, True), (1.0, False), (1.8, True)])
def test_kinetic_damping_restarts_from_rest_without_growth(h_omega, rests):
    """Kinetic damping zeroes the velocity once the kinetic energy has passed a peak and the next
    step starts from rest with half a velocity step: the amplitude never grows, even at h omega =
    1.8, where the peak comes every other step (with a full first step, x_{n+1} = (1 - (h omega)^2) x_n
    = -2.24 x_n: the blow-up this guards against). A slow mode comes to rest within a period; at
    h omega = 1 (60 degrees a step) the peak is seen one step late, at the turning point, and the
    undamped oscillator keeps its amplitude (no growth: damping or the other modes end it)."""
    w = 100.0
    h = h_omega / w
    n = int(3 * 2 * math.pi / w / h) + 20
    xs, vs, es, _ = _oscillator(h, n, kinetic=True, rest_start=True)
    assert np.abs(xs).max() <= 1e-3 * (1 + 1e-12)
    if rests:
        assert abs(xs[-1]) < 1e-6 and es[-1] < 1e-6 * es[0]
    # undamped, it would still swing at full amplitude
    xs0, _, _, _ = _oscillator(h, n, rest_start=True)
    assert np.abs(xs0[-20:]).max() > 0.5e-3


def test_half_step_velocity_is_second_order():
    """V_{n+1} approximates v(t_n + h/2): the error falls 4x when h halves.

    (Started as leapfrog is meant to be, with V_0 = v(-h/2); from V_0 = v(0) the start costs O(h).)
    """
    T = 0.05
    errs = []
    for h in (2e-4, 1e-4, 5e-5):
        n = int(round(T / h))
        xs, vs, es, w = _oscillator(h, n, half_step_start=True)
        t_half = (np.arange(n) + 0.5) * h
        exact = -1e-3 * w * np.sin(w * t_half)
        errs.append(np.abs(vs - exact).max())
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 3.5 < r1 < 4.5 and 3.5 < r2 < 4.5, errs


def test_reference_and_soa_kernels_agree():
    rng = np.random.default_rng(1)
    H, W = 9, 13
    mask = rng.random((H, W)) > 0.1
    x = np.zeros((H, W, 3))
    x[..., 0] = np.arange(W)[None] * 0.01
    x[..., 1] = np.arange(H)[:, None] * 0.01
    x += rng.normal(0, 1e-3, x.shape)
    v = rng.normal(0, 1, (H, W, 3))
    rest = np.where(mask, 0.01, 0.0)
    ks = [rng.random((H, W)) for _ in range(6)]
    kx, ky, kd1, kd2, kbx, kby = ks
    kx[:, -1] = 0
    kx[:, :-1] *= mask[:, :-1] & mask[:, 1:]
    ky[-1] = 0
    ky[:-1] *= mask[:-1] & mask[1:]
    kd1[-1], kd1[:, -1] = 0, 0
    kd1[:-1, :-1] *= mask[:-1, :-1] & mask[1:, 1:]
    kd2[-1], kd2[:, 0] = 0, 0
    kd2[:-1, 1:] *= mask[:-1, 1:] & mask[1:, :-1]
    kbx[:, 0], kbx[:, -1] = 0, 0
    kbx[:, 1:-1] *= mask[:, :-2] & mask[:, 1:-1] & mask[:, 2:]
    kby[0], kby[-1] = 0, 0
    kby[1:-1] *= mask[:-2] & mask[1:-1] & mask[2:]
    area = np.full((H, W), 1e-4)
    f1, f2 = np.zeros((H, W, 3)), np.zeros((H, W, 3))
    e = np.zeros(H)
    XS, FB = np.zeros((4, H + 2, W + 2)), kernels.force_scratch(H, W)
    e1 = kernels.grid_forces(x, v, rest, kx, ky, kd1, kd2, kbx, kby, area, 0.0, f1, e)
    kernels.grid_forces_soa(x, rest, kx, ky, kd1, kd2, kbx, kby, f2, XS, FB, *kernels.full_spans(H, W))
    # walking only the live runs of each row gives the same forces bit for bit (dead nodes stay 0)
    ptr, runs = kernels.row_spans(mask)
    assert len(ptr) == H + 1 and (runs[:, 1] > runs[:, 0]).all()
    walked = np.zeros_like(mask)
    for i in range(H):
        for j0, j1 in runs[ptr[i]:ptr[i + 1]]:
            walked[i, j0:j1] = True
    assert np.array_equal(walked, mask)
    f3, XS3, FB3 = np.zeros((H, W, 3)), np.zeros((4, H + 2, W + 2)), kernels.force_scratch(H, W)
    kernels.grid_forces_soa(x, rest, kx, ky, kd1, kd2, kbx, kby, f3, XS3, FB3, ptr, runs)
    assert np.array_equal(f3, np.where(mask[..., None], f2, 0.0))
    # the rows split into 1 .. H blocks (one per thread in a step), over stale row buffers: the same
    # forces bit for bit, so a run's result does not depend on its thread count
    for blocks in (1, 2, 3, 5, H):
        fb, FBb = np.zeros((H, W, 3)), kernels.force_scratch(H, W, blocks)
        FBb[:] = 7.0
        kernels.grid_forces_soa(x, rest, kx, ky, kd1, kd2, kbx, kby, fb, np.zeros((4, H + 2, W + 2)), FBb, ptr, runs,
                                True, blocks)
        assert np.array_equal(fb, f3), blocks
        # again on the buffers that call left (marked clean: not zeroed whole), same split and one block
        assert (FBb[:, 3, 0, 0] == kernels.FB_CLEAN).all() and not FBb[:, :3].any()
        for again in (blocks, 1):
            fb[:] = 0.0
            kernels.grid_forces_soa(x, rest, kx, ky, kd1, kd2, kbx, kby, fb, np.zeros((4, H + 2, W + 2)), FBb, ptr,
                                    runs, True, again)
            assert np.array_equal(fb, f3), (blocks, again)
    assert e1 == pytest.approx(kernels.grid_energy(x, rest, kx, ky, kd1, kd2, kbx, kby), rel=1e-12)
    np.testing.assert_allclose(f1, f2, atol=1e-15)
    # internal forces sum to zero (Newton's third law)
    np.testing.assert_allclose(f2[mask].sum(axis=0), 0.0, atol=1e-14)
    # air drag: the reference adds it on the spot; the step applies it in leapfrog with the normals
    # from grid_normals: the same force
    fd = np.zeros((H, W, 3))
    kernels.grid_forces(x, v, rest, kx, ky, kd1, kd2, kbx, kby, area, 0.7, fd, e)
    normals = np.zeros((H, W, 3))
    kernels.grid_normals(XS, normals, *kernels.full_spans(H, W))
    # on the live runs only: the same normals there, the other nodes left as they were (0)
    normals_runs = np.zeros((H, W, 3))
    kernels.grid_normals(XS3, normals_runs, ptr, runs)
    assert np.array_equal(normals_runs, np.where(mask[..., None], normals, 0.0))
    assert (np.linalg.norm(normals[mask], axis=1) > 0.99).any()
    vn = (v * normals).sum(axis=-1)
    f_air = -0.7 * area[..., None] * (np.abs(vn) * vn)[..., None] * normals
    live = rest > 0
    np.testing.assert_allclose((fd - f1)[live], f_air[live], atol=1e-14)


def test_leapfrog_on_the_live_runs_moves_what_the_whole_grid_moves():
    """leapfrog over row_spans(live) gives the update of the whole-grid walk bit for bit (dead and
    pinned particles stay put), the same max speed, and a NaN speed still comes back as NaN."""
    rng = np.random.default_rng(3)
    H, W = 7, 11
    N = H * W
    live = rng.random((H, W)) > 0.3
    inv_mass = np.where(live, rng.uniform(50.0, 200.0, (H, W)), 0.0).reshape(N)
    inv_mass[np.flatnonzero(live)[:3]] = 0.0  # pinned
    x0, v0, f = rng.normal(size=(N, 3)), rng.normal(size=(N, 3)), rng.normal(size=(N, 3))
    normals = rng.normal(size=(N, 3))
    drag, gscale = rng.uniform(0, 1e-3, N), rng.uniform(0.5, 1.0, N)
    out = []
    for spans in (kernels.full_spans(1, N), kernels.row_spans(live)):
        x, v, speed2 = x0.copy(), v0.copy(), np.zeros(N)
        vmax = kernels.leapfrog(x, v, f, inv_mass, 0.1, -9.8, 0.2, 3.0, 1e-3, speed2, normals, drag, gscale, 5e-4,
                                *spans)
        out.append((x, v, vmax))
    (xa, va, ma), (xb, vb, mb) = out
    assert np.array_equal(xa, xb) and np.array_equal(va, vb) and ma == mb
    moved = (xa != x0).any(axis=1)
    assert np.array_equal(moved, inv_mass > 0)
    assert ma == pytest.approx(np.sqrt((va[inv_mass > 0] ** 2).sum(axis=1).max()), rel=1e-15)
    v_nan = v0.copy()
    v_nan[np.flatnonzero(inv_mass > 0)[5], 1] = np.nan
    assert math.isnan(kernels.leapfrog(x0.copy(), v_nan, f, inv_mass, 0.0, 0.0, 0.0, 0.0, 1e-3, np.zeros(N), normals,
                                       drag, gscale, 1e-3, *kernels.row_spans(live)))


def _learning_pair_amplitude(rate: float, damping: float, seconds: float = 1.5) -> float:
    """A welded seam pair whose spring is the only stiffness (phi = 1): particle 0 pinned, particle 1
    1 mm away, stepped by the engine's own seam_forces (multiplier learning) and leapfrog; returns the
    largest gap over the last 0.2 s."""
    m, k, h = 1e-3, 100.0, 1e-4  # omega = 316 rad/s, h omega = 0.03
    x = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0]])
    v = np.zeros((2, 3))
    inv_mass = np.array([0.0, 1.0 / m])
    idx = np.array([[0, -1], [1, -1]], np.int64)
    w = np.array([[1.0, 0.0], [1.0, 0.0]])
    idx.flags.writeable = w.flags.writeable = False  # as the Model's embedding: the run's compiled kernel
    xe, f, speed2, normals = np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), np.zeros((2, 3))
    pa, pb = np.array([0], np.int64), np.array([1], np.int64)
    welded, lam = np.ones(1, np.uint8), np.zeros((1, 3))
    e0 = np.zeros(0, np.int64)
    z = np.zeros(0)
    n = int(seconds / h)
    gaps = np.zeros(n)
    for s in range(n):
        f[:] = 0.0
        kernels.seam_forces(x, idx, w, xe, pa, pb, np.array([k]), np.array([1e9]), 1e-3, welded, e0, e0, z, z, f,
                            lam, z, z, np.array([1e9]), z, rate * h, False, 0.0, np.zeros((1, 3)),
                            np.zeros(1, np.uint8), True)
        kernels.leapfrog(x, v, f, inv_mass, 0.0, 0.0, 0.0, damping, h, speed2, normals, np.zeros(2), np.ones(2), h,
                         *kernels.full_spans(1, 2))
        gaps[s] = np.linalg.norm(x[1] - x[0])
    return float(gaps[-int(0.2 / h):].max())


@pytest.mark.parametrize("gap_mm, pair_deadband_mm, learns, lam_cap", [(0.3, 0.0, True, 1e9), (0.3, 0.5, False, 1e9),
                                                                       (0.7, 0.5, True, 1e9), (0.03, 0.0, False, 1e9),
                                                                       (0.7, 0.5, False, -1e9)])
def test_pair_multiplier_learns_only_above_the_larger_deadband(gap_mm, pair_deadband_mm, learns, lam_cap):
    """One welded pair at a fixed gap: its multiplier grows by beta k d per call above
    max(deadband, pair_deadband) (SEAM_DEADBAND 0.05 mm here), and is left alone below it, or
    when its cap is negative (frozen by engine.windup)."""
    from engine.step import SEAM_DEADBAND
    k, beta = 100.0, 1e-3
    x = np.array([[0.0, 0.0, 0.0], [gap_mm * 1e-3, 0.0, 0.0]])
    idx = np.array([[0, -1], [1, -1]], np.int64)
    w = np.array([[1.0, 0.0], [1.0, 0.0]])
    idx.flags.writeable = w.flags.writeable = False
    xe, f = np.zeros((2, 3)), np.zeros((2, 3))
    welded, lam = np.ones(1, np.uint8), np.zeros((1, 3))
    e0, z = np.zeros(0, np.int64), np.zeros(0)
    kernels.seam_forces(x, idx, w, xe, np.array([0], np.int64), np.array([1], np.int64), np.array([k]),
                        np.array([1e9]), 1e-3, welded, e0, e0, z, z, f, lam, z, z, np.array([lam_cap]), z, beta, False,
                        SEAM_DEADBAND, np.zeros((1, 3)), np.zeros(1, np.uint8), True, pair_deadband_mm * 1e-3)
    expected = beta * k * gap_mm * 1e-3 if learns else 0.0
    assert lam[0, 0] == pytest.approx(expected, abs=1e-15) and lam[0, 1] == lam[0, 2] == 0.0


@pytest.mark.parametrize("lam0, learns", [(-0.02, True), (0.02, False), (0.0, False)])
def test_inside_the_drape_band_only_an_overshoot_is_learnt(lam0, learns):
    """A welded pair 0.3 mm apart inside the drape's 0.5 mm band: a multiplier pulling the other
    way (the pair has overshot: separation against lam, s033's centre back after the side seams'
    hoop load went) shrinks by beta k d per call; one pulling along the separation (held open) or
    none is left alone (the band's reason: no windup)."""
    from engine.step import SEAM_DEADBAND
    k, beta, gap = 100.0, 1e-3, 0.3e-3
    x = np.array([[0.0, 0.0, 0.0], [gap, 0.0, 0.0]])
    idx = np.array([[0, -1], [1, -1]], np.int64)
    w = np.array([[1.0, 0.0], [1.0, 0.0]])
    xe, f = np.zeros((2, 3)), np.zeros((2, 3))
    welded, lam = np.ones(1, np.uint8), np.array([[lam0, 0.0, 0.0]])
    e0, z = np.zeros(0, np.int64), np.zeros(0)
    kernels.seam_forces(x, idx, w, xe, np.array([0], np.int64), np.array([1], np.int64), np.array([k]),
                        np.array([1e9]), 1e-3, welded, e0, e0, z, z, f, lam, z, z, np.array([1e9]), z, beta, False,
                        SEAM_DEADBAND, np.zeros((1, 3)), np.zeros(1, np.uint8), True, 0.5e-3)
    expected = lam0 + (beta * k * gap if learns else 0.0)
    assert lam[0, 0] == pytest.approx(expected, abs=1e-15) and abs(lam[0, 0]) <= abs(lam0)


def test_seam_learning_faster_than_damping_grows_and_the_cap_keeps_it_damped():
    """Integral feedback lam' = r k d on a seam-only mode is a negative damping r M: with r above
    the damping rate c the pair rings up (s002's cuff corner), below it (learn_rate: r <= c) it does not."""
    from engine.integrator import learn_rate
    c = 2.0
    assert learn_rate(10.0, c) == pytest.approx(c) and learn_rate(1.0, 8.0) == 1.0
    assert _learning_pair_amplitude(10.0, c) > 5e-3  # grew from 1 mm (e^(4/s * 1.5 s) ~ 400 x before the cap)
    assert _learning_pair_amplitude(0.9 * c, c) < 1e-3  # r < c: never grows (decays, slowly: r near c)
    assert _learning_pair_amplitude(0.0, c) < 0.3e-3  # the damping alone: e^(-c/2 * 1.5 s)


def test_chain_push_learns_only_beyond_the_compression_slack():
    """kernels._chain_error: a link's multiplier learns d - rest while pulling or long, d - (1 - slack)
    rest while pushing, nothing inside the slack at lam = 0; slack 0 is d - rest everywhere."""
    from engine.kernels import _chain_error

    rest, slack = 0.01, 0.008
    assert _chain_error(0.0102, rest, 0.0, slack) == pytest.approx(0.0002)  # long: learn to pull
    assert _chain_error(0.0098, rest, 0.1, slack) == pytest.approx(-0.0002)  # pulling: unlearn toward rest
    assert _chain_error(0.00995, rest, 0.0, slack) == 0.0  # 0.5 % short, inside the slack: nothing
    assert _chain_error(0.0098, rest, 0.0, slack) == pytest.approx(-0.00012)  # 2 % short: push past 0.8 %
    assert _chain_error(0.00995, rest, -0.1, slack) == pytest.approx(0.00003)  # pushing, back in: unlearn
    for d, lam in ((0.0102, 0.0), (0.0098, 0.1), (0.00995, 0.0), (0.0098, -0.1)):
        assert _chain_error(d, rest, lam, 0.0) == d - rest


def test_grid_blocks_split_the_live_nodes_evenly():
    """kernels._block_start: contiguous blocks covering every row once, each with ~1/nb of the live
    nodes (give or take two rows) even when they crowd into a few rows (an even split of rows gave
    one thread most of them)."""
    H, W = 40, 50
    live = np.zeros((H, W), bool)
    live[:10, :] = True  # a wide piece in the first rows, a narrow one below
    live[10:, 20:25] = True
    ptr, runs = kernels.row_spans(live)
    per_row = live.sum(axis=1)
    for nb in (1, 2, 3, 7):
        starts = [kernels._block_start.py_func(ptr, runs, b, nb) for b in range(nb + 1)]
        assert starts[0] == 0 and starts[-1] == H and starts == sorted(starts)
        work = np.array([per_row[a:b].sum() + kernels.ROW_COST * (b - a) for a, b in zip(starts, starts[1:])])
        assert work.max() - work.min() <= 2 * (per_row.max() + kernels.ROW_COST), (nb, work)  # within 2 rows
    halves = [per_row[:H // 2].sum(), per_row[H // 2:].sum()]
    assert max(halves) > 0.8 * per_row.sum()  # what the even split of rows would have given


def test_widened_runs_stay_inside_the_row_and_cover_the_runs():
    """kernels._lo/_hi widen a run to multiples of LANES, never past the row's end."""
    runs = np.array([[0, 3], [5, 6], [9, 13], [14, 17]], np.uint64)
    got = [(int(kernels._lo.py_func(runs, r)), int(kernels._hi.py_func(runs, r, 17))) for r in range(4)]
    assert got == [(0, 4), (4, 8), (8, 16), (12, 17)]
