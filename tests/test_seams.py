"""engine.seams: bonding particles (docs/METHOD.md section 3), their ties to the grid, hem points, and the
naive join, for random polygons and seam stretches.

The formulas: R^p = min(b^I, b^II) l^p / max(l^I, l^II); bonding particle n of side p at arc length
R^p (n - 1) from the seam's start, on the exact outline; the same count N_s on both sides; each tied
to the edge particles within 1.5 b^p. Rounding (engine.seams docstring): M = ceil(l_max / b_min)
intervals, R^p = l^p / M, so both ends always carry a bonding particle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from conftest import exact_outline_dense, geom_of, pattern, rect, seam, side, star_outline, star_pieces
from engine.geometry import FLATTEN_TOL_M
from engine.model import build_model
from engine.pattern import check_pattern
from engine.seams import (FALLBACK_RADIUS, FRAME_RADIUS, HEM_RADIUS, MAX_WEIGHTS, TIE_RADIUS, SeamError,
                          bonding_count, bonding_spacing, embed_points, place_bonding)

CELLS = st.sampled_from([0.8, 1.0, 1.5, 2.0])  # cm
UNIT = 0.01


def _centred(x, L):
    return (x + L / 2) % L - L / 2


# ------------------------------------------------------------------------------------------------
# the counting formula

@settings(max_examples=200)
@given(st.floats(0.01, 3.0), st.floats(0.01, 3.0), st.floats(0.002, 0.05), st.floats(0.002, 0.05))
def test_spacing_never_exceeds_the_papers(l1, l2, b1, b2):
    n = bonding_count(l1, l2, b1, b2)
    R1, R2 = bonding_spacing(l1, l2, b1, b2)
    bmin, lmax = min(b1, b2), max(l1, l2)
    assert n >= 2
    assert R1 <= bmin * l1 / lmax * (1 + 1e-9) and R2 <= bmin * l2 / lmax * (1 + 1e-9)
    assert R1 * (n - 1) == pytest.approx(l1, rel=1e-12) and R2 * (n - 1) == pytest.approx(l2, rel=1e-12)
    # and it is the largest such spacing: one interval fewer would exceed the paper's R
    if n > 2:
        assert l1 / (n - 2) > bmin * l1 / lmax * (1 - 1e-9)


@settings(max_examples=100)
@given(st.integers(1, 300), st.floats(0.002, 0.05), st.floats(1.0, 3.0), st.floats(0.3, 1.0))
def test_spacing_equals_the_papers_when_whole(m, bmin, bratio, lratio):
    lmax = m * bmin
    l1, l2 = lmax, lmax * lratio
    b1, b2 = bmin, bmin * bratio
    for args in ((l1, l2, b1, b2), (l2, l1, b2, b1), (l1, l2, b2, b1)):
        lmax_, bmin_ = max(args[:2]), min(args[2:])
        R = bonding_spacing(*args)
        assert bonding_count(*args) == round(lmax_ / bmin_) + 1
        assert R[0] == pytest.approx(bmin_ * args[0] / lmax_, rel=1e-12)
        assert R[1] == pytest.approx(bmin_ * args[1] / lmax_, rel=1e-12)


def test_counting_examples():
    assert bonding_count(0.6, 0.6, 0.01, 0.01) == 61
    assert bonding_count(0.405, 0.3, 0.01, 0.02) == 42  # 40.5 cells: rounded up to 41 intervals
    assert bonding_spacing(0.405, 0.3, 0.01, 0.02) == pytest.approx((0.405 / 41, 0.3 / 41))
    assert bonding_count(0.001, 0.001, 0.01, 0.01) == 2  # a seam shorter than a cell still has both ends


# ------------------------------------------------------------------------------------------------
# random pieces and seam stretches

@st.composite
def seamed_pair(draw, curves: bool = False):
    """Two random pieces (cm) with their own cells and one seam between random arc-length stretches
    (either direction, possibly across vertex 0), length ratio within [0.4, 2.5]."""
    A = draw(star_pieces("A", curves=curves))
    B = draw(star_pieces("B", curves=curves))
    A["cell_size"], B["cell_size"] = draw(CELLS), draw(CELLS)
    g0, _ = check_pattern(pattern([A, B]))
    assume(g0 is not None)
    LA, LB = (p.outline.length / UNIT for p in g0.pieces)
    la = draw(st.floats(0.05, 0.6)) * LA
    lb = la * draw(st.floats(0.4, 2.5))
    assume(0.03 * LB <= lb <= 0.9 * LB)
    sides = []
    for name, L, ln in (("A", LA, la), ("B", LB, lb)):
        s0 = draw(st.floats(0.0, 0.999)) * L
        d = draw(st.sampled_from("+-"))
        s1 = (s0 + ln) % L if d == "+" else (s0 - ln) % L
        sides.append({"piece": name, "start": s0, "end": s1, "dir": d})
    data = pattern([A, B], [seam("s", *sides)])
    g = geom_of(data)
    return data, g


def _check_seam_side(g, pts, q: int, t: int):
    """Positions, spacing and ends of side t (0 = a, 1 = b) of seam q."""
    sm = g.seams[q]
    sd = (sm.a, sm.b)[t]
    pg = g.pieces[sd.piece]
    sel = np.nonzero((pts.seam == q) & (pts.side == t))[0]
    sel = sel[np.argsort(pts.order[sel])]
    n = int(pts.seam_n[q])
    assert len(sel) == n and (pts.order[sel] == np.arange(n)).all()
    assert (pts.piece[sel] == sd.piece).all()
    uv = pts.uv[sel]
    ring = shapely.LinearRing(pg.outline.points)  # file order, starts at vertex 0
    L = ring.length
    # on the (flattened) outline
    assert shapely.distance(ring, shapely.points(uv)).max() < 1e-9
    # consecutive particles R^p apart along the outline, walking the side's direction
    R = pts.seam_R[q, t]
    proj = ring.project(shapely.points(uv))
    step = _centred(sd.direction * np.diff(proj), L)
    assert np.allclose(step, R, atol=1e-9, rtol=0)
    # R^p <= min(b) l^p / max(l)
    bmin = min(g.pieces[sm.a.piece].cell, g.pieces[sm.b.piece].cell)
    lmax = max(sm.a.length, sm.b.length)
    assert R <= bmin * sd.length / lmax * (1 + 1e-9)
    # the first sits at the side's start, the last at its end
    start = np.array(ring.interpolate(sd.s0 % L).coords[0])
    end = np.array(ring.interpolate((sd.s0 + sd.direction * sd.length) % L).coords[0])
    assert np.linalg.norm(uv[0] - start) < 1e-9
    assert np.linalg.norm(uv[-1] - end) < 1e-9
    return sel


def _sees(pg, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Independent visibility: the segment p -> q[k] lies in the piece (widened by 1 nm, round), or
    each part of it outside crosses a dip whose outline is at most twice that part (no cut: a wedge
    under 60 deg, a dart, a slit, is one)."""
    poly = pg.polygon.buffer(1e-9)
    ring = pg.polygon.exterior
    segs = shapely.linestrings(np.stack([np.broadcast_to(p, q.shape), q], axis=1))
    ok = shapely.covers(poly, segs)
    for k in np.flatnonzero(~ok):
        dips = True
        for part in shapely.get_parts(shapely.difference(segs[k], poly)):
            xy = shapely.get_coordinates(part)
            s1, s2 = ring.project(shapely.Point(xy[0])), ring.project(shapely.Point(xy[-1]))
            arc = min(abs(s1 - s2), ring.length - abs(s1 - s2))
            dips &= arc <= 2.0 * float(np.linalg.norm(xy[-1] - xy[0]))
        ok[k] = dips
    return ok


