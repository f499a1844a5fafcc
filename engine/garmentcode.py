"""GarmentCode sewing-pattern specifications (`*_specification.json`), read directly.

GarmentCode (ETH Zurich; Korosteleva & Sorkine-Hornung, SIGGRAPH Asia 2023) writes a pattern as
panels (2D vertices, an edge loop with straight / quadratic / cubic / circular-arc edges, a 3D
translation and XYZ Euler rotation) and stitches (pairs of panel edges). `convert` turns one into
our format (patterns/FORMAT.md, "GarmentCode specifications") without losing anything: every
edge, every stitch, every unit; what it cannot represent is an error naming panel and edge.

Conventions taken from GarmentCode's own reader (pygarment.meshgen / pygarment.pattern):
- a control point (u, v) relative to an edge start -> end is start + u d + v perp(d), d = end - start,
  perp(x, y) = (-y, x);
- a circle edge [radius, large_arc, right] is an SVG arc with rx = ry = radius, no rotation,
  sweep = right (svgpathtools.Arc), a radius too small for the chord scaled up as SVG does;
- R = Rz @ Ry @ Rx of the Euler degrees (euler_xyz_to_R), world = R (x, y, 0) + translation;
- the panel's outside is the normal of its loop (counter-clockwise: +z; `Panel.autonorm` points it
  away from the body);
- a stitch joins the END of its first edge to the START of its second; a third entry
  "right_wrong" joins start to start and end to end.
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import numpy as np

from .geometry import flatten_bezier
from .problems import PatternError, Problem

# an arc is split into cubic pieces whose radial error is at most this (metres): well inside the
# 0.1 mm the flattened outline is allowed (engine.geometry.FLATTEN_TOL_M)
ARC_TOL_M = 1e-5
UNIT_BY_UIM = {100: "cm", 1000: "mm", 1: "m"}  # units_in_meter -> our unit name, kept as written
PANEL_KEYS = {"translation", "rotation", "vertices", "edges", "label"}
EDGE_KEYS = {"endpoints", "curvature", "label"}
CURVE_KINDS = ("quadratic", "cubic", "circle")


class GarmentCodeError(PatternError):
    """A GarmentCode specification that cannot be converted (every problem, each naming panel/edge)."""


def is_garmentcode(data: Any) -> bool:
    """A GarmentCode specification: {"pattern": {"panels": {...}, "stitches": [...]}, "properties": ...}."""
    if not isinstance(data, dict) or "pieces" in data:
        return False
    pat = data.get("pattern")
    if isinstance(pat, dict) and isinstance(pat.get("panels"), dict):
        return True
    props = data.get("properties")
    return isinstance(props, dict) and ("units_in_meter" in props or "curvature_coords" in props)


# ---------------------------------------------------------------------------------------------
# edge geometry (panel plane, file units)

def perp(d: np.ndarray) -> np.ndarray:
    """GarmentCode's perpendicular: perp(x, y) = (-y, x) (a left turn)."""
    return np.array([-d[1], d[0]], dtype=np.float64)


def rel_to_abs(start: Sequence[float], end: Sequence[float], rel: Sequence[float]) -> np.ndarray:
    """A control point given relative to the edge: start + u (end - start) + v perp(end - start)."""
    s, e = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    d = e - s
    return s + float(rel[0]) * d + float(rel[1]) * perp(d)


def arc_center(p0: np.ndarray, p1: np.ndarray, radius: float, large_arc: bool, sweep: bool
               ) -> tuple[np.ndarray, float, float, float]:
    """SVG endpoint arc -> (centre, radius, start angle, signed sweep angle), rx = ry, no rotation.

    sweep (GarmentCode's `right`) True walks the arc with increasing angle (counter-clockwise in the
    panel's x-right, y-up plane). A radius shorter than half the chord is scaled up to it (SVG rule).
    """
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    h = (p0 - p1) / 2.0  # x1', y1' of SVG implementation notes F.6.5 (no rotation)
    d2 = float(h @ h)
    r = max(abs(float(radius)), math.sqrt(d2))
    coef = math.sqrt(max(0.0, (r * r - d2) / d2))
    if bool(large_arc) == bool(sweep):
        coef = -coef
    c = coef * np.array([h[1], -h[0]]) + (p0 + p1) / 2.0
    a0 = math.atan2(p0[1] - c[1], p0[0] - c[0])
    a1 = math.atan2(p1[1] - c[1], p1[0] - c[0])
    da = a1 - a0
    if sweep and da < 0:
        da += 2 * math.pi
    elif not sweep and da > 0:
        da -= 2 * math.pi
    return c, r, a0, da


