"""Move GarmentCode panels from GarmentCode's mean body to another body (`--fit-body`).

GarmentCode places its panels 4-10 cm off its own 1.72 m "mean_all" body. On a different body
(our 1.666 m mannequin, a scan) those places are wrong: a waistband hangs at the wrong height,
a front panel starts inside a deeper chest. The fit is deliberately simple and never changes a
panel's shape or rotation, only its translation:

1. Torso frame of each body: height (feet to crown), and, averaged over four horizontal
   cross-sections at 52-70 % of the height (hips to chest), the torso's x centre and width and its
   z centre and depth (the bounding box of the largest closed cross-section: arms are smaller).
2. Each panel's reference point (the centroid of its placed outline) is mapped per axis:
   y' = y0' + (y - y0) H'/H, x' = xc' + (x - xc) W'/W, z' = zc' + (z - zc) D'/D; the panel is
   translated by the difference.
3. Kept off the skin: a panel whose outline or interior comes closer than CLEARANCE_M to the target
   body (signed distance field) is moved by the shortest push (2.5 mm steps, up to 30 cm) along its
   outside normal, away from the body's axis, or up, that clears it.

GarmentCode's own body is not bundled (its body model is GPL-3.0); its frame is stored below as
numbers measured from it (tests/test_garmentcode.py measures the mesh again and compares).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Union

import numpy as np

from . import geometry

SLICE_FRACTIONS = (0.52, 0.58, 0.64, 0.70)  # of the height: hips, waist, under bust, chest
CLEARANCE_M = 0.015  # panels start at least this far off the skin
PUSH_STEPS_M = np.arange(0.0025, 0.3001, 0.0025)  # trial pushes, shortest first


@dataclass(frozen=True)
class BodyFrame:
    """Where a body's torso is: metres, world frame (+y up, +z front)."""

    y0: float  # feet
    height: float
    xc: float
    width: float
    zc: float
    depth: float


# measured from GarmentCode's mean_all body (assets/bodies/mean_all.obj at GarmentCode d449629) with
# body_frame(); the test measures tests/data/bodies/garmentcode_mean_all.obj again
GARMENTCODE_MEAN_ALL = BodyFrame(y0=0.0, height=1.7199, xc=0.0007, width=0.3291, zc=0.0065, depth=0.2478)


def body_frame(vertices: np.ndarray, faces: np.ndarray) -> BodyFrame:
    """The torso frame of a body mesh (see the module docstring): the largest closed cross-section
    of each slice is the torso (arms and hands are smaller)."""
    import shapely
    import trimesh
    V = np.asarray(vertices, dtype=np.float64)
    mesh = trimesh.Trimesh(V, np.asarray(faces), process=False)
    y0, y1 = float(V[:, 1].min()), float(V[:, 1].max())
    H = y1 - y0
    boxes = []
    for f in SLICE_FRACTIONS:
        seg = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 1, 0], plane_origin=[0, y0 + f * H, 0])
        if len(seg) == 0:
            continue
        # the cut's segments joined into closed loops (ends snapped to 1 um so they meet exactly)
        merged = shapely.line_merge(shapely.MultiLineString(list(np.round(seg[:, :, [0, 2]], 6))))
        loops = [shapely.Polygon(g.coords) for g in shapely.get_parts(merged) if g.is_ring]
        if loops:
            boxes.append(max(loops, key=lambda q: q.area).bounds)  # (xmin, zmin, xmax, zmax)
    if not boxes:
        raise ValueError("cannot find the torso of the body to fit to (no closed cross-section at hip to "
                         "chest height)")
    b = np.asarray(boxes)
    return BodyFrame(y0=y0, height=H, xc=float(np.mean((b[:, 0] + b[:, 2]) / 2)), width=float(np.mean(b[:, 2] - b[:, 0])),
                     zc=float(np.mean((b[:, 1] + b[:, 3]) / 2)), depth=float(np.mean(b[:, 3] - b[:, 1])))


def map_point(p: np.ndarray, src: BodyFrame, dst: BodyFrame) -> np.ndarray:
    """The per-axis map of step 2 (metres)."""
    p = np.asarray(p, dtype=np.float64)
    return np.array([dst.xc + (p[..., 0] - src.xc) * dst.width / src.width,
                     dst.y0 + (p[..., 1] - src.y0) * dst.height / src.height,
                     dst.zc + (p[..., 2] - src.zc) * dst.depth / src.depth]).T