def _seen_nearest_first(pg, p: np.ndarray, q: np.ndarray, d: np.ndarray, b: float) -> np.ndarray:
    """`_sees(pg, p, q)` where the checks need it: exact for every q within `reach` b of p, and for
    all q when none of those is seen (the nearest seen one and those up to b/2 beyond it then lie
    farther). The checks use only q within 1.5 b, or the nearest seen ones, so nothing changes;
    the visibility test of the far edge particles was most of the seam tests' time."""
    reach = (FRAME_RADIUS + FALLBACK_RADIUS + 2) * b
    near = d <= reach
    seen = np.zeros(len(q), dtype=bool)
    seen[near] = _sees(pg, p, q[near])
    if not seen.any() or d[seen].min() + 0.5 * b > reach:
        seen = _sees(pg, p, q)
    return seen


def _check_embedding(model, pts, g, frame_radius: float = FRAME_RADIUS):
    """Every embedded point: its ties are exactly the edge particles of its own piece within 1.5 b
    that it sees (at most MAX_WEIGHTS) -- or, where it sees none that close, the nearest ones it sees
    and those up to b/2 farther; a hem point's are every live particle of its piece it sees within
    HEM_RADIUS b (the nearest MAX_WEIGHTS); frame particles are seen and within `frame_radius` b,
    unless the particles it sees there are all collinear; the affine weights sum to 1 and reproduce
    the rest position."""
    uv_all = model.uv.reshape(-1, 2)
    pid_all = model.piece_id.reshape(-1)
    for k in range(len(pts.uv)):
        hem = pts.seam[k] < 0
        edge_all = (model.mass.reshape(-1) > 0) if hem else model.is_edge.reshape(-1)
        radius = HEM_RADIUS if hem else TIE_RADIUS
        idx, w, nt = model.emb.idx[k], model.emb.w[k], model.emb.n_ties[k]
        used = idx >= 0
        assert used[:used.sum()].all()  # -1 padding only at the end
        ii, ww = idx[used], w[used]
        pg = g.pieces[pts.piece[k]]
        b = pg.cell
        assert len(set(ii.tolist())) == len(ii)
        assert (pid_all[ii] == pts.piece[k]).all()
        if model.emb.retied is not None and model.emb.retied[k]:  # least spread (test_retied_*)
            assert not hem and nt == len(ii) <= 3 and (model.mass.reshape(-1)[ii] > 0).all()
            assert _sees(pg, pts.uv[k], uv_all[ii]).all()
            assert ww.sum() == pytest.approx(1.0, abs=1e-9)
            assert np.linalg.norm(ww @ uv_all[ii] - pts.uv[k]) < 1e-9
            continue
        own_edge = np.nonzero(edge_all & (pid_all == pts.piece[k]))[0]
        d_edge = np.linalg.norm(uv_all[own_edge] - pts.uv[k], axis=1)
        seen = _seen_nearest_first(pg, pts.uv[k], uv_all[own_edge], d_edge, b)
        close = seen & (d_edge <= radius * b * (1 + 1e-9))
        ties = idx[:nt]
        assert nt >= 1 and edge_all[ties].all()
        if close.any():  # the paper's ties, on the point's own side of every cut
            assert nt == min(MAX_WEIGHTS, int(close.sum()))
            assert set(ties.tolist()) <= set(own_edge[close].tolist())
            if hem:  # the nearest ones
                far = np.linalg.norm(uv_all[ties] - pts.uv[k], axis=1).max()
                assert far <= np.sort(d_edge[close])[nt - 1] + 1e-12
        elif seen.any():  # the nearest visible edge particles
            d0 = d_edge[seen].min()
            want = own_edge[seen & (d_edge <= d0 + 0.5 * b + 1e-12)]
            assert set(ties.tolist()) == set(want[:MAX_WEIGHTS].tolist())
        frame = ii[nt:]
        if len(frame):
            ok = _sees(pg, pts.uv[k], uv_all[frame]) & (
                np.linalg.norm(uv_all[frame] - pts.uv[k], axis=1) <= frame_radius * b * (1 + 1e-9))
            if not ok.all():  # only where what it sees that close (and its ties) is one line
                own = np.nonzero((pid_all == pts.piece[k]) & (model.mass.reshape(-1) > 0))[0]
                near = own[(np.linalg.norm(uv_all[own] - pts.uv[k], axis=1) <= frame_radius * b)]
                near = near[_sees(pg, pts.uv[k], uv_all[near])]
                X = np.vstack([uv_all[ties], uv_all[near]])
                assert np.linalg.matrix_rank(X[1:] - X[0], tol=1e-3 * b) < 2, k
        assert ww.sum() == pytest.approx(1.0, abs=1e-9)
        assert np.linalg.norm(ww @ uv_all[ii] - pts.uv[k]) < 1e-9