def arc_cubics(p0: np.ndarray, p1: np.ndarray, radius: float, large_arc: bool, sweep: bool, tol: float
               ) -> list[np.ndarray]:
    """The arc as cubic Beziers, each (4, 2) [start, c1, c2, end], radial error <= tol (file units).

    Pieces of equal angle phi; a cubic with handles 4/3 tan(phi/4) r deviates from the circle by
    about r phi^6 / 55296 (so 90 deg pieces of a 1 m circle are 0.27 mm off; we use more pieces).
    The first start and the last end are the given endpoints exactly.
    """
    c, r, a0, da = arc_center(p0, p1, radius, large_arc, sweep)
    phi_max = min(math.pi / 2, (55296.0 * tol / r) ** (1 / 6))
    n = max(1, math.ceil(abs(da) / phi_max - 1e-9))
    phi = da / n
    k = 4.0 / 3.0 * math.tan(phi / 4.0)
    out = []
    for i in range(n):
        t0, t1 = a0 + i * phi, a0 + (i + 1) * phi
        q0 = c + r * np.array([math.cos(t0), math.sin(t0)])
        q3 = c + r * np.array([math.cos(t1), math.sin(t1)])
        q1 = q0 + k * r * np.array([-math.sin(t0), math.cos(t0)])
        q2 = q3 - k * r * np.array([-math.sin(t1), math.cos(t1)])
        out.append(np.vstack([q0, q1, q2, q3]))
    out[0][0] = p0
    out[-1][3] = p1
    return out


# ---------------------------------------------------------------------------------------------
# panels

class _Panel:
    """One converted panel: our piece dict and, per GarmentCode edge, our (start, end) vertex."""

    def __init__(self, piece: dict, edge_vertex: list[tuple[int, int]], edge_len: list[float]):
        self.piece = piece
        self.edge_vertex = edge_vertex
        self.edge_len = edge_len


def _num_list(x: Any, n: int) -> Optional[list[float]]:
    if not isinstance(x, (list, tuple)) or len(x) != n:
        return None
    try:
        vals = [float(v) for v in x]
    except (TypeError, ValueError):
        return None
    return vals if all(math.isfinite(v) for v in vals) else None


def _edge_segments(where: str, edge: dict, s: np.ndarray, e: np.ndarray, absolute: bool, scale: float,
                   tol: float, probs: list[Problem]) -> Optional[list[tuple[str, list[np.ndarray], np.ndarray]]]:
    """The edge as our pieces: [(kind, controls, end point)], kind "line" | "quadratic" | "cubic"."""
    if not np.linalg.norm(e - s) > 0:
        probs.append(Problem("error", where, "zero-length edge (its two vertices are at the same place)"))
        return None
    cv = edge.get("curvature")
    if cv is None:
        return [("line", [], e)]
    if isinstance(cv, list):  # GarmentCode's legacy form: one relative quadratic control point
        cv = {"type": "quadratic", "params": [cv]}
    if not isinstance(cv, dict) or set(cv) - {"type", "params"}:
        probs.append(Problem("error", where, f"curvature must be {{\"type\", \"params\"}}, got {cv!r:.80}"))
        return None
    kind, params = cv.get("type"), cv.get("params")
    if kind not in CURVE_KINDS:
        probs.append(Problem("error", where, f"unknown curvature type {kind!r} (GarmentCode has "
                                             f"{', '.join(CURVE_KINDS)})"))
        return None
    if kind == "circle":
        p = params if isinstance(params, list) and len(params) == 3 else None
        rad = _num_list(p[:1], 1) if p else None
        if p is None or rad is None or rad[0] <= 0 or not all(isinstance(f, (bool, int)) for f in p[1:]):
            probs.append(Problem("error", where, f"a circle needs params [radius > 0, large_arc 0/1, right 0/1], "
                                                 f"got {params!r:.80}"))
            return None
        pieces = arc_cubics(s, e, rad[0] * scale, bool(p[1]), bool(p[2]), tol)
        return [("cubic", [q[1], q[2]], q[3]) for q in pieces]
    need = 1 if kind == "quadratic" else 2
    pts = [_num_list(q, 2) for q in params] if isinstance(params, list) and len(params) == need else None
    if pts is None or any(q is None for q in pts):
        probs.append(Problem("error", where, f"a {kind} curve needs {need} control point(s) [u, v], "
                                             f"got {params!r:.80}"))
        return None
    ctrl = [np.asarray(q) * scale if absolute else rel_to_abs(s, e, q) for q in pts]
    return [(kind, ctrl, e)]


