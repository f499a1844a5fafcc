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


class SpanDrift:
    """The positions at the last few equilibrium-window ends, for the drift over a longer span.

    Why: the equilibrium test's drift over one 20 ms window also counts a ringing of a few tenths
    of a mm whose period is near the window (25-50 Hz: a drift of 2 A / window, 1 cm/s for
    A = 0.1 mm), and mass-proportional damping takes such a ring down no faster than a swing.
    GarmentCode's s032 (godet dress) lay within 0.63 mm (q99) of its end state at 2.58 s while its
    20 ms drift stayed at 1.0-1.7 cm/s until 3.09 s; over 50 ms it was 0.9, over 100 ms 0.5 cm/s.
    A creep or a swing slower than the span drifts the same whatever the span; the ring does not."""

    def __init__(self, span: float, window: float):
        self.k = max(1, int(round(span / window)))  # windows per span
        self.marks: list[tuple[float, np.ndarray]] = []

    def reset(self) -> None:
        self.marks.clear()

    def push(self, t: float, x: np.ndarray) -> tuple[float, np.ndarray] | None:
        """Records (t, x) at a window's end; returns (t, x) one span back, or None if the drape has
        not run that long since the last reset."""
        self.marks.append((t, x.copy()))
        if len(self.marks) > self.k + 1:
            self.marks.pop(0)
        return self.marks[0] if len(self.marks) == self.k + 1 else None
