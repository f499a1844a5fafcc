"""Ties and affine frames of all outline points of one piece at once: the common case of
engine/seams.py embed_points, vectorised so validation of the largest accepted patterns stays
bounded (it was ~1 ms a point in Python).

Each step does what seams._ties / seams._frame / seams._affine_weights do for one point, with the
same floating-point operations in the same memory layout (numpy's linalg and matmul are gufuncs:
a stack of 3x3 systems is solved by the very LAPACK call one system is), so the results are
bit-identical. A point the batch cannot finish (no visible edge particle within 1.5 b, a frame that
needs a wider search, a residual too close to its acceptance threshold to trust) is marked not
done, and embed_points gives it to the per-point code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

WINDOW = 6  # nodes per axis around each point: floor(f) - 2 .. floor(f) + 3 holds all within 2.5 cells
CHUNK = 4096  # points per batch (a (CHUNK, 64) window of nodes)


@dataclass(frozen=True)
class Rules:
    """What engine/seams.py decides (passed in, so this module does not import it): the radii in
    cells, the most weights a point has, and its one-point weights (seams._affine_weights)."""

    tie_radius: float
    frame_radius: float
    max_weights: int
    affine_one: Callable[[np.ndarray, np.ndarray, float], Optional[np.ndarray]]


def affine_weights_many(X: np.ndarray, T: np.ndarray, scale: float, one: Callable
                        ) -> tuple[np.ndarray, np.ndarray]:
    """seams._affine_weights (`one`) for a stack: X (m, k, 2) frames, T (m, 2) targets. Returns
    (ok, w); rows whose acceptance test is within a factor 4 of its threshold are recomputed by
    `one`, one by one."""
    m, k, _ = X.shape
    w = np.zeros((m, k))
    ok = np.zeros(m, dtype=bool)
    if m == 0 or k < 3:
        return ok, w
    phi = np.exp(-(((X - T[:, None, :]) ** 2).sum(axis=2) / (scale * scale)))
    At = np.empty((m, k, 3))  # A^T, C-ordered: each A slice is F-ordered, as vstack makes it
    At[:, :, :2] = X - T[:, None, :]
    At[:, :, 2] = 1.0
    A = At.transpose(0, 2, 1)
    G = (A * phi[:, None, :]) @ At
    ev = np.linalg.eigvalsh(G)
    good = np.flatnonzero(ev[:, 0] > ev[:, -1] * 1e-10)
    if len(good) == 0:
        return ok, w
    c = np.broadcast_to(np.array([0.0, 0.0, 1.0])[:, None], (len(good), 3, 1))
    wg = phi[good] * (At[good] @ np.linalg.solve(G[good], c))[..., 0]
    err_sum = np.abs(wg.sum(axis=1) - 1.0)
    res = (wg[:, None, :] @ X[good])[:, 0, :] - T[good]
    err_pos = np.sqrt((res ** 2).sum(axis=1))
    w[good] = wg
    ok[good] = (err_sum <= 1e-12) & (err_pos <= 1e-11)
    unsure = ((err_sum > 0.25e-12) & (err_sum < 4e-12)) | ((err_pos > 0.25e-11) & (err_pos < 4e-11))
    for r in good[np.flatnonzero(unsure)]:
        wr = one(X[r], T[r], scale)
        ok[r] = wr is not None
        w[r] = wr if wr is not None else 0.0
    return ok, w


def _window(grid, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d, flat) of the live nodes around each point, nearest first, equal distances in row-major
    order (as _Near sorts them); dead or out-of-grid slots have d = inf."""
    ny, nx = grid.shape
    f = (P @ grid.frame - grid.origin) / grid.cell
    off = np.arange(WINDOW) - 2
    ii = (np.floor(f[:, 1]).astype(np.int64)[:, None, None] + off[None, :, None]).repeat(WINDOW, axis=2)
    jj = (np.floor(f[:, 0]).astype(np.int64)[:, None, None] + off[None, None, :]).repeat(WINDOW, axis=1)
    ii, jj = ii.reshape(len(P), -1), jj.reshape(len(P), -1)
    inside = (ii >= 0) & (ii < ny) & (jj >= 0) & (jj < nx)
    ii, jj = np.clip(ii, 0, ny - 1), np.clip(jj, 0, nx - 1)
    d = np.linalg.norm(grid.uv[ii, jj] - P[:, None, :], axis=-1)
    d = np.where(inside & grid.mask[ii, jj], d, np.inf)
    flat = ii * nx + jj
    order = np.lexsort((flat, d), axis=-1)
    return np.take_along_axis(d, order, axis=1), np.take_along_axis(flat, order, axis=1)


