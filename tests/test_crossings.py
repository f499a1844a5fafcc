"""engine.crossings: edges of a mesh that pass through a triangle sharing no vertex with them."""

from __future__ import annotations

import numpy as np
import pytest

from engine import crossings as C


def _sheet(n: int = 6, h: float = 0.01, z=None):
    """An n x n grid of vertices (spacing h), two triangles per cell; z(x, y) lifts it."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x, y = j.reshape(-1) * h, i.reshape(-1) * h
    zz = np.zeros_like(x) if z is None else z(x, y)
    V = np.stack([x, y, zz], axis=1)
    g = np.arange(n * n).reshape(n, n)
    a, b, c, d = g[:-1, :-1].ravel(), g[:-1, 1:].ravel(), g[1:, 1:].ravel(), g[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


def test_two_triangles_piercing_each_other():
    # a large horizontal triangle, and a vertical one whose two slanted edges pass through it
    V = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0], [0, -0.2, -0.5], [0.1, 0.2, 0.5], [-0.1, 0.2, 0.5]], float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    edges, hit = C.crossing_edges(V * 0.01, F)
    crossing = {tuple(e) for e, h in zip(edges, hit) if h >= 0}
    assert crossing == {(3, 4), (3, 5)}
    assert C.self_crossings(V * 0.01, F) == 2
    # interlocked (each passes through the other by one edge): one edge each
    V2 = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [-2, 0.5, 0]], float)
    assert C.self_crossings(V2 * 0.01, np.array([[0, 1, 2], [3, 4, 5]])) == 2


def test_flat_sheet_has_none():
    V, F = _sheet()
    assert C.self_crossings(V, F) == 0
    V, F = _sheet(z=lambda x, y: 0.02 * np.sin(40 * x) * np.cos(30 * y))  # a wavy sheet
    assert C.self_crossings(V, F) == 0


def test_folded_sheet_whose_layers_pass_through():
    # fold a strip over itself: the folded part lies 1 mm above the first half ...
    n, h = 10, 0.01
    V, F = _sheet(n, h)
    half = V[:, 0] > 4.5 * h
    Vf = V.copy()
    Vf[half, 0] = 9 * h - V[half, 0]
    Vf[half, 2] = 1e-3
    assert C.self_crossings(Vf, F) == 0  # layers apart: no crossing
    # ... then tilt it so that it passes through the lower layer
    Vt = Vf.copy()
    Vt[half, 2] = 3e-3 - 0.2 * (V[half, 0] - 4.5 * h)  # from +2 mm at the fold to -6 mm at the far end
    n_cross = C.self_crossings(Vt, F)
    assert n_cross > 0
    edges, hit = C.crossing_edges(Vt, F)
    # every reported crossing is with a triangle that shares no vertex with the edge
    for e, t in zip(edges[hit >= 0], hit[hit >= 0]):
        assert not set(e) & set(F[t])


def test_edges_sharing_a_vertex_do_not_count():
    # a triangle hanging below the horizontal one from their shared vertex 0: edges 0-3 and 0-4
    # meet the plane only at vertex 0 (on the plane: perturbed, but never tested), edge 3-4 is below
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, -0.5], [0.5, 0.1, -0.5]], float) * 0.01
    assert C.self_crossings(V, np.array([[0, 1, 2], [0, 3, 4]])) == 0
    # the hanging triangle lifted through the other one, with vertex 5 of its own instead of 0:
    # both its edges from vertex 3 cross
    V2 = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, -0.5], [0.3, 0.3, 0.5], [0.35, 0.3, 0.5]], float) * 0.01
    assert C.self_crossings(V2, np.array([[0, 1, 2], [5, 3, 4]])) == 2


def test_touching_coplanar_and_degenerate_cases():
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    F2 = np.array([[0, 1, 2], [3, 4, 5]])

    def count(other):
        return C.self_crossings(np.vstack([tri, other]) * 0.01, F2)

    assert count([[0.2, 0.2, 0], [0.6, 0.2, 0], [0.2, 0.6, 0]]) == 0  # coplanar, overlapping
    assert count([[0.2, 0.2, 0], [0.2, 0.2, 1], [0.3, 0.2, 1]]) == 0  # touches the plane at an end point
    # edges 3-5 and 4-5 pass through the triangle; the zero-length edge 3-4 does not count
    assert count([[0.2, 0.2, 1], [0.2, 0.2, 1], [0.2, 0.2, -1]]) == 2
    # degenerate (collinear) target triangle: nothing crosses it
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0.5, 0, -1], [0.5, 0.1, 1], [0.4, 0.2, 1]], float)
    assert C.self_crossings(V * 0.01, F2) == 0


def test_segment_through_a_shared_edge_counts_once():
    # two triangles sharing edge 1-2 (a flat square) and a segment 3-4 through exactly the midpoint
    # of that edge: it crosses exactly one of the two, whichever way either triangle is oriented
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [1, 1, 0]], float) * 0.01
    P = np.rint(V / C.QUANTUM_M).astype(np.int64)
    for t1 in ((0, 1, 2), (0, 2, 1)):
        for t2 in ((1, 5, 2), (2, 5, 1)):
            for p, q in ((3, 4), (4, 3)):
                hits = [C.segment_crosses_triangle(P, p, q, *t, True) for t in (t1, t2)]
                assert sum(hits) == 1


def test_path_through_a_vertex_on_the_surface_counts_once():
    # a path of two edges (given as degenerate faces: edges only) whose middle vertex lies exactly
    # on a triangle: the path crosses once, not twice or never
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    chain = np.array([[0.2, 0.2, -1], [0.25, 0.25, 0], [0.2, 0.3, 1]], float)
    V = np.vstack([tri, chain]) * 0.01
    F = np.array([[0, 1, 2], [3, 4, 4], [4, 5, 5]])
    assert C.self_crossings(V, F) == 1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_on_random_soup(seed):
    rng = np.random.default_rng(seed)
    V = rng.uniform(0, 0.05, size=(60, 3))
    F = np.array([rng.choice(60, 3, replace=False) for _ in range(40)])
    edges, hit = C.crossing_edges(V, F)
    P = np.rint(V / C.QUANTUM_M).astype(np.int64)
    for e, h in zip(edges, hit):
        brute = any(C.segment_crosses_triangle(P, e[0], e[1], *f, True) for f in F if not set(e) & set(f))
        assert brute == (h >= 0)
    assert (hit >= 0).sum() > 0