def _check_loop_coverage(g, pts):
    """Bonding + hem points walk every outline with gaps <= b (hem points fill the unsewn parts)."""
    for pg in g.pieces:
        s = np.sort(pts.s[pts.piece == pg.index])
        L = pg.outline.length
        gaps = np.diff(np.concatenate([s, [s[0] + L]]))
        assert gaps.max() <= pg.cell * (1 + 1e-9), (pg.name, gaps.max() / pg.cell)
        hem = pts.uv[(pts.piece == pg.index) & (pts.seam < 0)]
        if len(hem):
            assert shapely.distance(pg.polygon.exterior, shapely.points(hem)).max() < 1e-9


@settings(max_examples=25)
@given(seamed_pair())
def test_bonding_particles_random_polygons(case):
    data, g = case
    pts = place_bonding(g)
    (q,) = range(len(g.seams))
    na = _check_seam_side(g, pts, 0, 0)
    nb = _check_seam_side(g, pts, 0, 1)
    assert len(na) == len(nb) == pts.seam_n[0]  # N_s equal on both sides
    # bonding particle n of side a is sewn to bonding particle n of side b
    assert (pts.pair_a == na).all() and (pts.pair_b == nb).all() and (pts.pair_seam == 0).all()
    sm = g.seams[0]
    assert pts.seam_ls[0] == pytest.approx(min(sm.a.length, sm.b.length))
    assert pts.seam_Rs[0] == pytest.approx(pts.seam_R[0].min())
    _check_loop_coverage(g, pts)


