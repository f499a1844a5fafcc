"""engine.bandcontact: an embedded outline point collides with a particle through its ties."""

from __future__ import annotations

import numpy as np

from engine.bandcontact import band_anchors, band_contact


_NO_EX = (np.zeros(4, np.int64), np.zeros(0, np.int64))  # no exclusions (CSR over 3 particles)


def _setup(qz: float):
    """Ties 0, 1 (the point e = 1.5 x1 - 0.5 x0: extrapolated half a cell past tie 1), particle 2
    at height qz above e; one outer pair (1, 2)."""
    x = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.015, 0.0, qz]])
    v = np.zeros((3, 3))
    inv_mass = np.array([1.0, 2.0, 4.0])
    idx = np.array([[1, 0, -1]], np.int64)
    w = np.array([[1.5, -0.5, 0.0]])
    ptr, pts, im_e = band_anchors(idx, w, inv_mass)
    band = (ptr, pts, idx, w, im_e, np.zeros((8, 2), np.int64), np.array([-1, 0, 0, 1], np.int64))
    pairs = np.array([[1, 2]], np.int64)
    state = np.array([1, 1, 0, 0, -1, 0], np.int64)  # one outer pair, first build
    return x, v, inv_mass, idx, w, band, pairs, state


def test_anchor_is_the_largest_weight_live_tie_and_inverse_mass_sums_w2():
    idx = np.array([[0, 1, -1], [2, 1, 0]], np.int64)
    w = np.array([[0.3, 0.7, 0.0], [0.6, 0.2, 0.2]])
    ptr, pts, im_e = band_anchors(idx, w, np.array([1.0, 1.0, 0.0]))  # particle 2 pinned
    assert list(ptr) == [0, 0, 2, 2] and list(pts) == [0, 1]  # both on particle 1 (point 1: not the pinned 2)
    assert np.allclose(im_e, [0.3 ** 2 + 0.7 ** 2, 0.2 ** 2 + 0.2 ** 2])


def test_point_inside_r_is_pushed_to_r_and_momentum_is_kept():
    r = 0.008
    x, v, im, idx, w, band, pairs, state = _setup(0.004)
    m = 1.0 / im
    p0 = (m[:, None] * x).sum(axis=0)
    hits = band_contact(x, v, 1e-3, im, pairs, state, r, 0.25 * r, r, 100.0, *_NO_EX, band)
    assert hits == 1 and band[6][1] == 1  # one candidate, pushed
    e = w[0, 0] * x[1] + w[0, 1] * x[0]
    assert abs(np.linalg.norm(e - x[2]) - r) < 1e-12
    assert np.allclose((m[:, None] * x).sum(axis=0), p0, atol=1e-15)


def test_velocity_only_keeps_a_point_inside_r_where_it_is_and_stops_its_approach():
    """BAND_PUSH off (band state [3] = 0): nothing moves, the approaching normal velocity goes."""
    r = 0.008
    x, v, im, idx, w, band, pairs, state = _setup(0.004)
    band[6][3] = 0
    v[2, 2] = -1.0  # the particle comes down onto the point
    x0 = x.copy()
    assert band_contact(x, v, 1e-3, im, pairs, state, r, 0.25 * r, r, 100.0, *_NO_EX, band) == 0
    assert np.array_equal(x, x0)
    e_v = w[0, 0] * v[1] + w[0, 1] * v[0]
    assert abs((v[2] - e_v)[2]) < 1e-12 and v[2, 2] < 0.0  # relative normal velocity 0, both move down


def test_point_far_or_a_tie_is_not_touched():
    r = 0.008
    x, v, im, idx, w, band, pairs, state = _setup(0.05)  # beyond the search radius at the build
    x0 = x.copy()
    assert band_contact(x, v, 1e-3, im, pairs, state, r, 0.25 * r, r, 100.0, *_NO_EX, band) == 0
    assert band[6][1] == 0 and np.array_equal(x, x0)
    x, v, im, idx, w, band, _, state = _setup(0.004)
    tie_pair = np.array([[1, 0]], np.int64)  # the anchor's pair with the point's other tie
    x0 = x.copy()
    assert band_contact(x, v, 1e-3, im, tie_pair, state, r, 0.25 * r, r, 100.0, *_NO_EX, band) == 0
    assert np.array_equal(x, x0)


def test_with_tie_exclusion_a_particle_excluded_from_any_tie_is_not_a_candidate():
    r = 0.008
    x, v, im, idx, w, band, pairs, state = _setup(0.004)
    ex = (np.array([0, 1, 1, 2], np.int64), np.array([2, 0], np.int64))  # 0 <-> 2 excluded (not the anchor 1)
    band[6][2] = 1  # TIE_EXCLUSION
    x0 = x.copy()
    assert band_contact(x, v, 1e-3, im, pairs, state, r, 0.25 * r, r, 100.0, *ex, band) == 0
    assert band[6][1] == 0 and np.array_equal(x, x0)
    band = band[:6] + (np.array([-1, 0, 0, 1], np.int64),)  # anchor's exclusions only (the default)
    assert band_contact(x, v, 1e-3, im, pairs, state, r, 0.25 * r, r, 100.0, *ex, band) == 1


def test_sew_only_band_contact_is_dropped_when_the_drape_starts():
    """SimOptions.self_contact_band_sew_only: the band's points collide while sewing, and from the
    first chunk of the drape the step gets the empty band group (nothing to resolve)."""
    from engine.integrator import Control, Integrator
    from engine.model import build_model
    from engine.options import SimOptions
    from engine.pattern import load_pattern
    from pattern_util import stub_pattern
    model = build_model(load_pattern(stub_pattern()))
    opt = SimOptions(self_contact_band=True, self_contact_band_sew_only=True)
    integ = Integrator(model, None, opt)
    assert len(integ.selfc[-1][1]) > 0  # points to collide while sewing
    state = model.state()
    integ.step(state, 2, Control(0.0, 1.0, 0.0, 0.0, 0.0))
    assert len(integ.selfc[-1][1]) > 0
    state.stage = "drape"
    integ.step(state, 2, Control(0.0, 1.0, 0.0, 0.0, 0.0))
    assert len(integ.selfc[-1][1]) == 0
    on = Integrator(model, None, SimOptions(self_contact_band=True))
    state = model.state()
    state.stage = "drape"
    on.step(state, 2, Control(0.0, 1.0, 0.0, 0.0, 0.0))
    assert len(on.selfc[-1][1]) > 0  # without sew_only: the whole run
