"""engine/seamhinge.py: bending across welded seams (SimOptions.seam_bending)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import geom_of, pattern, rect, seam, side
from engine.integrator import seam_arrays, stiffness_bound
from engine.kernels import embedded_positions
from engine.model import build_model
from engine.options import SimOptions
from engine.seamhinge import hinge_forces
from engine.stepbound import Stiffness, max_eigenvalue

SEAM_X = 0.20  # m: the seam line, front's right edge = back's left edge (the sheet laid flat)


@pytest.fixture(scope="module")
def sheet():
    """Front and back 20 x 30 cm, 1 cm cells, sewn along x = 20 cm, laid out as one flat sheet."""
    d = pattern([rect("front", 20, 30), rect("back", 20, 30, placement={"translation": [20, 0, 0]})],
                [seam("side", side("front", 1, 2, "+"), side("back", 0, 3, "-"))], cell_size=1.0)
    return build_model(geom_of(d))


def _forces(m, x, welded=None, open_deg=180.0, rest="flat", group=None):
    """(f, energy) of the hinges at x; group: a hinge group to reuse (its weld-time rest kept)."""
    N = m.H * m.W
    xe = np.zeros((len(m.pts.uv), 3))
    embedded_positions(x, m.emb.idx, m.emb.w, xe)
    f = np.zeros((N, 3))
    P = len(m.pts.pair_a)
    welded = np.ones(P, np.uint8) if welded is None else welded
    group = m.seam_hinges.scaled(1.0, open_deg, rest, P) if group is None else group
    e = hinge_forces(x, f, xe, m.emb.idx, m.emb.w, m.pts.pair_a, m.pts.pair_b, welded, *group)
    return f, e


def _folded(m, angle_deg):
    """The back piece turned about the seam line by angle_deg (180: folded shut onto the front)."""
    N = m.H * m.W
    x = m.x0.reshape(N, 3).copy()
    back = m.piece_id.reshape(N) == 1
    t = np.radians(angle_deg)
    r = x[back, 0] - SEAM_X
    x[back, 0] = SEAM_X + r * np.cos(t)
    x[back, 2] = r * np.sin(t)
    return x, back, r, t


def test_hinges_cover_the_seam(sheet):
    h = sheet.seam_hinges
    P = len(sheet.pts.pair_a)
    assert len(h.pair) >= P - 2  # only pairs at the corners may lack a whole inward cell
    # 1 cm cells, R_s ~ 1 cm, inward 1 cell: k = B R_s / b^3 = the grid's own kb = B / b^2
    kb = sheet.pieces[0].lattice.kb_weft
    assert np.allclose(h.k, kb * sheet.pts.seam_Rs[0] / 0.01, rtol=1e-9)
    assert np.allclose(h.w.sum(axis=1), 1.0) and (h.w >= -1e-12).all()


def test_flat_sewn_sheet_has_no_force(sheet):
    f, e = _forces(sheet, sheet.x0.reshape(-1, 3).copy())
    assert np.abs(f).max() < 1e-12 and e < 1e-20


def test_folded_seam_is_pushed_open(sheet):
    energies = []
    for angle in (45, 120, 170):
        x, back, r, t = _folded(sheet, angle)
        f, e = _forces(sheet, x)
        energies.append(e)
        # power of the force along the motion that opens the fold (the angle shrinking): positive
        opening = np.zeros((int(back.sum()), 3))
        opening[:, 0], opening[:, 2] = r * np.sin(t), -r * np.cos(t)
        assert float(np.sum(f[back] * opening)) > 0.0
    assert 0.0 < energies[0] < energies[1] < energies[2]


def test_forces_are_internal_and_gradient(sheet):
    x, *_ = _folded(sheet, 150)
    x += np.random.default_rng(3).normal(0, 1e-3, x.shape) * (sheet.mass.reshape(-1, 1) > 0)
    f, e = _forces(sheet, x)
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * max(1.0, np.abs(f).max())
    # f = -dE/dx: a small move along f lowers the energy by |f|^2 eps to first order
    eps = 1e-7
    _, e2 = _forces(sheet, x + eps * f)
    assert e2 == pytest.approx(e - eps * float(np.sum(f * f)), rel=1e-3)


def test_open_pairs_have_no_hinge(sheet):
    x, *_ = _folded(sheet, 170)
    f, e = _forces(sheet, x, welded=np.zeros(len(sheet.pts.pair_a), np.uint8))
    assert e == 0.0 and not f.any()


def test_step_bound_includes_hinges(sheet):
    off = seam_arrays(sheet, SimOptions())
    on = seam_arrays(sheet, SimOptions(seam_bending=50.0))
    assert off.hinges is None and on.hinges is not None
    lam_off, lam_on = stiffness_bound(sheet, off), stiffness_bound(sheet, on)
    touched = np.unique(sheet.seam_hinges.idx[sheet.seam_hinges.w > 1e-6])
    assert (lam_on >= lam_off).all() and (lam_on[touched] > lam_off[touched]).all()
    inv_mass = sheet.inv_mass.reshape(-1)
    x = sheet.x0.reshape(-1, 3)
    assert max_eigenvalue(Stiffness(sheet, x, on), inv_mass) > max_eigenvalue(Stiffness(sheet, x, off), inv_mass)


def test_integrator_carries_the_option(sheet):
    from engine.integrator import Integrator
    off = Integrator(sheet, None, SimOptions())
    on = Integrator(sheet, None, SimOptions(seam_bending=2.0))
    assert len(off.seam_group[-1][0]) == 0 and "seam_bending" not in off.passes
    assert np.allclose(on.seam_group[-1][3], 2.0 * sheet.seam_hinges.k) and "seam_bending" in on.passes


def test_one_sided_hinge_leaves_open_seams_alone(sheet):
    """seam_bending_open = 90: no force on a seam open wider than 90 degrees, a restoring one sharper."""
    for fold, acts in ((60, False), (80, False), (120, True), (170, True)):  # fold 120: 60 deg between the sides
        x, back, r, t = _folded(sheet, fold)
        f, e = _forces(sheet, x, open_deg=90.0)
        assert (e > 0.0) == acts and bool(np.abs(f).max() > 0.0) == acts
    x += np.random.default_rng(5).normal(0, 1e-3, x.shape) * (sheet.mass.reshape(-1, 1) > 0)
    f, e = _forces(sheet, x, open_deg=90.0)
    eps = 1e-7
    _, e2 = _forces(sheet, x + eps * f, open_deg=90.0)
    assert e2 == pytest.approx(e - eps * float(np.sum(f * f)), rel=1e-3)


def _opening_power(f, back, r, t):
    """Power of f along the motion that opens the fold (the angle shrinking): > 0 pushes it open."""
    opening = np.zeros((int(back.sum()), 3))
    opening[:, 0], opening[:, 2] = r * np.sin(t), -r * np.cos(t)
    return float(np.sum(f[back] * opening))


def _welded_at(m, fold, rest):
    """A hinge group whose pairs welded with the seam folded by `fold` degrees (the rest recorded)."""
    group = m.seam_hinges.scaled(1.0, 180.0, rest, len(m.pts.pair_a))
    x, *_ = _folded(m, fold)
    _forces(m, x, group=group)
    return group


def test_weld_rest_is_recorded_once(sheet):
    """The rest is |L| the first time a pair is seen welded, and stays: 2 d cos(open / 2) for a fold."""
    P = len(sheet.pts.pair_a)
    group = sheet.seam_hinges.scaled(1.0, 180.0, "weld_fold", P)
    rest = group[5]
    assert rest.shape == (P,) and (rest == -1.0).all()
    welded = np.zeros(P, np.uint8)
    welded[sheet.seam_hinges.pair[: len(sheet.seam_hinges.pair) // 2]] = 1
    x, *_ = _folded(sheet, 120)
    _forces(sheet, x, welded=welded, group=group)
    seen = sheet.seam_hinges.pair[: len(sheet.seam_hinges.pair) // 2]
    d = sheet.seam_hinges.d[: len(seen)]
    assert np.allclose(rest[seen], 2 * d * np.cos(np.radians(60) / 2), rtol=1e-6)
    assert (np.delete(rest, seen) == -1.0).all()
    x, *_ = _folded(sheet, 30)
    _forces(sheet, x, group=group)
    assert np.allclose(rest[seen], 2 * d * np.cos(np.radians(60) / 2), rtol=1e-6)  # kept
    assert np.allclose(np.delete(rest, seen)[np.isin(np.delete(np.arange(P), seen), sheet.seam_hinges.pair)],
                       2 * sheet.seam_hinges.d[len(seen):] * np.cos(np.radians(150) / 2), rtol=1e-6)


def test_weld_fold_resists_only_folding_sharper(sheet):
    """Welded folded by 90 degrees: no force there or opener, a push back open when folded further."""
    for fold, acts in ((90, False), (60, False), (10, False), (120, True), (170, True)):
        group = _welded_at(sheet, 90, "weld_fold")
        x, back, r, t = _folded(sheet, fold)
        f, e = _forces(sheet, x, group=group)
        assert (e > 0.0) == acts and bool(np.abs(f).max() > 0.0) == acts
        if acts:
            assert _opening_power(f, back, r, t) > 0.0
    # flat rest (round 1) at the same fold 60 pushes it open: the weld rest leaves a seam its garment holds bent
    x, back, r, t = _folded(sheet, 60)
    f, e = _forces(sheet, x)
    assert e > 0.0 and _opening_power(f, back, r, t) > 0.0


def test_weld_rest_two_sided_returns_to_the_weld_fold(sheet):
    """rest = weld: opened wider than at the weld it folds back, folded sharper it opens; a gradient."""
    for fold, sign in ((90, 0.0), (40, -1.0), (140, 1.0)):
        group = _welded_at(sheet, 90, "weld")
        x, back, r, t = _folded(sheet, fold)
        f, e = _forces(sheet, x, group=group)
        if sign == 0.0:
            assert e < 1e-20 and np.abs(f).max() < 1e-9
        else:
            assert e > 0.0 and np.sign(_opening_power(f, back, r, t)) == sign
    for rest in ("weld", "weld_fold"):
        group = _welded_at(sheet, 90, rest)
        x, *_ = _folded(sheet, 130)
        x += np.random.default_rng(7).normal(0, 1e-3, x.shape) * (sheet.mass.reshape(-1, 1) > 0)
        f, e = _forces(sheet, x, group=group)
        assert np.abs(f.sum(axis=0)).max() < 1e-12 * max(1.0, np.abs(f).max())
        eps = 1e-7
        _, e2 = _forces(sheet, x + eps * f, group=group)
        assert e2 == pytest.approx(e - eps * float(np.sum(f * f)), rel=1e-3)


def test_state_carries_the_weld_rest(sheet):
    """The Integrator records the rest into State.hinge_rest (back-offs restore it with the welds);
    off and flat leave it at -1."""
    from engine.integrator import Control, Integrator
    for opt, recorded in ((SimOptions(), False), (SimOptions(seam_bending=1.0), False),
                          (SimOptions(seam_bending=1.0, seam_bending_rest="weld_fold"), True)):
        integ = Integrator(sheet, None, opt)
        state = sheet.state()
        assert (state.hinge_rest == -1.0).all()
        integ.step(state, 4, Control(ramp=1.0, grow=1.0, gravity=0.0, damping=1.0, friction=0.0))
        hinged = np.zeros(len(sheet.pts.pair_a), bool)
        hinged[sheet.seam_hinges.pair] = True
        got = hinged & (state.welded > 0)
        assert got.any() == (state.welded > 0).any()
        if recorded:
            assert (state.hinge_rest[got] >= 0.0).all() and (state.hinge_rest[got] < 0.1 * sheet.seam_hinges.d[0]).all()
            assert (state.hinge_rest[~got] == -1.0).all()
        else:
            assert (state.hinge_rest == -1.0).all()