@settings(max_examples=12)
@given(seamed_pair())
def test_ties_and_embedding_weights_random_polygons(case):
    data, g = case
    model = build_model(g, join="bonding")  # any pattern that validates builds
    # ill-conditioned frames (near-collinear ties) fall back to the documented wider frame
    _check_embedding(model, model.pts, g, frame_radius=FRAME_RADIUS + FALLBACK_RADIUS + 2)


@settings(max_examples=15)
@given(seamed_pair(curves=True))
def test_bonding_particles_on_bezier_curves(case):
    data, g = case
    pts = place_bonding(g)
    for t in (0, 1):
        _check_seam_side(g, pts, 0, t)
    for k, pc in enumerate(data["pieces"]):
        exact = shapely.LineString(exact_outline_dense(pc))
        on = pts.uv[pts.piece == k]
        d = shapely.distance(exact, shapely.points(on))
        assert d.max() <= FLATTEN_TOL_M + 1e-7


def test_non_whole_ratio_has_both_ends():
    d = pattern([rect("a", 40.5, 60), rect("b", 30, 60)],
                [seam("s", side("a", 0, 1), side("b", 0, 1))], cell_size=1.0)
    d["pieces"][1]["cell_size"] = 2.0
    g = geom_of(d)
    pts = place_bonding(g)
    assert pts.seam_n[0] == 42
    assert pts.seam_R[0] == pytest.approx((0.405 / 41, 0.30 / 41))
    a = pts.uv[(pts.seam == 0) & (pts.side == 0)]
    b = pts.uv[(pts.seam == 0) & (pts.side == 1)]
    assert np.allclose(a[0], [0, 0]) and np.allclose(a[-1], [0.405, 0])
    assert np.allclose(b[0], [0, 0]) and np.allclose(b[-1], [0.30, 0])


def test_vertex_sides_start_and_end_at_their_vertices():
    A = {"name": "A", "outline": [[0, 0], [40, 0], [30, 60], [0, 60]],
         "curves": [{"edge": 1, "kind": "quadratic", "control": [[42, 30]]}]}
    d = pattern([A, rect("B", 40, 50)], [seam("s", side("A", 2, 0, "+"), side("B", 0, 2, "-"))])
    g = geom_of(d)
    pts = place_bonding(g)
    a = pts.uv[(pts.seam == 0) & (pts.side == 0)]
    b = pts.uv[(pts.seam == 0) & (pts.side == 1)]
    assert np.allclose(a[0], [0.3, 0.6], atol=1e-12) and np.allclose(a[-1], [0, 0], atol=1e-12)
    assert np.allclose(b[0], [0, 0], atol=1e-12) and np.allclose(b[-1], [0.4, 0.5], atol=1e-12)
    # both sides are 90 cm (A: 30 + 60, B: 50 + 40) with b = 1 cm, so R = 1 cm exactly and A's
    # 31st particle sits on vertex 3 (0, 60), B's 51st on vertex 3 (0, 50)
    assert pts.seam_n[0] == 91
    assert np.allclose(a[30], [0, 0.6], atol=1e-12) and np.allclose(b[50], [0, 0.5], atol=1e-12)


