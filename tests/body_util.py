"""Small hand-made bodies shared by several test modules, and a sewn end state to judge on them."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np


def revolution_mesh(radius: Callable[[np.ndarray], np.ndarray], segments: int,
                    y0: float = 0.3, y1: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """A closed body of revolution round the y axis: `segments`-sided rings every cm from y0 to y1 m,
    radius(y) m, capped at both ends (vertices, faces; outward-facing triangles)."""
    ys = np.arange(y0, y1 + 1e-4, 0.01)
    a = 2 * math.pi * np.arange(segments) / segments
    V = [np.column_stack([r * np.cos(a), np.full(segments, y), r * np.sin(a)]) for y, r in zip(ys, radius(ys))]
    V = np.vstack(V + [[[0, ys[0], 0]], [[0, ys[-1], 0]]])
    F = []
    for i in range(len(ys) - 1):
        for j in range(segments):
            a0, a1 = i * segments + j, i * segments + (j + 1) % segments
            F += [[a0, a1 + segments, a1], [a0, a0 + segments, a1 + segments]]
    lo, hi, top = len(V) - 2, len(V) - 1, (len(ys) - 1) * segments
    for j in range(segments):
        F += [[lo, j, (j + 1) % segments], [hi, top + (j + 1) % segments, top + j]]
    return V, np.asarray(F)


def sewn(model) -> np.ndarray:
    """The embedded points as placed, each seam pair at its midpoint (the test's 'end of the run')."""
    pts = model.pts
    xe = np.array(model.emb_x0, dtype=np.float64)
    mid = 0.5 * (xe[pts.pair_a] + xe[pts.pair_b])
    xe[pts.pair_a], xe[pts.pair_b] = mid, mid
    return xe
