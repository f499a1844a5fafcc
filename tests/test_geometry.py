"""engine.geometry: Bezier evaluation and flattening, the arc-length Outline, rotations, placement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from engine import geometry
from engine.geometry import FLATTEN_TOL_M, MIN_CURVE_SEGMENTS, Outline

coord = st.integers(-400_000, 400_000).map(lambda i: i * 1e-6)  # metres, on a 1 um lattice
point = st.tuples(coord, coord)


def _dense_bezier(ctrl: np.ndarray, n: int = 4001) -> np.ndarray:
    """Bernstein-form evaluation (independent of de Casteljau in the module)."""
    t = np.linspace(0, 1, n)[:, None]
    if len(ctrl) == 3:
        return (1 - t) ** 2 * ctrl[0] + 2 * (1 - t) * t * ctrl[1] + t ** 2 * ctrl[2]
    return (1 - t) ** 3 * ctrl[0] + 3 * (1 - t) ** 2 * t * ctrl[1] + 3 * (1 - t) * t ** 2 * ctrl[2] + t ** 3 * ctrl[3]


def test_bezier_point_matches_bernstein_form():
    ctrl = np.array([[0.0, 0.0], [0.3, 0.5], [0.6, -0.2], [1.0, 0.1]])
    t = np.linspace(0, 1, 11)
    ref = _dense_bezier(ctrl, 11)
    assert np.allclose(geometry.bezier_point(ctrl, t), ref, atol=1e-15)
    q = ctrl[:3]
    assert np.allclose(geometry.bezier_point(q, t), _dense_bezier(q, 11), atol=1e-15)


@settings(max_examples=25)
@given(st.lists(point, min_size=3, max_size=4))
def test_flatten_bezier_within_tolerance(pts):
    """Every point of the true curve is within FLATTEN_TOL_M of the flattened polyline, and the
    polyline has >= 8 segments, starts at the first control point and omits the last."""
    ctrl = np.asarray(pts, dtype=float)
    flat = geometry.flatten_bezier(ctrl)
    assert len(flat) >= MIN_CURVE_SEGMENTS
    assert np.allclose(flat[0], ctrl[0])
    poly = np.vstack([flat, ctrl[-1:]])
    line = shapely.LineString(poly) if geometry.polyline_length(poly) > 0 else shapely.Point(ctrl[0])
    dense = _dense_bezier(ctrl)
    d = shapely.distance(line, shapely.points(dense))
    assert d.max() <= FLATTEN_TOL_M * (1 + 1e-6) + 1e-12
    # and the polyline's vertices lie on the curve
    d2 = shapely.distance(shapely.LineString(dense), shapely.points(flat))
    assert d2.max() < 1e-6


def test_flatten_bezier_refines_tight_curves():
    ctrl = np.array([[0.0, 0.0], [0.5, 1.0], [1.0, 0.0]])  # 1 m wide, strongly bent
    flat = geometry.flatten_bezier(ctrl)
    assert len(flat) > MIN_CURVE_SEGMENTS  # 8 segments would deviate by ~4 mm
    coarse = geometry.flatten_bezier(ctrl, tol=1e-2)
    assert len(coarse) < len(flat)


def _square_outline(side: float = 0.4) -> Outline:
    pts = np.array([[0, 0], [side, 0], [side, side], [0, side]], dtype=float)
    return Outline(pts, np.arange(4))


def test_outline_arclength_basics():
    ol = _square_outline(0.4)
    assert ol.length == pytest.approx(1.6)
    assert np.allclose(ol.vertex_s, [0, 0.4, 0.8, 1.2])
    p = ol.point_at(np.array([0.0, 0.2, 0.4, 1.4, 1.6, 1.8, -0.2]))
    assert np.allclose(p, [[0, 0], [0.2, 0], [0.4, 0], [0, 0.2], [0, 0], [0.2, 0], [0, 0.2]])


@settings(max_examples=40)
@given(st.lists(st.tuples(st.floats(0.05, 0.3), st.floats(0, 2 * math.pi)), min_size=3, max_size=10, unique_by=lambda t: round(t[1], 2)),
       st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=20))
def test_point_at_lies_on_outline_and_matches_shapely_arclength(polar, fracs):
    polar = sorted(polar, key=lambda t: t[1])
    pts = np.array([[r * math.cos(a), r * math.sin(a)] for r, a in polar])
    ol = Outline(pts, np.arange(len(pts)))
    ring = shapely.LinearRing(pts)
    assert ol.length == pytest.approx(ring.length, rel=1e-12)
    s = np.asarray(fracs) * ol.length
    p = ol.point_at(s)
    assert shapely.distance(ring, shapely.points(p)).max() < 1e-12
    proj = ring.project(shapely.points(p))
    want = np.mod(s, ol.length)
    diff = np.abs(proj - want)
    diff = np.minimum(diff, ol.length - diff)  # s = 0 and s = L are the same point
    assert diff.max() < 1e-9


@pytest.mark.parametrize("s0,direction,length", [(0.1, 1, 0.5), (1.5, 1, 0.3), (0.1, -1, 0.5), (0.5, -1, 1.2),
                                                 (0.0, 1, 1.6), (0.4, -1, 0.4)])
def test_stretch_points(s0, direction, length):
    ol = _square_outline(0.4)
    p = ol.stretch_points(s0, direction, length)
    assert np.allclose(p[0], ol.point_at(np.array([s0]))[0])
    assert np.allclose(p[-1], ol.point_at(np.array([s0 + direction * length]))[0])
    assert geometry.polyline_length(p) == pytest.approx(length, abs=1e-12)
    ring = shapely.LinearRing(ol.points)
    assert shapely.distance(ring, shapely.points(p)).max() < 1e-12


def test_polyline_length():
    assert geometry.polyline_length(np.array([[0, 0], [3, 4], [3, 0]])) == pytest.approx(9.0)
    assert geometry.polyline_length(np.array([[0, 0, 0], [1, 2, 2]])) == pytest.approx(3.0)


@settings(max_examples=30)
@given(st.tuples(st.floats(-180, 180), st.floats(-180, 180), st.floats(-180, 180)))
def test_rotation_is_proper_and_follows_zyx_convention(deg):
    R = geometry.rotation_xyz(deg)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    Rx = geometry.rotation_xyz((deg[0], 0, 0))
    Ry = geometry.rotation_xyz((0, deg[1], 0))
    Rz = geometry.rotation_xyz((0, 0, deg[2]))
    assert np.allclose(R, Rz @ Ry @ Rx, atol=1e-12)


def test_single_axis_rotations():
    assert np.allclose(geometry.rotation_xyz((90, 0, 0)) @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(geometry.rotation_xyz((0, 90, 0)) @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(geometry.rotation_xyz((0, 0, 90)) @ [1, 0, 0], [0, 1, 0])


def test_place_without_wrap_is_rigid():
    uv = np.array([[0, 0], [0.3, 0], [0.3, 0.2]])
    R = geometry.rotation_xyz((10, 20, 30))
    t = np.array([0.1, 1.0, -0.2])
    p = geometry.place(uv, t, R)
    ref = np.column_stack([uv, np.zeros(3)]) @ R.T + t
    assert np.allclose(p, ref)


@pytest.mark.parametrize("axis", ["v", "u"])
def test_wrap_preserves_lengths_and_curls_away_from_outside(axis):
    r, at = 0.18, 0.1
    s = np.linspace(-0.2, 0.4, 601)
    other = np.full_like(s, 0.05)
    uv = np.column_stack([s, other]) if axis == "v" else np.column_stack([other, s])
    p = geometry.place(uv, np.zeros(3), np.eye(3), r, axis, at)
    k = 0 if axis == "v" else 1
    # the wrapped line is an arc of the cylinder: its length is the flat length
    assert geometry.polyline_length(p) == pytest.approx(0.6, rel=1e-4)
    # the coordinate along the cylinder axis is untouched, z <= 0 (away from +z), on the cylinder
    assert np.allclose(p[:, 1 - k], 0.05)
    assert (p[:, 2] <= 1e-15).all()
    assert np.allclose((p[:, k] - at) ** 2 + (p[:, 2] + r) ** 2, r * r)
    # the line u = at (v = at) stays in place
    i0 = np.argmin(np.abs(s - at))
    assert np.allclose(p[i0], [*uv[i0], 0.0])