def test_grid_aligned_edge_ties_need_the_frame():
    """On a straight grid-aligned edge the ties are collinear: interior frame particles complete the
    affine frame, and the embedding still reproduces the position."""
    g = geom_of(pattern([rect("a"), rect("b")], [seam("s", side("a", 1, 2), side("b", 0, 3, "-"))]))
    m = build_model(g)
    sel = np.nonzero((m.pts.seam == 0) & (m.pts.order >= 2) & (m.pts.order <= m.pts.seam_n[0] - 3))[0]
    assert len(sel) == 2 * 57
    assert (m.emb.n_ties[sel] == 3).all()  # the edge particle on it and its two neighbours along the edge
    assert ((m.emb.idx[sel] >= 0).sum(axis=1) > m.emb.n_ties[sel]).all()
    _check_embedding(m, m.pts, g)


@pytest.mark.parametrize("grain", [60.0, 75.0, 30.0])
def test_acute_corner_builds(grain):
    """A 27 degree gore tip: no edge particle within 1.5 b of some outline points there, or only
    collinear ones. Such points tie to the nearest edge particles they see and take a wider frame;
    every bonding particle keeps at least one tie, at a coarse and a fine cell."""
    gore = {"name": "gore", "outline": [[0, 0], [40, 0], [0, 20]], "grain_deg": grain}
    unsewn = geom_of(pattern([gore]))
    m = build_model(unsewn, "bonding")
    _check_embedding(m, m.pts, unsewn, frame_radius=FRAME_RADIUS + FALLBACK_RADIUS + 2)
    far = [np.linalg.norm(m.uv.reshape(-1, 2)[m.emb.idx[k][m.emb.idx[k] >= 0]] - m.pts.uv[k], axis=1).max()
           for k in range(len(m.pts.uv))]
    assert max(far) > FRAME_RADIUS * 0.01  # the wider frame was needed
    for cell in (1.0, 0.25):
        g = geom_of(pattern([gore, rect("b", 40, 40)], [seam("s", side("gore", 1, 2), side("b", 0, 1))],
                            cell_size=cell))
        build_model(g, "naive")
        m = build_model(g, "bonding")
        bond = m.pts.seam >= 0
        assert (m.emb.n_ties[bond] >= 1).all()
        _check_embedding(m, m.pts, g, frame_radius=FRAME_RADIUS + FALLBACK_RADIUS + 2)


def test_sliver_builds_with_the_nearest_ties():
    """A 7 degree sliver at 1 cm cells (refused before as "too thin"): near its tip the particles a
    point sees are one row for cells around; the frame takes the nearest particle off that row
    reachable along the links, and every point is embedded exactly."""
    sliver = {"name": "sliver", "outline": [[0, 0], [40, 0], [0, 5]]}
    g = geom_of(pattern([sliver]))
    m = build_model(g)
    _check_embedding(m, m.pts, g, frame_radius=40)
    uv = m.uv.reshape(-1, 2)
    far = [np.linalg.norm(uv[m.emb.idx[k][m.emb.idx[k] >= 0]] - m.pts.uv[k], axis=1).max() for k in range(len(m.pts.uv))]
    # near the tip the particles within 4 b of the nearest are one row: the frame reaches the next row
    assert max(far) > (FRAME_RADIUS + FALLBACK_RADIUS) * 0.01