def _loop_order(where: str, edges: list, nv: int, probs: list[Problem]) -> Optional[list[tuple[int, int]]]:
    """Edge endpoints, checked to form one closed loop in edge order over existing vertices."""
    ends = []
    for k, ed in enumerate(edges):
        ew = f"{where} edge {k}"
        if not isinstance(ed, dict):
            probs.append(Problem("error", ew, "an edge must be an object with \"endpoints\""))
            return None
        unknown = set(ed) - EDGE_KEYS
        if unknown:
            probs.append(Problem("error", ew, f"unknown edge field(s) {', '.join(sorted(unknown))}"))
            return None
        ep = ed.get("endpoints")
        if (not isinstance(ep, list) or len(ep) != 2 or not all(isinstance(i, int) and not isinstance(i, bool)
                                                                for i in ep)):
            probs.append(Problem("error", ew, f"endpoints must be two vertex numbers, got {ep!r:.60}"))
            return None
        bad = [i for i in ep if not 0 <= i < nv]
        if bad:
            probs.append(Problem("error", ew, f"vertex {bad[0]} does not exist (the panel has {nv} vertices)"))
            return None
        ends.append((ep[0], ep[1]))
    for k in range(len(ends)):
        if ends[k][1] != ends[(k + 1) % len(ends)][0]:
            probs.append(Problem("error", f"{where} edge {k}", f"ends at vertex {ends[k][1]} but edge "
                                 f"{(k + 1) % len(ends)} starts at vertex {ends[(k + 1) % len(ends)][0]}: the edges "
                                 "must form one closed loop in order"))
            return None
    if len({a for a, _ in ends}) != len(ends):
        probs.append(Problem("error", where, "the edge loop visits a vertex twice"))
        return None
    return ends


def _edge_kind(edge: dict) -> str:
    cv = edge.get("curvature")
    return "straight" if cv is None else "quadratic" if isinstance(cv, list) else str(cv.get("type"))


def _no_crossings(where: str, edges: list, flat: list[np.ndarray], tol: float, probs: list[Problem]) -> bool:
    """The exact outline (curves within tol) must not cross itself; a crossing is named by its
    GarmentCode edges and where it is. (GarmentCode's own check splits arcs into 11 chords and can
    miss crossings near an arc's ends.)"""
    import shapely
    lines = [shapely.LineString(f) for f in flat]
    ne = len(lines)
    for i in range(ne):
        for j in range(i + 1, ne):
            if not lines[i].intersects(lines[j]):
                continue
            x = lines[i].intersection(lines[j])
            shared = ([flat[j][0]] if j == i + 1 else []) + ([flat[0][0]] if (i, j) == (0, ne - 1) else [])
            pts = [g for g in shapely.get_parts(x) if not g.is_empty and
                   (g.geom_type != "Point" or all(g.distance(shapely.Point(q)) > tol for q in shared))]
            if pts:
                at = ", ".join(f"({c.x:.2f}, {c.y:.2f})" for c in (g.representative_point() for g in pts[:2]))
                probs.append(Problem("error", f"{where} edge {i}", f"the {_edge_kind(edges[i])} edge {i} crosses the "
                                     f"{_edge_kind(edges[j])} edge {j} at {at}: the outline intersects itself"))
                return False
    return True


