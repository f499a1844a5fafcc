"""engine.multilevel: coarse-to-fine. The prolongation is exact for an affine deformation (the
coarse grid an affine map of its rest positions puts every fine particle, and every fine bonding
and hem point, on the same map); fine pairs are welded where they start within weld_tol or where
both coarse neighbours along the seam were welded, and start closed (the seam ties moved by the
least-norm correction); pair multipliers are interpolated along the seam
and scaled by the pair spacing ratio (N_c - 1) / (N_f - 1), chain multipliers interpolated
unscaled; the option is declared and validated like every other."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import geom_of, pattern, rect, seam, side
from engine import kernels
from engine.model import build_model
from engine.multilevel import (carry_chain_multipliers, carry_pair_multipliers, coarse_geom, coarse_model,
                               prolong_state, prolongation, simulate_coarse_to_fine)
from engine.options import AssembleOptions, SimOptions


def _geom():
    """A rectangle and a curved, rotated piece (concave top), sewn along one side, 3 cm apart."""
    curved = {"name": "back", "outline": [[0, 0], [11, 0], [11, 15], [5.5, 12], [0, 15]],
              "curves": [{"edge": 2, "kind": "quadratic", "control": [[8, 11]]}],
              "placement": {"translation": [0, 0, 3], "rotation_deg": [10, 20, 5]}}
    return geom_of(pattern([rect("front", 12, 15), curved],
                           [seam("side", side("front", 1, 2, "+"), side("back", 0, 4, "-"))], cell_size=1.0))


@pytest.fixture(scope="module")
def models():
    g = _geom()
    return build_model(g), build_model(coarse_geom(g))


def test_coarse_grid_has_twice_the_cell(models):
    fine, coarse = models
    assert [p.grid.cell for p in coarse.pieces] == pytest.approx([2 * p.grid.cell for p in fine.pieces])
    assert coarse.n_particles < fine.n_particles / 3


def test_prolongation_is_exact_for_an_affine_map(models):
    fine, coarse = models
    rng = np.random.default_rng(3)
    A, c = np.eye(3) + 0.3 * rng.normal(size=(3, 3)), rng.normal(size=3)
    xc = coarse.x0.reshape(-1, 3) @ A.T + c
    live = fine.mass.reshape(-1) > 0
    P = prolongation(fine, coarse)
    xf = P.apply(xc)
    # inside whole coarse cells: bilinear (4 weights in [0, 1]: it interpolates, it does not smooth)
    n = (P.idx >= 0).sum(axis=1)
    bil = live & (n == 4) & (P.w.min(axis=1) >= 0.0) & (P.w.max(axis=1) <= 1.0)
    assert bil.sum() > 0.5 * live.sum()
    want = fine.x0.reshape(-1, 3) @ A.T + c
    assert np.abs(xf[live] - want[live]).max() < 1e-12
    assert np.all(xf[~live] == 0.0)
    xe = np.zeros((len(fine.pts.uv), 3))
    kernels.embedded_positions(xf, fine.emb.idx, fine.emb.w, xe)  # bonding and hem points follow
    assert np.abs(xe - (fine.emb_x0 @ A.T + c)).max() < 1e-12


def test_welds_follow_the_coarse_ones_and_the_stage_what_is_left(models):
    fine, coarse = models
    opt = SimOptions()
    cs = coarse.state()  # pieces 3 cm apart: no fine pair starts within weld_tol
    P = len(coarse.pts.pair_a)
    cs.welded[:] = 1
    cs.stage, cs.t_sew, cs.t_stage = "drape", 0.8, 0.4
    fs = prolong_state(fine, coarse, cs, opt)
    assert fs.welded.all() and fs.stage == "drape" and fs.t_stage == 0.0 and fs.t_sew == 0.8
    assert not fs.v.any()
    # the welded pairs start closed: the snap moved only their ties, by the least-norm correction
    xe = np.zeros((len(fine.pts.uv), 3))
    kernels.embedded_positions(fs.x, fine.emb.idx, fine.emb.w, xe)
    assert np.linalg.norm(xe[fine.pts.pair_a] - xe[fine.pts.pair_b], axis=1).max() < 1e-6
    moved = np.linalg.norm(fs.x - prolongation(fine, coarse).apply(cs.x), axis=1) > 0
    ties = np.unique(fine.emb.idx[fine.pts.seam >= 0])
    assert moved.any() and set(np.flatnonzero(moved)) <= set(ties[ties >= 0])
    open_k = P // 2  # one coarse pair open: the fine pairs on either side of it stay open
    cs.welded[open_k] = 0
    fs = prolong_state(fine, coarse, cs, opt)
    tc = coarse.pts.order[coarse.pts.pair_a] / (coarse.pts.seam_n[0] - 1)
    tf = fine.pts.order[fine.pts.pair_a] / (fine.pts.seam_n[0] - 1)
    near = (tf > tc[open_k - 1]) & (tf < tc[open_k + 1])
    assert near.sum() >= 3 and not fs.welded[near].any() and fs.welded[~near].all()
    assert fs.stage == "sew" and fs.t_stage == 0.8  # the caps as grown as the coarse sew left them


def test_pair_multipliers_are_interpolated_and_scaled_chain_ones_only_interpolated(models):
    fine, coarse = models
    pc, pf = coarse.pts, fine.pts
    tc = pc.order[pc.pair_a] / (pc.seam_n[0] - 1)
    lam = np.stack([1.0 + 2.0 * tc, -tc, 0.5 * np.ones_like(tc)], axis=1)  # linear along the seam
    got = carry_pair_multipliers(fine, coarse, lam)
    tf = pf.order[pf.pair_a] / (pf.seam_n[0] - 1)
    scale = (pc.seam_n[0] - 1) / (pf.seam_n[0] - 1)
    assert 0.4 < scale < 0.6
    assert np.abs(got - scale * np.stack([1.0 + 2.0 * tf, -tf, 0.5 * np.ones_like(tf)], axis=1)).max() < 1e-12
    ch, fch = coarse.seam_chains, fine.seam_chains
    mid = lambda m, c: 0.5 * (m.pts.order[c.a] + m.pts.order[c.b]) / (m.pts.seam_n[c.seam] - 1)  # noqa: E731
    got = carry_chain_multipliers(fine, coarse, 3.0 - 2.0 * mid(coarse, ch))
    tmid = mid(fine, fch)
    inside = (tmid >= mid(coarse, ch).min()) & (tmid <= mid(coarse, ch).max())  # np.interp holds the ends
    assert inside.sum() > len(tmid) - 3
    assert np.abs(got[inside] - (3.0 - 2.0 * tmid[inside])).max() < 1e-12


def test_the_option_is_declared_and_checked():
    assert AssembleOptions().coarse_to_fine is False
    assert AssembleOptions(coarse_to_fine=True).coarse_to_fine is True
    with pytest.raises(ValueError, match="coarse_to_fine"):
        AssembleOptions(coarse_to_fine="yes")


def _squares(w: float) -> dict:
    return pattern([rect("a", w, 6), rect("b", w, 6, placement={"translation": [0, 0, 2]})],
                   [seam("s", side("a", 0, 1), side("b", 0, 1))], cell_size=1.0)


def test_a_run_reports_both_levels_and_a_coarse_grid_that_does_not_build_falls_back():
    quick = SimOptions(sew_time_max=0.15, drape_time_max=0.15, drape_time_min=0.0)
    g = geom_of(_squares(5.0))
    fine = build_model(g)
    res = simulate_coarse_to_fine(g, fine, None, quick)
    coarse, lvl = res.levels
    assert (coarse["cell_cm"], lvl["cell_cm"]) == (pytest.approx(2.0), pytest.approx(1.0))
    assert res.steps == coarse["steps"] + lvl["steps"] and lvl["pairs"] == len(fine.pts.pair_a)
    assert res.dt == pytest.approx(lvl["dt_us"] * 1e-6) and not res.warnings
    g = geom_of(_squares(1.5))  # 1.5 cm wide: one row of nodes at 2 cm
    res = simulate_coarse_to_fine(g, build_model(g), None, quick)
    assert res.levels == [] and "does not build" in res.warnings[-1] and "single-level run" in res.warnings[-1]


def test_a_piece_too_thin_for_the_coarse_cell_keeps_its_own():
    pat = pattern([rect("a", 1.5, 6), rect("b", 5.0, 6, placement={"translation": [2, 0, 0]})],
                  [seam("s", side("a", 1, 2), side("b", 0, 3))], cell_size=1.0)
    g = geom_of(pat)  # a: 1.5 cm wide, one row of nodes at 2 cm; b: 5 cm
    fine = build_model(g)
    coarse, kept = coarse_model(g, fine)
    assert kept == {"a"}
    assert [p.grid.cell for p in coarse.pieces] == pytest.approx([0.01, 0.02])
    res = simulate_coarse_to_fine(g, fine, None, SimOptions(sew_time_max=0.15, drape_time_max=0.15,
                                                              drape_time_min=0.0))
    assert len(res.levels) == 2 and "kept their own" in res.warnings[-1] and "a" in res.warnings[-1]