def test_one_row_strip_is_refused_with_its_name():
    """A strip 0.5 cm wide at 1 cm cells is one row of nodes: no affine frame exists for a point off
    that row. The build and check_pattern refuse it, naming the point and the piece."""
    strip = rect("strip", 30, 0.5)
    d = pattern([strip, rect("b", 30, 10)], [seam("s", side("strip", 0, 1), side("b", 2, 3, "-"))])
    g, probs = check_pattern(d)
    errs = [p for p in probs if p.level == "error"]
    assert g is None and len(errs) == 1
    assert "piece 'strip'" in errs[0].where and "one row of nodes" in errs[0].message
    g = geom_of(d, cell_override_m=0.002)  # a fine cell builds
    m = build_model(g)
    _check_embedding(m, m.pts, g, frame_radius=FRAME_RADIUS + FALLBACK_RADIUS + 2)


def test_hem_points_of_an_unsewn_piece():
    g = geom_of(pattern([rect("a", 40.5, 60)]))
    pts = place_bonding(g)
    assert (pts.seam == -1).all() and len(pts.pair_a) == 0
    assert len(pts.uv) == math.ceil(2.01 / 0.01)
    _check_loop_coverage(g, pts)


def test_hem_points_follow_a_bend_of_the_cloth_beside_them():
    """Hem points are tied to every live particle they see within HEM_RADIUS, not to the edge
    particles alone (engine.seams: Hem points): a star's concave corners leave some hem points with a
    thin triangle of edge ties, whose affine weights amplify any bend of the cloth next to the hem
    (GarmentCode's s034: a hem point drawn 1.5 cells from its nearest tie, 0.93 at rest, its band
    through the piece's own cells). Wrapped round a cylinder of radius 3 cells, the drawn hem stays
    nearer the exact image of the outline than with the edge ties (measured: max 0.34 -> 0.22 b)."""
    pc = {"name": "p", "outline": star_outline([20, 14, 26, 18, 23, 15, 19], [0.7, 0.9, 0.6, 1.0, 0.8, 0.75, 0.95]),
          "grain_deg": 33.0}
    m = build_model(geom_of(pattern([pc], cell_size=1.0)))
    b, r = m.pieces[0].grid.cell, 3 * m.pieces[0].grid.cell
    wrap = lambda u: np.stack([r * np.sin(u[:, 0] / r), u[:, 1], r * np.cos(u[:, 0] / r)], axis=1)  # noqa: E731
    x = wrap(m.uv.reshape(-1, 2))
    hem = np.nonzero(m.pts.seam < 0)[0]
    assert len(hem) == len(m.pts.uv)
    grid_index = np.arange(m.H * m.W).reshape(m.H, m.W)[:, m.pieces[0].col0:m.pieces[0].col0 + m.pieces[0].shape[1]]
    edge_ties = embed_points(m.pieces[0].grid, grid_index, m.pts.uv[hem], False, [str(k) for k in hem])

    def error(idx, w):  # |drawn - exact| / b per hem point
        return np.linalg.norm(np.einsum("kt,ktd->kd", w, x[np.maximum(idx, 0)]) - wrap(m.pts.uv[hem]), axis=1) / b

    new, old = error(m.emb.idx[hem], m.emb.w[hem]), error(edge_ties.idx, edge_ties.w)
    assert new.max() < 0.25 < old.max()
    assert new.mean() < 0.9 * old.mean()
    assert np.abs(m.emb.w[hem]).sum(axis=1).max() < np.abs(edge_ties.w).sum(axis=1).max()


def test_several_seams_at_one_vertex():
    d = pattern([rect("a"), rect("b"), rect("c")],
                [seam("s1", side("a", 0, 1), side("b", 0, 1)), seam("s2", side("a", 1, 2), side("c", 0, 3, "-")),
                 seam("s3", side("b", 1, 2), side("c", 1, 2))])
    g = geom_of(d)
    pts = place_bonding(g)
    for q in range(3):
        for t in (0, 1):
            _check_seam_side(g, pts, q, t)
    _check_loop_coverage(g, pts)
    _check_embedding(build_model(g), pts, g)


# ------------------------------------------------------------------------------------------------
# naive vs bonding join (the paper's claim: only the naive join violates the outline)