def _placement(where: str, pn: dict, scale: float, normalize_translation: bool, probs: list[Problem]
               ) -> Optional[tuple[np.ndarray, np.ndarray, list[float]]]:
    """(vertices, translation, rotation degrees) of a panel, in our unit, checked."""
    unknown = set(pn) - PANEL_KEYS
    if unknown:
        probs.append(Problem("error", where, f"unknown panel field(s) {', '.join(sorted(unknown))}"))
        return None
    verts = pn.get("vertices")
    V = [_num_list(v, 2) for v in verts] if isinstance(verts, list) else None
    if not V or len(V) < 2 or any(v is None for v in V):
        probs.append(Problem("error", f"{where} vertices", "need >= 2 finite [x, y] vertices"))
        return None
    V = np.asarray(V, dtype=np.float64) * scale
    tr = _num_list(pn.get("translation", [0, 0, 0]), 3)
    rot = _num_list(pn.get("rotation", [0, 0, 0]), 3)
    if tr is None or rot is None:
        probs.append(Problem("error", where, "translation and rotation must be 3 finite numbers each"))
        return None
    tr = np.asarray(tr) * scale
    if normalize_translation:  # GarmentCode: centre the vertices, add the offset to translation x, y
        off = V.mean(axis=0)
        V = V - off
        tr[:2] += off
    return V, tr, [a + 0.0 for a in rot]  # (+ 0.0: no -0.0 in the file)


def _outline(where: str, edges: list, ends: list[tuple[int, int]], V: np.ndarray, absolute: bool, scale: float,
             tol: float, probs: list[Problem]) -> Optional[tuple[list, list, list[int], list[np.ndarray]]]:
    """Our outline vertices and curves; per GarmentCode edge its first vertex of ours and its
    polyline as the engine will flatten it (0.1 mm)."""
    outline: list[np.ndarray] = []
    curves: list[dict] = []
    first: list[int] = []
    flat: list[np.ndarray] = []
    for k, (a, b) in enumerate(ends):
        segs = _edge_segments(f"{where} edge {k}", edges[k], V[a], V[b], absolute, scale, tol, probs)
        if segs is None:
            return None
        first.append(len(outline))
        poly: list[np.ndarray] = []
        p = V[a]
        for kind, ctrl, q in segs:
            if kind != "line":
                curves.append({"edge": len(outline), "kind": kind, "control": [c.tolist() for c in ctrl]})
            outline.append(p)
            cp = np.vstack([p, *ctrl, q])
            poly.append(flatten_bezier(cp, 10 * tol) if kind != "line" else cp[:1])
            p = q
        flat.append(np.vstack(poly + [p]))
    return outline, curves, first, flat


