"""engine.untangle: intersection contour minimization moves cloth that passed through cloth back out."""

from __future__ import annotations

import numpy as np

from engine.crossings import self_crossings
from engine.model import build_model
from engine.pattern import load_pattern
from engine.untangle import Untangle, cell_faces, icm_gradient, vertex_terms, gather
from engine.weld import welded_topology

B = 0.01  # m: the sheets' cell


def _grid(n, m, origin, du, dv, off):
    """An n x m grid of points origin + i du + j dv, two triangles per cell, ids from off."""
    ii, jj = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    X = np.asarray(origin) + ii[..., None] * np.asarray(du) + jj[..., None] * np.asarray(dv)
    f = []
    for i in range(n - 1):
        for j in range(m - 1):
            a, b, c, d = i * m + j, (i + 1) * m + j, (i + 1) * m + j + 1, i * m + j + 1
            f += [[a, b, c], [a, c, d]]
    return X.reshape(-1, 3), np.array(f, np.int64) + off


def _pierced(depth=0.0203):
    """A flat 20 x 20 cm sheet and a 7 x 7 cell sheet standing on one corner, pushed `depth` through it."""
    A, fa = _grid(21, 21, [0.0, 0.0, 0.0], [B, 0, 0], [0, B, 0], 0)
    s = B / np.sqrt(2.0)
    Bx, fb = _grid(8, 8, [0.1003, 0.1007, -depth], [0, s, s], [0, -s, s], len(A))
    return np.vstack([A, Bx]), np.vstack([fa, fb])


def test_two_sheets_that_intersect_come_apart():
    x, F = _pierced()
    assert self_crossings(x, F) > 10
    u = Untangle(F, np.ones(len(x)))
    n0, n1 = u.untangle(x, 100, 0.2 * B, stall=100)
    assert n0 > 10 and n1 == 0
    assert self_crossings(x, F) == 0  # the metric agrees
    assert np.isfinite(x).all() and np.abs(x).max() < 1.0


def test_the_contour_gradient_pulls_the_corner_back_through():
    """The standing sheet's lowest corner is below the flat one: its crossing edges' gradients point up
    (the edge side moves +G, the triangle side -G: the corner rises, the contour shortens)."""
    x, F = _pierced()
    u = Untangle(F, np.ones(len(x)))
    n = u.detect(x)
    ups = []
    for e, t in u.hits[:n]:
        p, q = u.edges[e]
        if p >= 441:  # an edge of the standing sheet through the flat one
            g = icm_gradient(x, p, q, u.opp[e], *F[t])
            ups.append(g[2])
    assert ups and sum(ups) > 0


def test_a_scene_without_crossings_is_untouched():
    x, F = _pierced(depth=-0.005)  # the corner 5 mm above the flat sheet
    assert self_crossings(x, F) == 0
    x0 = x.copy()
    assert Untangle(F, np.ones(len(x))).untangle(x, 50, 0.2 * B) == (0, 0)
    assert np.array_equal(x, x0)


def test_pinned_particles_do_not_move_and_runs_repeat():
    x, F = _pierced()
    im = np.ones(len(x))
    im[:441] = 0.0  # the flat sheet pinned: the standing one alone comes out
    y = x.copy()
    r1 = Untangle(F, im).untangle(x, 200, 0.2 * B, stall=200)
    r2 = Untangle(F, im).untangle(y, 200, 0.2 * B, stall=200)
    assert r1 == r2 and np.array_equal(x, y)
    x0, _ = _pierced()
    assert np.array_equal(x[:441], x0[:441])
    assert r1[1] < r1[0]  # (local ICM may stall short of 0 against a rigid sheet: a documented limit)


def test_mesh_vertices_are_their_particles_mix():
    """vertex_terms reproduces the exported (welded) mesh's vertex positions from the particles."""
    a = {"name": "a", "outline": [[0, 0], [20, 0], [25, 30], [0, 30]], "placement": {"translation": [-40, 0, 0]}}
    b = {"name": "b", "outline": [[0, 0], [0, 30], [-5, 30], [-20, 0]][::-1], "placement": {"translation": [40, 0, 0]}}
    pat = {"units": "cm", "cell_size": 2.0, "pieces": [a, b],
           "seams": [{"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                      "b": {"piece": "b", "from": 0, "to": 1, "dir": "+"}}]}
    model = build_model(load_pattern(pat))
    rng = np.random.default_rng(1)
    x = np.asarray(model.state(0).x) + rng.normal(0, 1e-3, (model.H * model.W, 3))
    from engine import kernels
    xe = np.zeros((len(model.pts.uv), 3))
    kernels.embedded_positions(x, model.emb.idx, model.emb.w, xe)
    for topo in (model.topology, welded_topology(model)):
        ptr, pid, pw = vertex_terms(model, topo)
        X = np.zeros((topo.n_vertices, 3))
        gather(x, ptr, pid, pw, X)
        assert np.allclose(X, topo.positions(x, xe), atol=1e-12)
    assert cell_faces(model).max() < model.H * model.W
