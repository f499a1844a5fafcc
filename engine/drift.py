"""Drift speeds relative to the garment's own rigid motion, for the equilibrium test in free space.

Why: with no body and nothing pinned, nothing holds a sewn garment in place. It keeps the small
momentum the sewing left it (momentum is conserved but for air drag and damping, which decay it
only slowly), so it drifts and spins slowly as a whole: the T-shirt in free space sewed (gap
0.38 mm) and then ran to the time cap (converged = false after 6.45 s simulated) because the
equilibrium test counted that rigid motion as motion. A garment in static equilibrium in free
space is one whose SHAPE no longer changes: so each window's best-fit rigid motion (Kabsch,
mass-weighted, per group of pieces joined by seams) is taken out before the drift speeds are
measured. With a body, or with pinned particles, rigid motion is real motion (sliding, swinging)
and is not removed.
"""

from __future__ import annotations

import numpy as np


def garment_groups(model) -> np.ndarray:
    """(N,) int: for every grid particle, the group of pieces it belongs to (pieces joined by any
    seam form one group); -1 for dead nodes."""
    n = len(model.pieces)
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in model.seam_pieces:
        parent[find(int(a))] = find(int(b))
    roots = np.array([find(i) for i in range(n)])
    pid = model.piece_id.reshape(-1)
    live = model.mass.reshape(-1) > 0
    return np.where(live & (pid >= 0), roots[np.clip(pid, 0, n - 1)], -1)


def rigid_fit(x0: np.ndarray, x1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x0 moved by the weighted best-fit rigid motion (rotation + translation) onto x1 (Kabsch)."""
    ws = w / w.sum()
    c0 = ws @ x0
    c1 = ws @ x1
    a, b = x0 - c0, x1 - c1
    u, _, vt = np.linalg.svd((a * ws[:, None]).T @ b)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0  # a proper rotation (no reflection)
    r = u @ np.diag([1.0, 1.0, d]) @ vt
    return a @ r + c1


def shape_drift_speed(x: np.ndarray, x_prev: np.ndarray, dt: float, groups: np.ndarray,
                      mass: np.ndarray) -> np.ndarray:
    """(N,) |x - rigid(x_prev)| / dt: each particle's speed over a window with its group's
    best-fit rigid motion over that window taken out (0 for particles in no group)."""
    out = np.zeros(len(x))
    for g in np.unique(groups[groups >= 0]):
        sel = np.nonzero(groups == g)[0]
        if len(sel) < 3:
            continue
        d = x[sel] - rigid_fit(x_prev[sel], x[sel], mass[sel])
        out[sel] = np.sqrt(np.einsum("ij,ij->i", d, d)) / dt
    return out