def _panel(name: str, pn: Any, scale: float, absolute: bool, normalize_translation: bool, tol: float,
           probs: list[Problem]) -> Optional[_Panel]:
    where = f"GarmentCode panel {name!r}"
    if not isinstance(pn, dict):
        probs.append(Problem("error", where, "a panel must be an object"))
        return None
    placed = _placement(where, pn, scale, normalize_translation, probs)
    if placed is None:
        return None
    V, tr, rot = placed
    edges = pn.get("edges")
    if not isinstance(edges, list) or len(edges) < 2:
        probs.append(Problem("error", f"{where} edges", "need a loop of >= 2 edges"))
        return None
    ends = _loop_order(where, edges, len(V), probs)
    res = _outline(where, edges, ends, V, absolute, scale, tol, probs) if ends is not None else None
    if res is None:
        return None
    outline, curves, first, flat = res
    n = len(outline)
    if n < 3:
        probs.append(Problem("error", where, "two straight edges enclose no area"))
        return None
    if not _no_crossings(where, edges, flat, 10 * tol, probs):
        return None
    edge_vertex = [(first[k], first[(k + 1) % len(first)]) for k in range(len(first))]
    edge_len = [float(np.linalg.norm(np.diff(f, axis=0), axis=1).sum()) for f in flat]
    P = np.vstack([f[:-1] for f in flat])
    area2 = float(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1]))
    out = np.vstack(outline)
    if area2 < 0:
        # clockwise: GarmentCode's outside is -z of the panel plane, ours is +z. Mirror the plane
        # (v -> -v) and turn it half a turn about its x axis (rx + 180): R Rx(180) (u, -v, 0) = R (u, v, 0),
        # so every point stays where it was while +z now points where GarmentCode's normal did.
        out[:, 1] = 0.0 - out[:, 1]  # (0.0 - y: no -0.0 in the file)
        for c in curves:
            c["control"] = [[x, 0.0 - y] for x, y in c["control"]]
        rot[0] = (rot[0] + 360.0) % 360.0 - 180.0  # rx + 180, kept in [-180, 180)
    piece = {"name": name, "outline": out.tolist(), "placement": {"translation": tr.tolist(), "rotation_deg": rot}}
    if curves:
        piece["curves"] = curves
    return _Panel(piece, edge_vertex, edge_len)


# ---------------------------------------------------------------------------------------------
# stitches

def _stitch_side(k: int, j: int, side: Any, panels: dict[str, _Panel], bad: set[str], probs: list[Problem]
                 ) -> Optional[tuple[str, int]]:
    where = f"GarmentCode stitch {k} side {j}"
    if not isinstance(side, dict) or set(side) - {"panel", "edge"}:
        probs.append(Problem("error", where, f"a stitch side must be {{\"panel\", \"edge\"}}, got {side!r:.80}"))
        return None
    name, e = side.get("panel"), side.get("edge")
    if name in bad:
        return None
    if name not in panels:
        probs.append(Problem("error", where, f"names panel {name!r}, which does not exist"))
        return None
    ne = len(panels[name].edge_vertex)
    if not isinstance(e, int) or isinstance(e, bool) or not 0 <= e < ne:
        probs.append(Problem("error", where, f"panel {name!r} has no edge {e!r} (it has edges 0..{ne - 1})"))
        return None
    return name, e


def _stitches(stitches: Any, panels: dict[str, _Panel], bad: set[str], probs: list[Problem]) -> list[dict]:
    if not isinstance(stitches, list):
        probs.append(Problem("error", "GarmentCode stitches", "must be a list"))
        return []
    seams = []
    for k, st in enumerate(stitches):
        if not isinstance(st, list) or len(st) not in (2, 3) or (len(st) == 3 and st[2] != "right_wrong"):
            probs.append(Problem("error", f"GarmentCode stitch {k}", "a stitch is [side, side] or [side, side, "
                                 f"\"right_wrong\"], got {st!r:.100}"))
            continue
        s1 = _stitch_side(k, 0, st[0], panels, bad, probs)
        s2 = _stitch_side(k, 1, st[1], panels, bad, probs)
        if s1 is None or s2 is None:
            continue
        (n1, e1), (n2, e2) = s1, s2
        a0, a1 = panels[n1].edge_vertex[e1]
        b0, b1 = panels[n2].edge_vertex[e2]
        # ours: start meets start. GarmentCode: end of edge 1 meets start of edge 2 (walk edge 2
        # backwards), unless right_wrong (both forwards).
        b = {"piece": n2, "from": b0, "to": b1, "dir": "+"} if len(st) == 3 else \
            {"piece": n2, "from": b1, "to": b0, "dir": "-"}
        seams.append({"name": f"{n1}.e{e1} <-> {n2}.e{e2}", "a": {"piece": n1, "from": a0, "to": a1, "dir": "+"},
                      "b": b})
    return seams


def stitch_ratios(data: dict) -> list[tuple[str, float, float]]:
    """(seam name, edge 1 length, edge 2 length) in cm for every stitch of a specification."""
    conv = _convert_parts(data)
    out = []
    for sm in conv["seams"]:
        (n1, e1), (n2, e2) = _seam_edges(sm["name"])
        out.append((sm["name"], conv["panels"][n1].edge_len[e1] * conv["to_cm"],
                    conv["panels"][n2].edge_len[e2] * conv["to_cm"]))
    return out