def _piece_points(piece: dict, unit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(world outline + interior samples in m, outward normal, centroid, rotation) of a converted piece."""
    import shapely
    pl = piece["placement"]
    R = geometry.rotation_xyz(tuple(pl["rotation_deg"]))
    t = np.asarray(pl["translation"], dtype=np.float64) * unit
    uv = np.asarray(piece["outline"], dtype=np.float64) * unit
    pts = [uv]
    for c in piece.get("curves", []):
        k = c["edge"]
        ctrl = np.vstack([uv[k], np.asarray(c["control"]) * unit, uv[(k + 1) % len(uv)]])
        pts.append(geometry.bezier_point(ctrl, np.linspace(0, 1, 9)[1:-1]))
    ring = np.vstack(pts)
    poly = shapely.Polygon(uv).buffer(0)
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 12), np.linspace(lo[1], hi[1], 12)), -1).reshape(-1, 2)
    inside = g[shapely.contains_xy(poly, g[:, 0], g[:, 1])] if not poly.is_empty else g[:0]
    P = geometry.place(np.vstack([ring, inside]), t, R)
    return P, R[:, 2], geometry.place(ring, t, R).mean(axis=0), R


def _push_off(b, P: np.ndarray, n: np.ndarray, c: np.ndarray, frame: BodyFrame, clearance: float) -> np.ndarray:
    """The shortest move, along the panel's outside normal, away from the body's axis (horizontally)
    or up, that takes every point P at least `clearance` off the skin (zero if they already are).
    Several directions: a hood side pushed along its normal alone would have to clear the whole
    shoulder below it; lifted a little it clears it at once."""
    phi, _ = b.sample(P)
    if phi.min() >= clearance:
        return np.zeros(3)
    radial = np.array([c[0] - frame.xc, 0.0, c[2] - frame.zc])
    dirs = [n] + ([radial / np.linalg.norm(radial)] if np.linalg.norm(radial) > 1e-6 else []) + [np.array([0.0, 1.0, 0.0])]
    best, best_phi = None, -np.inf
    for t in PUSH_STEPS_M:
        for u in dirs:
            m = float(b.sample(P + t * u)[0].min())
            if m >= clearance:
                return t * u
            if m > best_phi:
                best, best_phi = t * u, m
    return best


def fit_placement(pattern: dict, body: Any, src: BodyFrame = GARMENTCODE_MEAN_ALL,
                  clearance: float = CLEARANCE_M) -> dict:
    """A converted GarmentCode pattern (our format) with its panels moved onto `body`.

    body: "default", a mesh path, or an engine.body.Body. Returns a new dict; shapes, rotations
    and seams are unchanged.
    """
    from .body import Body, load_body
    from .pattern import UNIT_M
    b: Body = body if isinstance(body, Body) else load_body(body)
    if b is None:
        raise ValueError("--fit-body needs a body (default or a mesh file), not none")
    dst = body_frame(b.vertices, b.faces)
    unit = UNIT_M[pattern["units"]]
    out = copy.deepcopy(pattern)
    for pc in out["pieces"]:
        P, n, c, _ = _piece_points(pc, unit)
        shift = map_point(c, src, dst) - c
        shift = shift + _push_off(b, P + shift, n, c + shift, dst, clearance)
        pc["placement"]["translation"] = (np.asarray(pc["placement"]["translation"]) + shift / unit).tolist()
    return out


def fit_source(pattern: Union[str, bytes, Any, dict], body: Any) -> dict:
    """`assemble --fit-body`: a GarmentCode specification (path/text/dict) converted and fitted to body."""
    from pathlib import Path

    from .garmentcode import convert, is_garmentcode
    from .pattern import Problem, PatternError, _read_json
    data = _read_json(pattern)
    if not is_garmentcode(data):
        raise PatternError([Problem("error", "options fit_body", "fitting the placement to a body needs a "
                                    "GarmentCode specification (our own patterns are placed for their body)")])
    name = pattern.stem.removesuffix("_specification") if isinstance(pattern, Path) else None
    return fit_placement(convert(data, name=name), body)