def _seam_point_distance(model, g, q: int = 0, t: int = 0) -> np.ndarray:
    sel = (model.pts.seam == q) & (model.pts.side == t)
    pg = g.pieces[(g.seams[q].a, g.seams[q].b)[t].piece]
    x = model.emb_x0[sel]
    assert np.abs(x[:, 2]).max() < 1e-12  # unplaced pieces lie in z = 0, world = (u, v)
    return shapely.distance(pg.polygon.exterior, shapely.points(x[:, :2]))


@pytest.mark.parametrize("kind", ["slanted", "curved"])
def test_naive_join_follows_the_staircase_bonding_the_outline(kind):
    if kind == "slanted":
        A = {"name": "A", "outline": [[0, 0], [40, 0], [30, 60], [0, 60]]}  # edge 1 -> 2 is slanted
    else:
        A = rect("A", curves=[{"edge": 1, "kind": "quadratic", "control": [[48, 30]]}])
    g = geom_of(pattern([A, rect("B", 40, 61)], [seam("s", side("A", 1, 2), side("B", 0, 3, "-"))]))
    b = g.pieces[0].cell
    mb, mn = build_model(g, "bonding"), build_model(g, "naive")
    bond = _seam_point_distance(mb, g)
    naive = _seam_point_distance(mn, g)
    assert bond.max() < 1e-6
    assert naive.mean() > 0.1 * b
    assert naive.max() <= 1.5 * b
    # B's left edge is grid aligned (61 cm = 61 cells): both joins sit on it
    assert _seam_point_distance(mb, g, 0, 1).max() < 1e-6
    assert _seam_point_distance(mn, g, 0, 1).max() < 1e-6


def test_grid_aligned_straight_edge_both_joins_on_the_outline():
    g = geom_of(pattern([rect("A"), rect("B")], [seam("s", side("A", 1, 2), side("B", 0, 3, "-"))]))
    for join in ("bonding", "naive"):
        m = build_model(g, join)
        for t in (0, 1):
            assert _seam_point_distance(m, g, 0, t).max() < 1e-9


def test_naive_join_sews_nearest_edge_particles():
    A = {"name": "A", "outline": [[0, 0], [40, 0], [30, 60], [0, 60]]}
    g = geom_of(pattern([A, rect("B", 40, 61)], [seam("s", side("A", 1, 2), side("B", 0, 3, "-"))]))
    m = build_model(g, "naive")
    sel = np.nonzero(m.pts.seam >= 0)[0]
    assert (m.emb.n_ties[sel] == 1).all() and (m.emb.w[sel, 0] == 1).all() and (m.emb.idx[sel, 1:] == -1).all()
    flat_edge = m.is_edge.reshape(-1)
    assert flat_edge[m.emb.idx[sel, 0]].all()
    assert np.allclose(m.emb_x0[sel], m.x0.reshape(-1, 3)[m.emb.idx[sel, 0]])
    # the same bonding particles (same N_s, same pairs) as the bonding join; only the embedding differs
    mb = build_model(g, "bonding")
    assert (mb.pts.seam_n == m.pts.seam_n).all() and np.allclose(mb.pts.uv, m.pts.uv)
    # hem points stay properly embedded in the naive model
    hem = np.nonzero(m.pts.seam < 0)[0]
    assert np.allclose(m.emb.w[hem], mb.emb.w[hem]) and (m.emb.idx[hem] == mb.emb.idx[hem]).all()


# ------------------------------------------------------------------------------------------------
# darts and slits narrower than a cell

def dart_piece(width_cm: float, cell_cm: float, length_cm: float = 10.0, w: float = 20.0, h: float = 16.0,
               grain_deg: float = 90.0) -> dict:
    """A w x h panel with a V dart cut in from the middle of its bottom edge (mouth width_cm, tip
    length_cm up), closed by a seam: leg 1 -> 2 sewn to leg 3 -> 2."""
    x0 = w / 2
    pc = {"name": "panel", "grain_deg": grain_deg,
          "outline": [[0, 0], [x0 - width_cm / 2, 0], [x0, length_cm], [x0 + width_cm / 2, 0], [w, 0], [w, h], [0, h]]}
    return pattern([pc], [seam("dart", side("panel", 1, 2), side("panel", 3, 2, "-"))], cell_size=cell_cm)