def _seam_edges(name: str) -> tuple[tuple[str, int], tuple[str, int]]:
    a, b = name.split(" <-> ")
    pa, ea = a.rsplit(".e", 1)
    pb, eb = b.rsplit(".e", 1)
    return (pa, int(ea)), (pb, int(eb))


# ---------------------------------------------------------------------------------------------
# the whole specification

def _units(props: dict, probs: list[Problem]) -> tuple[str, float]:
    """(our unit, factor from the file's numbers to that unit)."""
    uim = props.get("units_in_meter")
    if uim is None:
        probs.append(Problem("error", "GarmentCode properties units_in_meter", "missing: the file must say "
                             "its unit (100 = cm)"))
        return "cm", 1.0
    if isinstance(uim, bool) or not isinstance(uim, (int, float)) or not math.isfinite(uim) or uim <= 0:
        probs.append(Problem("error", "GarmentCode properties units_in_meter", f"must be a positive number, got {uim!r}"))
        return "cm", 1.0
    for k, unit in UNIT_BY_UIM.items():
        if abs(uim - k) <= 1e-9 * k:
            return unit, 1.0
    return "cm", 100.0 / float(uim)  # any other unit: numbers converted to cm


def _convert_parts(data: dict) -> dict:
    probs: list[Problem] = []
    props = data.get("properties") or {}
    if not isinstance(props, dict):
        raise GarmentCodeError([Problem("error", "GarmentCode properties", "must be an object")])
    unit, scale = _units(props, probs)
    coords = props.get("curvature_coords", "relative")
    if coords not in ("relative", "absolute"):
        probs.append(Problem("error", "GarmentCode properties curvature_coords",
                             f"must be \"relative\" or \"absolute\", got {coords!r}"))
    pat = data.get("pattern")
    if not isinstance(pat, dict) or not isinstance(pat.get("panels"), dict) or not pat["panels"]:
        probs.append(Problem("error", "GarmentCode pattern", "needs \"panels\": an object of panels by name"))
        raise GarmentCodeError(probs)
    unit_m = {"cm": 1e-2, "mm": 1e-3, "m": 1.0}[unit]
    tol = ARC_TOL_M / unit_m
    panels: dict[str, _Panel] = {}
    bad: set[str] = set()
    for name, pn in pat["panels"].items():
        cp = _panel(str(name), pn, scale, coords == "absolute", bool(props.get("normalize_panel_translation")),
                    tol, probs)
        if cp is None:
            bad.add(str(name))
        else:
            panels[str(name)] = cp
    seams = _stitches(pat.get("stitches", []), panels, bad, probs)
    if any(p.level == "error" for p in probs):
        raise GarmentCodeError(probs)
    return {"unit": unit, "panels": panels, "seams": seams, "to_cm": unit_m * 100}


def dumps(pattern: dict) -> str:
    """Our pattern as JSON text, one point per line: readable and editable."""
    import json
    import re
    text = json.dumps(pattern, indent=1)
    num = r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?"
    return re.sub(rf"\[\s+({num}),\s+({num})(?:,\s+({num}))?\s+\]",
                  lambda m: "[" + ", ".join(g for g in m.groups() if g is not None) + "]", text) + "\n"


def convert(data: dict, *, name: Optional[str] = None) -> dict:
    """A GarmentCode specification as a pattern dict in our format ("seamsim-pattern/1").

    GarmentCode's placement is kept as written (engine.garmentcode_fit.fit_source fits it to a body).
    Raises GarmentCodeError (a PatternError) listing every problem, each naming panel and edge.
    """
    parts = _convert_parts(data)
    out = {"format": "seamsim-pattern/1"}
    if name:
        out["name"] = name
    out["units"] = parts["unit"]
    out["pieces"] = [p.piece for p in parts["panels"].values()]
    out["seams"] = parts["seams"]
    return out