def _first(sel: np.ndarray, limit: np.ndarray | int) -> np.ndarray:
    """sel (m, n) bool -> keep only the first `limit` (per row) True entries."""
    return sel & (np.cumsum(sel, axis=1) <= np.broadcast_to(limit, (len(sel),))[:, None])


def _visible_where(grid, P: np.ndarray, flat: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """sel & (the segment from P[row] to node flat[row, col] is visible), one call for all."""
    r, c = np.nonzero(sel)
    out = np.zeros_like(sel)
    out[r, c] = grid.visible(P[r], grid.uv.reshape(-1, 2)[flat[r, c]])
    return out


def _columns(*sels: np.ndarray) -> np.ndarray:
    """Column indices of each row's selected entries, those of sels[0] first (in column order),
    then those of sels[1], ...; -1 padded."""
    m = len(sels[0])
    cols = np.full((m, sum(s.shape[1] for s in sels)), -1, dtype=np.int64)
    base = np.zeros(m, dtype=np.int64)
    for sel in sels:
        r, c = np.nonzero(sel)
        cols[r, base[r] + np.cumsum(sel, axis=1)[r, c] - 1] = c
        base = base + sel.sum(axis=1)
    return cols


def _weights_by_count(grid, P: np.ndarray, flat: np.ndarray, cols: np.ndarray, scale: float, rules: Rules
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Affine weights of each row's nodes flat[row, cols[row]] (in that order; -1 ends a row),
    rows grouped by count. Returns (ok, nodes (m, max_weights) -1 padded, w (m, max_weights))."""
    mw = rules.max_weights
    m = len(P)
    cnt = (cols >= 0).sum(axis=1)
    nodes = np.full((m, mw), -1, dtype=np.int64)
    w = np.zeros((m, mw))
    ok = np.zeros(m, dtype=bool)
    uv = grid.uv.reshape(-1, 2)
    for k in np.unique(cnt):
        if k == 0 or k > mw:
            continue
        rows = np.flatnonzero(cnt == k)
        pick = np.take_along_axis(flat[rows], cols[rows, :k], axis=1)
        okk, wk = affine_weights_many(uv[pick], P[rows], scale, rules.affine_one)
        nodes[rows, :k], w[rows, :k], ok[rows] = pick, wk, okk
    return ok, nodes, w


def embed_many(grid, edge: np.ndarray, P: np.ndarray, naive: bool, rules: Rules
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ties (seams._ties) and, where they are collinear, the first frame (seams._frame: the
    visible particles within 2.5 b, weighted on b) of points P (m, 2) on the outline, in chunks.
    Returns (done, nodes (m, max_weights) grid flat indices -1 padded, w, n_ties); rows not done
    are left to the per-point code."""
    mw = rules.max_weights
    m = len(P)
    done = np.zeros(m, dtype=bool)
    nodes = np.full((m, mw), -1, dtype=np.int64)
    w = np.zeros((m, mw))
    nt = np.zeros(m, dtype=np.int64)
    for c0 in range(0, m, CHUNK):
        sl = slice(c0, min(m, c0 + CHUNK))
        done[sl], nodes[sl], w[sl], nt[sl] = _embed_chunk(grid, edge, np.ascontiguousarray(P[sl]), naive, rules)
    return done, nodes, w, nt


def _embed_chunk(grid, edge: np.ndarray, P: np.ndarray, naive: bool, rules: Rules):
    mw = rules.max_weights
    b = grid.cell
    m = len(P)
    d, flat = _window(grid, P)
    near = np.isfinite(d)
    cand = near & (d <= rules.tie_radius * b * (1 + 1e-9)) & edge.reshape(-1)[flat]
    ties = _first(_visible_where(grid, P, flat, cand), mw)
    nt = ties.sum(axis=1)
    has = nt > 0
    nodes = np.full((m, mw), -1, dtype=np.int64)
    w = np.zeros((m, mw))
    if naive:
        first = np.argmax(ties, axis=1)
        nodes[has, 0], w[has, 0] = flat[has, first[has]], 1.0
        return has, nodes, w, np.where(has, 1, 0)
    ok, nodes, w = _weights_by_count(grid, P, flat, _columns(ties), b, rules)
    ok &= has
    need = np.flatnonzero(has & ~ok)  # collinear (or too few) ties: complete the frame
    if len(need):
        Pn, dn, fn, tn = P[need], d[need], flat[need], ties[need]
        others = (dn <= rules.frame_radius * b) & ~tn
        extra = _first(_visible_where(grid, Pn, fn, others), mw - nt[need])
        okf, nf, wf = _weights_by_count(grid, Pn, fn, _columns(tn, extra), b, rules)
        ok[need], nodes[need], w[need] = okf, nf, wf
    return ok, nodes, w, nt
