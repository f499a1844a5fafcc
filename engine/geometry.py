"""Plane geometry of pattern outlines: Bezier flattening, arc length, and 3D placement.

Everything here is in metres (pattern units are converted at the edge, in engine.pattern).
"""

from __future__ import annotations

import math

import numpy as np

FLATTEN_TOL_M = 1e-4  # chord-to-curve deviation bound when flattening Bezier edges (0.1 mm)
MIN_CURVE_SEGMENTS = 8


def bezier_point(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """De Casteljau evaluation of a Bezier curve with control points ctrl (k, 2) at parameters t."""
    pts = np.repeat(ctrl[None, :, :], len(t), axis=0)
    tt = t[:, None]
    while pts.shape[1] > 1:
        pts = (1.0 - tt)[:, :, None] * pts[:, :-1] + tt[:, :, None] * pts[:, 1:]
    return pts[:, 0]


def flatten_bezier(ctrl: np.ndarray, tol: float = FLATTEN_TOL_M) -> np.ndarray:
    """Points (excluding the last control point) of a polyline within `tol` of the curve.

    Uniform refinement: doubles the segment count until the midpoints of all chords are within
    tol of the curve (for quadratic/cubic Beziers the chord error is maximal near the midpoint).
    One curve of flatten_beziers, so both follow the same refinement.
    """
    return flatten_beziers(np.asarray(ctrl, dtype=np.float64)[None], tol)[0]


def flatten_beziers(ctrls: np.ndarray, tol: float = FLATTEN_TOL_M) -> list[np.ndarray]:
    """flatten_bezier for m curves of one degree at once (ctrls (m, k, 2)), with the same points:
    the same refinement per curve, evaluated for all the curves still refining in one array."""
    ctrls = np.asarray(ctrls, dtype=np.float64)
    out: list[np.ndarray] = [None] * len(ctrls)  # type: ignore[list-item]
    todo = np.arange(len(ctrls))
    n = MIN_CURVE_SEGMENTS
    while len(todo):
        t = np.linspace(0.0, 1.0, n + 1)
        p = _bezier_points(ctrls[todo], t)
        mid = _bezier_points(ctrls[todo], (t[:-1] + t[1:]) / 2)
        err = np.linalg.norm(mid - (p[:, :-1] + p[:, 1:]) / 2, axis=2).max(axis=1)
        done = (err <= tol) | (n >= 4096)
        for j in np.flatnonzero(done):
            out[todo[j]] = p[j, :-1]
        todo = todo[~done]
        n *= 2
    return out


def _bezier_points(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """bezier_point for m curves: ctrl (m, k, 2) -> (m, len(t), 2), the same arithmetic."""
    pts = np.repeat(ctrl[:, None, :, :], len(t), axis=1)
    tt = t[None, :, None, None]
    while pts.shape[2] > 1:
        pts = (1.0 - tt) * pts[:, :, :-1] + tt * pts[:, :, 1:]
    return pts[:, :, 0]


class Outline:
    """A closed flattened outline with arc-length parametrisation.

    `points` (n, 2): the flattened polyline in FILE order (not closed; the last point connects to
    the first). `vertex_s[i]`: arc length of the file's vertex i from vertex 0, increasing vertex
    order. `length`: the perimeter.
    """

    def __init__(self, points: np.ndarray, vertex_index: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64)
        seg = np.roll(self.points, -1, axis=0) - self.points
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])  # cum[k] = s of points[k]
        self.length = float(self.cum[-1])
        self.vertex_s = self.cum[vertex_index]

    def point_at(self, s: np.ndarray) -> np.ndarray:
        """Points on the exact (flattened) outline at arc lengths s (wrapped modulo the perimeter)."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.length)
        k = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.points) - 1)
        t = (s - self.cum[k]) / np.where(self.seg_len[k] > 0, self.seg_len[k], 1.0)
        a = self.points[k]
        b = self.points[(k + 1) % len(self.points)]
        return a + (b - a) * t[:, None]

    def stretch_points(self, s0: float, direction: int, length: float) -> np.ndarray:
        """The polyline from arc length s0 walking `length` in `direction` (+1/-1), as points."""
        s1 = s0 + direction * length
        inner = self.cum[:-1]
        if direction > 0:
            lo, hi = s0, s1
        else:
            lo, hi = s1, s0
        # outline vertices strictly inside the stretch, unwrapped over up to two laps
        cand = np.concatenate([inner - self.length, inner, inner + self.length])
        sel = cand[(cand > lo) & (cand < hi)]
        s = np.concatenate([[lo], np.sort(sel), [hi]])
        if direction < 0:
            s = s[::-1]
        return self.point_at(s)


def polyline_length(p: np.ndarray) -> float:
    """Length of an open polyline (k, d)."""
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def rotation_xyz(deg: tuple[float, float, float]) -> np.ndarray:
    """R = Rz @ Ry @ Rx for intrinsic XYZ Euler angles in degrees (GarmentCode's convention)."""
    rx, ry, rz = (math.radians(a) for a in deg)
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def place(uv: np.ndarray, translation: np.ndarray, rotation: np.ndarray,
          wrap_radius: float | None = None, wrap_axis: str = "v", wrap_at: float = 0.0) -> np.ndarray:
    """Map piece-plane points (k, 2) to world 3D: wrap on a cylinder, rotate, translate.

    The cylinder (optional) has its axis parallel to the piece's v (or u) axis through u = wrap_at
    (or v = wrap_at) at depth z = -radius, so the piece curls away from its outside (+z): lengths
    along the piece are preserved.
    """
    uv = np.asarray(uv, dtype=np.float64)
    p = np.zeros((len(uv), 3))
    p[:, :2] = uv
    if wrap_radius is not None and wrap_radius > 0:
        r = wrap_radius
        k = 0 if wrap_axis == "v" else 1
        ang = (uv[:, k] - wrap_at) / r
        p[:, k] = wrap_at + r * np.sin(ang)
        p[:, 2] = r * np.cos(ang) - r
    return p @ rotation.T + translation