DART_CASES = [(f, c) for c in (0.3, 0.7, 1.0, 2.0) for f in (0.3, 1.0, 3.0)]


@pytest.mark.parametrize("frac,cell", DART_CASES)
def test_dart_legs_tie_on_their_own_side(frac, cell):
    """Darts of mouth 0.3 b .. 3 b at cells 0.3 .. 2 cm: the build succeeds; every tie and frame
    particle of a leg's bonding particle lies on that leg's side of the dart (the segment to it stays
    inside the piece: left leg x < dart axis below the tip); the paper's formulas hold (R^p, ties
    within 1.5 b where the point sees one)."""
    d = dart_piece(frac * cell, cell)
    g = geom_of(d)
    m = build_model(g)
    uv = m.uv.reshape(-1, 2)
    pts = m.pts
    for t in (0, 1):
        _check_seam_side(g, pts, 0, t)
    _check_embedding(m, pts, g, frame_radius=FRAME_RADIUS + FALLBACK_RADIUS + 2)
    x_axis, tip = 0.10, 0.10
    for t, sign in ((0, -1), (1, 1)):  # side a is the left leg
        sel = np.nonzero((pts.seam == 0) & (pts.side == t) & (pts.order < pts.seam_n[0] - 1))[0]
        for k in sel:  # all but the tip itself, which is both legs' end
            used = m.emb.idx[k][m.emb.idx[k] >= 0]
            low = uv[used][:, 1] < tip - 1e-9  # below the tip the dart separates the two sides
            assert (sign * (uv[used][low, 0] - x_axis) > 0).all(), (t, pts.order[k])
    assert (m.emb.n_ties[pts.seam >= 0] >= 1).all()


@pytest.mark.parametrize("cell", [0.3, 0.5, 1.0, 1.5, 2.0])
def test_slit_sides_tie_on_their_own_side(cell):
    """A slit 0.2 mm wide and 8 cm long cut up from the hem of a panel, both lips sewn to a facing
    strip: each lip's bonding particles tie only to the fabric on its own side of the slit."""
    w, s = 20.0, 0.02
    panel = {"name": "panel", "outline": [[0, 0], [w / 2 - s / 2, 0], [w / 2 - s / 2, 8], [w / 2 + s / 2, 8],
                                          [w / 2 + s / 2, 0], [w, 0], [w, 16], [0, 16]]}
    d = pattern([panel, rect("left", 4, 8, x0=-10), rect("right", 4, 8, x0=30)],
                [seam("left lip", side("panel", 1, 2), side("left", 1, 2)),
                 seam("right lip", side("panel", 4, 3, "-"), side("right", 0, 3))], cell_size=cell)
    g = geom_of(d)
    m = build_model(g)
    uv = m.uv.reshape(-1, 2)
    _check_embedding(m, m.pts, g, frame_radius=FRAME_RADIUS + FALLBACK_RADIUS + 2)
    for q, sign in ((0, -1), (1, 1)):
        sel = np.nonzero((m.pts.seam == q) & (m.pts.piece == 0) & (m.pts.uv[:, 1] < 0.08 - 1e-9))[0]
        for k in sel:  # all but the slit's end, where the lips meet
            used = m.emb.idx[k][m.emb.idx[k] >= 0]
            low = uv[used][:, 1] < 0.08 - 1e-9
            assert (sign * (uv[used][low, 0] - w / 200) > 0).all()


def test_narrow_dart_closes_in_free_space():
    """A dart 0.5 cells wide at its mouth (1 cm cells, 5 mm mouth, 8 cm long) sews shut with no body:
    every bonding pair within 1 mm (a dart tied across its own cut could not close at all)."""
    from engine.simulate import SimOptions, simulate

    d = dart_piece(0.5, 1.0, length_cm=8.0, w=16.0, h=12.0)
    d["fabric"] = "gray-interlock"
    m = build_model(geom_of(d))
    res = simulate(m, None, SimOptions(drape_time_max=0.3, self_collision=False))
    gap = np.linalg.norm(res.xe[m.pts.pair_a] - res.xe[m.pts.pair_b], axis=1)
    assert np.isfinite(res.x).all()
    assert gap.max() <= 1e-3
