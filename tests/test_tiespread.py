"""With retie_corners, bonding particles whose paper ties extrapolate far are re-tied by least spread
(engine/tiespread.py); every other bonding particle keeps the paper's ties bit for bit, and without
the option every one does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import geom_of, pattern, rect, seam, side
from engine.model import build_model
from engine.pattern import load_pattern
from engine.seams import embed_points
from engine.tiespread import SPREAD_BOUND, least_spread, spread

ROOT = Path(__file__).resolve().parent.parent
GC = ROOT / "tests" / "data" / "garmentcode"
# sum |w| of a bonding particle with retie_corners: the paper's ties keep every point up to SPREAD_BOUND
# (4: a grid corner half a cell out both ways); the re-tied corners and tips of the bundled garments
# and the whole sampled corpus measured <= 3.38 (session 13; up to 5.65 before, s008's torso tip)
SPREAD_MAX = SPREAD_BOUND
DESIGNS = sorted((ROOT / "patterns").glob("*.json")) + [
    GC / "gc_dress_pencil.json", GC / "sampled" / "s008_dress_circle_specification.json",
    GC / "sampled" / "s018_jumpsuit_specification.json", GC / "sampled" / "s021_dress_manypanel_specification.json"]


def _paper(model) -> tuple[np.ndarray, np.ndarray]:
    """(idx, w) of every point as the paper's ties alone give them (no re-tie), model.emb's layout."""
    gidx = np.arange(model.H * model.W).reshape(model.H, model.W)
    idx, w = model.emb.idx.copy(), model.emb.w.copy()
    for p, info in enumerate(model.pieces):
        sel = np.flatnonzero((model.pts.piece == p) & (model.pts.seam >= 0))
        if len(sel):
            ny, nx = info.shape
            e = embed_points(info.grid, gidx[:ny, info.col0:info.col0 + nx], model.pts.uv[sel], False,
                             [str(q) for q in sel])
            idx[sel], w[sel] = e.idx, e.w
    return idx, w


def _check_retie(model) -> np.ndarray:
    """Re-tied exactly where the paper's spread is over SPREAD_BOUND (and only if it falls); the rest
    bit-identical. Returns the spread of each bonding particle."""
    idx0, w0 = _paper(model)
    bond = model.pts.seam >= 0
    re = model.emb.retied
    assert not re[~bond].any()
    keep = ~re
    assert np.array_equal(model.emb.idx[keep], idx0[keep]) and np.array_equal(model.emb.w[keep], w0[keep])
    s0, s = spread(w0), spread(model.emb.w)
    assert (s0[re] > SPREAD_BOUND).all() and (s[re] < s0[re]).all()
    uv = model.uv.reshape(-1, 2)
    for k in np.flatnonzero(re):  # exact affine weights over at most three particles
        used = model.emb.idx[k] >= 0
        ww = model.emb.w[k][used]
        assert used.sum() <= 3 and ww.sum() == pytest.approx(1.0, abs=1e-12)
        assert np.linalg.norm(ww @ uv[model.emb.idx[k][used]] - model.pts.uv[k]) < 1e-11
    return s[bond]


def test_sharp_tip_past_the_grid_is_retied():
    """An 18 degree gore whose tips lie between grid nodes: the paper's ties of the bonding particles
    there are on one side of the tip (sum |w| 4.9); re-tied, less than 3; the rest keep theirs."""
    gore = {"name": "gore", "outline": [[0.3, 0.3], [30.4, 0.6], [0.4, 10.3]]}
    g = geom_of(pattern([gore, rect("b", 50, 50)], [seam("s", side("gore", 1, 2), side("b", 0, 1)),
                                                   seam("t", side("gore", 0, 1), side("b", 2, 3))]))
    paper = build_model(g)
    assert not paper.emb.retied.any() and spread(paper.emb.w).max() > SPREAD_BOUND
    m = build_model(g, retie_corners=True)
    s = _check_retie(m)
    assert m.emb.retied.any() and s.max() <= SPREAD_BOUND
    assert spread(m.emb.w[m.emb.retied]).max() <= 3.0


@pytest.mark.parametrize("path", DESIGNS, ids=lambda p: p.stem[:16])
def test_bonding_spread_is_bounded(path):
    m = build_model(load_pattern(path), retie_corners=True)
    assert _check_retie(m).max() <= SPREAD_MAX


def test_least_spread_inside_the_hull_is_convex():
    """A point inside the candidates' hull gets non-negative weights (spread 1), the nearest triangle."""
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [3.0, 3.0]]) * 0.01
    p = np.array([0.3, 0.2]) * 0.01
    t, w = least_spread(X, p, np.linalg.norm(X - p, axis=1), 0.01)
    assert (w >= 0).all() and spread(w) == pytest.approx(1.0)
    assert 4 not in t.tolist()
