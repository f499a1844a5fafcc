"""The pattern format: pydantic schema, loading, and validation into resolved geometry.

The schema (`Pattern`) is the single source of truth for the file format (patterns/FORMAT.md),
the REST API's request body and its OpenAPI documentation. `check_pattern` goes beyond the schema
(geometry, seams) and returns every problem found, each naming the piece/seam/vertex at fault.
Lengths are converted to metres here, at the edge; nothing downstream sees pattern units.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
import shapely
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from . import geometry
from .fabrics import DEFAULT_FABRIC, Fabric, get_fabric, presets
from .geom import PatternGeom, PieceGeom, SeamGeom, SideGeom  # noqa: F401 (engine.pattern's API)
from .problems import PatternError, Problem

UNIT_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
MAX_PIECE_SIZE_M = 5.0
DEFAULT_CELL_M = 0.01
MIN_CELL_M, MAX_CELL_M = 1e-3, 0.2
SEAM_RATIO_WARN, SEAM_RATIO_ERROR = 1.5, 3.0
# where a seam ends on a free edge, the two corners there should add up to ~180 deg so the edge runs on
# across the seam; this far off, the sewn corners must fold into a cone (too much) or tear a notch
SEAM_END_ANGLE_WARN_DEG = 60.0
SEAM_END_PROBE_M = 3e-3  # arc length over which a corner's tangents are taken
VENT_TOL_DEG = 30.0  # a seam end where both sides run on within this of straight opens a vent (no corner)
DEFAULT_MAX_PARTICLES = 200_000
DUP_VERTEX_TOL_M = 1e-6
OVERLAP_TOL_M = 1e-4
# Size limits: every check below is near-linear, and these bound the work one pattern can ask for
# (the largest GarmentCode patterns have ~30 pieces, ~200 vertices and ~80 seams).
MAX_PIECES = 100
MAX_SEAMS = 200
MAX_VERTICES_PER_PIECE = 5_000  # outline vertices of one piece
MAX_VERTICES = 20_000  # outline vertices and curve control points, all pieces together
MAX_OUTLINE_POINTS = 100_000  # points of all outlines once curves are flattened (at most 4,096 a curve)
MAX_TIE_POINTS = 20_000  # bonding particles and hem points validation ties (garments within the particle cap: < 9,000)
MAX_NAME_LENGTH = 200  # piece, seam, pattern and fabric names
MAX_JSON_DEPTH = 64  # nesting of arrays and objects in a pattern file
MAX_PROBLEMS = 50  # problems reported per check (the rest are counted)

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)


class Curve(_Strict):
    """A Bezier edge: control points between vertex `edge` and vertex `edge + 1`."""

    edge: int = Field(ge=0, lt=MAX_VERTICES_PER_PIECE)
    kind: Literal["quadratic", "cubic"]
    control: list[Vec2] = Field(max_length=2)


class Wrap(_Strict):
    """Start the flat piece bent on a cylinder (see FORMAT.md, Placement)."""

    radius: float = Field(gt=0)
    axis: Literal["u", "v"] = "v"
    at: float = 0.0


class Placement(_Strict):
    translation: Vec3 = (0.0, 0.0, 0.0)
    rotation_deg: Vec3 = (0.0, 0.0, 0.0)
    wrap: Optional[Wrap] = None


class FabricSpec(_Strict):
    """An inline fabric, SI units (kg/m^2, N/m, N*m)."""

    name: str = Field("custom", max_length=MAX_NAME_LENGTH)
    areal_density: float = Field(gt=0, le=5.0)
    stretch_warp: float = Field(gt=0, le=1e6)
    stretch_weft: float = Field(gt=0, le=1e6)
    shear: float = Field(gt=0, le=1e6)
    bending_warp: float = Field(ge=0, le=1.0)
    bending_weft: float = Field(ge=0, le=1.0)
    friction: float = Field(0.5, ge=0, le=5.0)


class Piece(_Strict):
    name: str = Field(min_length=1, max_length=MAX_NAME_LENGTH)
    outline: list[Vec2] = Field(min_length=3, max_length=MAX_VERTICES_PER_PIECE)
    curves: list[Curve] = Field([], max_length=MAX_VERTICES_PER_PIECE)
    grain_deg: float = 90.0
    fabric: Optional[Union[Annotated[str, Field(max_length=MAX_NAME_LENGTH)], FabricSpec]] = None
    cell_size: Optional[float] = Field(None, gt=0)
    placement: Placement = Placement()


class SeamSide(_Strict):
    """One side of a seam: vertex range (from, to, dir) or arc-length range (start, end[, dir])."""

    piece: str = Field(max_length=MAX_NAME_LENGTH)
    from_: Optional[int] = Field(None, alias="from")
    to: Optional[int] = None
    dir: Optional[Literal["+", "-"]] = None
    start: Optional[float] = None
    end: Optional[float] = None


class Seam(_Strict):
    name: Optional[str] = Field(None, max_length=MAX_NAME_LENGTH)
    a: SeamSide
    b: SeamSide


class Pattern(_Strict):
    """A sewing pattern (patterns/FORMAT.md)."""

    format: Literal["seamsim-pattern/1"] = "seamsim-pattern/1"
    name: Optional[str] = Field(None, max_length=MAX_NAME_LENGTH)
    units: Literal["mm", "cm", "m"]
    cell_size: Optional[float] = Field(None, gt=0)
    fabric: Union[Annotated[str, Field(max_length=MAX_NAME_LENGTH)], FabricSpec] = DEFAULT_FABRIC
    pieces: list[Piece] = Field(min_length=1, max_length=MAX_PIECES)
    seams: list[Seam] = Field([], max_length=MAX_SEAMS)

    @model_validator(mode="after")
    def _total_size(self) -> "Pattern":
        n = sum(len(p.outline) + sum(len(c.control) for c in p.curves) for p in self.pieces)
        if n > MAX_VERTICES:
            raise ValueError(f"{n:,} outline vertices and control points in all, over the limit of {MAX_VERTICES:,}")
        return self


# ---------------------------------------------------------------------------------------------
# loading

def read_pattern_json(source: Union[str, bytes, Path, dict]) -> dict:
    """Parse JSON text/bytes/file/dict into a dict; PatternError (not a traceback) when broken.

    A GarmentCode specification is recognised and converted to our format here (engine.garmentcode),
    so every reader (CLI, REST API, upload page) accepts one as it is.
    """
    data = _read_json(source)
    from .garmentcode import convert, is_garmentcode
    if is_garmentcode(data):
        stem = source.stem.removesuffix("_specification") if isinstance(source, Path) else None
        data = convert(data, name=stem)
    return data


def _read_json(source: Union[str, bytes, Path, dict]) -> dict:
    if isinstance(source, dict):
        return source
    if not isinstance(source, (str, bytes, Path)):
        raise PatternError([Problem("error", "pattern", f"expected a JSON object (or its text), got "
                                                        f"{_json_type(source)}")])
    try:
        if isinstance(source, Path):
            text = source.read_text(encoding="utf-8")
        elif isinstance(source, bytes):
            text = source.decode("utf-8")
        else:
            text = source
        check_json_depth(text)
        data = json.loads(text)
    except FileNotFoundError:
        raise PatternError([Problem("error", str(source), "file not found")]) from None
    except OSError as e:  # a directory, no permission, ...
        raise PatternError([Problem("error", str(source), f"cannot read the file ({e.strerror or e})")]) from None
    except UnicodeDecodeError as e:
        raise PatternError([Problem("error", "file", f"not UTF-8 text ({e.reason} at byte {e.start})")]) from None
    except json.JSONDecodeError as e:
        raise PatternError([Problem("error", "JSON", f"{e.msg} at line {e.lineno}, column {e.colno}")]) from None
    except RecursionError:
        raise PatternError([Problem("error", "JSON", "nested too deeply")]) from None
    if not isinstance(data, dict):
        raise PatternError([Problem("error", "JSON", "the top level must be an object with units, pieces, seams")])
    return data


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def json_depth(text: Union[str, bytes]) -> int:
    """Deepest nesting of arrays/objects in JSON text (strings skipped), in linear time: a parser
    would recurse that deep first."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    b = np.frombuffer(_JSON_STRING.sub('""', text).encode("utf-8"), dtype=np.uint8)
    step = np.isin(b, (ord("["), ord("{"))).astype(np.int32) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(step).max(initial=0))


def check_json_depth(text: Union[str, bytes], limit: int = MAX_JSON_DEPTH) -> None:
    depth = json_depth(text)
    if depth > limit:
        raise PatternError([Problem("error", "JSON", f"nested {depth} levels deep, over the limit of {limit} "
                                                     "(a pattern needs about 6)")])


def _json_type(o: Any) -> str:
    return {list: "an array", int: "a number", float: "a number", bool: "a boolean", type(None): "null",
            tuple: "an array"}.get(type(o), type(o).__name__)


def _where(loc: tuple, data: dict) -> str:
    """Human location of a pydantic error: names pieces and seams, numbers vertices."""
    parts: list[str] = []
    i = 0
    while i < len(loc):
        key = loc[i]
        nxt = loc[i + 1] if i + 1 < len(loc) else None
        if key in ("pieces", "seams") and isinstance(nxt, int):
            items = data.get(key) if isinstance(data, dict) else None
            name = None
            if isinstance(items, list) and nxt < len(items) and isinstance(items[nxt], dict):
                name = items[nxt].get("name")
            label = "piece" if key == "pieces" else "seam"
            parts.append(f"{label} {name!r}" if isinstance(name, str) else f"{label} #{nxt}")
            i += 2
            continue
        if key == "outline" and isinstance(nxt, int):
            parts.append(f"outline vertex {nxt}")
            i += 2
            if i < len(loc) and isinstance(loc[i], int):
                i += 1
            continue
        if key == "curves" and isinstance(nxt, int):
            parts.append(f"curve #{nxt}")
            i += 2
            continue
        if isinstance(key, str) and key.startswith(("function-", "lax-", "union", "tagged-")):
            i += 1
            continue
        parts.append(str(key))
        i += 1
    return " ".join(parts) or "pattern"


def parse_pattern(data: dict) -> tuple[Optional[Pattern], list[Problem]]:
    """Schema check only. Returns (Pattern or None, problems)."""
    try:
        return Pattern.model_validate(data), []
    except ValidationError as e:
        probs = []
        seen = set()
        errors = e.errors()
        for err in errors:
            if len(probs) >= MAX_PROBLEMS:
                probs.append(Problem("error", "pattern", f"{len(errors) - MAX_PROBLEMS:,} more schema errors "
                                                         "not listed"))
                break
            loc = tuple(err["loc"])
            if loc == ("units",) and err["type"] == "missing":
                msg = "missing: declare the pattern's length unit, one of \"mm\", \"cm\", \"m\""
            else:
                msg = err["msg"]
                if err["type"] == "finite_number":
                    msg = "not a finite number (NaN or infinity)"
            where = _where(loc, data)
            if (where, msg) in seen:
                continue
            seen.add((where, msg))
            probs.append(Problem("error", where, msg))
        return None, probs


# ---------------------------------------------------------------------------------------------
# geometry checks

def _resolve_fabric(spec: Union[str, FabricSpec, None], default: Union[str, FabricSpec]) -> Fabric:
    spec = default if spec is None else spec
    if isinstance(spec, str):
        return get_fabric(spec)
    return Fabric(name=spec.name, areal_density=spec.areal_density, stretch_warp=spec.stretch_warp,
                  stretch_weft=spec.stretch_weft, shear=spec.shear, bending_warp=spec.bending_warp,
                  bending_weft=spec.bending_weft, friction=spec.friction, source="inline")


def _outline_curves(where: str, v: np.ndarray, pc: Piece, pat: Pattern, unit: float,
                    probs: list[Problem]) -> Optional[dict[int, np.ndarray]]:
    """The piece's curves by edge (control points in m) if its outline and curves are well formed;
    else None, with every problem found added to probs."""
    n = len(v)
    ok = True
    ext = v.max(axis=0) - v.min(axis=0)
    if ext.max() > MAX_PIECE_SIZE_M:
        probs.append(Problem("error", where, f"piece is {ext.max():.2f} m across, over the {MAX_PIECE_SIZE_M:.0f} m limit "
                                            f"(are the units {pat.units!r} right?)"))
        ok = False
    dup = np.flatnonzero(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1) <= DUP_VERTEX_TOL_M)
    for k in dup[:MAX_PROBLEMS]:
        probs.append(Problem("error", f"{where} outline vertex {(k + 1) % n}",
                             f"duplicates vertex {k} (consecutive vertices must differ)"))
    if len(dup) > MAX_PROBLEMS:
        probs.append(Problem("error", f"{where} outline", f"{len(dup) - MAX_PROBLEMS:,} more duplicate vertices"))
    ok = ok and len(dup) == 0
    curves: dict[int, np.ndarray] = {}
    for c in pc.curves:
        cw = f"{where} curve on edge {c.edge}"
        need = 1 if c.kind == "quadratic" else 2
        if c.edge >= n:
            probs.append(Problem("error", cw, f"edge {c.edge} does not exist (the outline has {n} edges, 0..{n - 1})"))
            ok = False
        elif len(c.control) != need:
            probs.append(Problem("error", cw, f"a {c.kind} curve needs {need} control point(s), got {len(c.control)}"))
            ok = False
        elif c.edge in curves:
            probs.append(Problem("error", cw, "edge has two curves"))
            ok = False
        else:
            curves[c.edge] = np.asarray(c.control, dtype=np.float64) * unit
    return curves if ok else None


def _flattened(where: str, v: np.ndarray, curves: dict[int, np.ndarray], points_left: int,
               probs: list[Problem]) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """(points, first point of each edge) of the outline with its curves flattened, or None (with a
    problem) once the point budget is spent."""
    n = len(v)
    pts: list[np.ndarray] = [v[k:k + 1] for k in range(n)]
    count = n
    for deg in (1, 2):  # flattened in batches; stops once the point budget is spent
        edges = [k for k, c in curves.items() if len(c) == deg]
        for c0 in range(0, len(edges), 256):
            batch = edges[c0:c0 + 256]
            b = np.asarray(batch)
            ctrl = np.concatenate([v[b][:, None], np.stack([curves[k] for k in batch]), v[(b + 1) % n][:, None]], axis=1)
            for k, flat_k in zip(batch, geometry.flatten_beziers(ctrl)):
                pts[k] = flat_k
                count += len(flat_k) - 1
            if count > points_left:
                probs.append(Problem("error", f"{where} outline", "too many points once its curves are flattened: "
                                     f"the outlines' limit is {MAX_OUTLINE_POINTS:,} points in all"))
                return None
    vidx = np.concatenate([[0], np.cumsum([len(p) for p in pts])[:-1]])  # first point of each edge
    return np.vstack(pts), vidx


def _outline_polygon(where: str, flat: np.ndarray, vidx: np.ndarray, probs: list[Problem]):
    """The outline's shapely polygon if it is a valid one with an area; else None, with the problem."""
    poly = shapely.Polygon(flat)
    valid = poly.is_valid
    if (not valid or poly.area <= 1e-8) and shapely.MultiPoint(flat).convex_hull.area <= 1e-8:
        # all points (nearly) collinear: shapely calls this a self-intersection, but it is no area
        probs.append(Problem("error", f"{where} outline", "zero-area outline (its points are collinear)"))
        return None
    if not valid:
        reason = shapely.is_valid_reason(poly)
        if "Self-intersection" in reason or "Ring Self-intersection" in reason:
            # locate the crossing edges by vertex number for the message
            probs.append(Problem("error", f"{where} outline", f"self-intersecting outline ({_crossing(flat, vidx, reason)})"))
        elif poly.area <= 0:
            probs.append(Problem("error", f"{where} outline", "zero-area outline"))
        else:
            probs.append(Problem("error", f"{where} outline", f"invalid polygon: {reason}"))
        return None
    if poly.area <= 1e-8:
        probs.append(Problem("error", f"{where} outline", f"zero-area outline (area {poly.area:.2e} m^2)"))
        return None
    return poly


def _piece_geom(i: int, pc: Piece, pat: Pattern, unit: float, probs: list[Problem],
                cell_override: Optional[float], fabric_override: Optional[str],
                points_left: int = MAX_OUTLINE_POINTS) -> Optional[PieceGeom]:
    where = f"piece {pc.name!r}"
    v = np.asarray(pc.outline, dtype=np.float64) * unit
    curves = _outline_curves(where, v, pc, pat, unit, probs)
    flat_vidx = _flattened(where, v, curves, points_left, probs) if curves is not None else None
    if flat_vidx is None:
        return None
    flat, vidx = flat_vidx
    outline = geometry.Outline(flat, vidx)
    poly = _outline_polygon(where, flat, vidx, probs)
    if poly is None:
        return None
    cell = cell_override if cell_override is not None else (
        pc.cell_size * unit if pc.cell_size is not None else
        pat.cell_size * unit if pat.cell_size is not None else DEFAULT_CELL_M)
    if not (MIN_CELL_M <= cell <= MAX_CELL_M):
        probs.append(Problem("error", f"{where} cell_size", f"cell size {cell * 100:g} cm outside "
                                                           f"{MIN_CELL_M * 100:g}..{MAX_CELL_M * 100:g} cm"))
        return None
    try:
        fabric = _resolve_fabric(fabric_override if fabric_override else pc.fabric, pat.fabric)
    except KeyError as e:
        # an unknown override is reported once by check_pattern ("options fabric"), an unknown pattern
        # default once for the pattern: never again for every piece
        if not fabric_override:
            p = Problem("error", f"{where} fabric" if pc.fabric is not None else "pattern fabric", str(e.args[0]))
            if p not in probs:
                probs.append(p)
        return None
    pl = pc.placement
    wrap = pl.wrap
    return PieceGeom(
        index=i, name=pc.name, outline=outline, polygon=poly, ccw=poly.exterior.is_ccw,
        grain=math.radians(pc.grain_deg), fabric=fabric, cell=cell,
        translation=np.asarray(pl.translation, dtype=np.float64) * unit,
        rotation=geometry.rotation_xyz(pl.rotation_deg),
        wrap_radius=wrap.radius * unit if wrap else None, wrap_axis=wrap.axis if wrap else "v",
        wrap_at=wrap.at * unit if wrap else 0.0)


def _crossing(flat: np.ndarray, vidx: np.ndarray, reason: str) -> str:
    """Name a pair of crossing edges by vertex number. GEOS reports one crossing point (its
    validity check is a sweep, O(n log n)); the segments through it come from an STRtree."""
    n = len(flat)
    m = re.search(r"\[\s*([-+0-9.eE]+)\s+([-+0-9.eE]+)", reason)
    if m is None:
        return "its edges cross"
    at = shapely.Point(float(m.group(1)), float(m.group(2))).buffer(1e-9 + 1e-9 * float(np.abs(flat).max()))
    segs = shapely.linestrings(np.stack([flat, np.roll(flat, -1, axis=0)], axis=1))
    near = np.sort(shapely.STRtree(segs).query(at, predicate="intersects"))[:64]
    edge = np.searchsorted(vidx, near, side="right") - 1  # the file edge each flattened segment is on
    nv = len(vidx)
    for i, a in enumerate(near):
        for j in range(i + 1, len(near)):
            b = near[j]
            if b - a in (1, n - 1) or not segs[a].intersects(segs[b]):
                continue  # neighbours share a point
            ea, eb = int(edge[i]), int(edge[j])
            if ea == eb:
                return f"edge {ea} ({ea}->{(ea + 1) % nv}) crosses itself"
            return f"edge {ea} ({ea}->{(ea + 1) % nv}) crosses edge {eb} ({eb}->{(eb + 1) % nv})"
    return "its edges cross"


def _resolve_side(side: SeamSide, pieces_by_name: dict[str, PieceGeom], unit: float, where: str,
                  probs: list[Problem], bad_pieces: set[str], units: str = "units") -> Optional[SideGeom]:
    pg = pieces_by_name.get(side.piece)
    if pg is None:
        if side.piece not in bad_pieces:
            probs.append(Problem("error", where, f"names piece {side.piece!r}, which does not exist"))
        return None
    ol = pg.outline
    nv = len(ol.vertex_s)
    L = ol.length
    vertex_form = side.from_ is not None or side.to is not None
    arc_form = side.start is not None or side.end is not None
    if vertex_form and arc_form:
        probs.append(Problem("error", where, "give either from/to/dir (vertices) or start/end (arc lengths), not both"))
        return None
    if vertex_form:
        if side.from_ is None or side.to is None or side.dir is None:
            probs.append(Problem("error", where, "a vertex range needs all of \"from\", \"to\" and \"dir\" (\"+\" or \"-\")"))
            return None
        bad = [k for k in (side.from_, side.to) if not 0 <= k < nv]
        if bad:
            probs.append(Problem("error", where, f"vertex {bad[0]} does not exist on piece {pg.name!r} "
                                                 f"(it has vertices 0..{nv - 1})"))
            return None
        if side.from_ == side.to:
            probs.append(Problem("error", where, f"zero-length side: from and to are both vertex {side.to}"))
            return None
        s0, s1 = ol.vertex_s[side.from_], ol.vertex_s[side.to]
        d = 1 if side.dir == "+" else -1
        length = float(np.mod(d * (s1 - s0), L))
    elif arc_form:
        if side.start is None or side.end is None:
            probs.append(Problem("error", where, "an arc-length range needs both \"start\" and \"end\""))
            return None
        s0, s1 = side.start * unit, side.end * unit
        for name, s in (("start", s0), ("end", s1)):
            if not -1e-9 <= s <= L + 1e-9:
                probs.append(Problem("error", where, f"{name} {s / unit:g} is outside the outline of piece "
                                                     f"{pg.name!r} (perimeter {L / unit:g} {units})"))
                return None
        if side.dir is not None:
            d = 1 if side.dir == "+" else -1
            length = float(np.mod(d * (s1 - s0), L))
        else:
            d = 1 if s1 >= s0 else -1
            length = abs(s1 - s0)
    else:
        probs.append(Problem("error", where, "no stretch given: use from/to/dir or start/end"))
        return None
    if length <= 1e-6:
        probs.append(Problem("error", where, "zero-length seam side"))
        return None
    return SideGeom(piece=pg.index, s0=float(s0), direction=d, length=length)


def _interval(side: SideGeom) -> tuple[float, float]:
    lo = side.s0 if side.direction > 0 else side.s0 - side.length
    return lo, lo + side.length


def _overlap(a: tuple[float, float], b: tuple[float, float], L: float) -> float:
    best = 0.0
    for k in (-2, -1, 0, 1, 2):
        best = max(best, min(a[1], b[1] + k * L) - max(a[0], b[0] + k * L))
    return best


def interior_angle_at(pg: PieceGeom, s: float, eps: float = SEAM_END_PROBE_M) -> float:
    """Interior angle (degrees) of the piece's outline at arc length s (180 on a straight stretch)."""
    p0, p1, p2 = pg.outline.point_at(np.array([s - eps, s, s + eps]))
    t_in, t_out = p1 - p0, p2 - p1
    turn = math.atan2(t_in[0] * t_out[1] - t_in[1] * t_out[0], float(t_in @ t_out))
    return math.degrees(math.pi - turn if pg.ccw else math.pi + turn)


def _covered(s: float, intervals: list[tuple[float, float]], L: float) -> bool:
    return any(lo - 1e-9 <= s + k * L <= hi + 1e-9 for lo, hi in intervals for k in (-1, 0, 1))


def seam_end_corners(pieces: list[PieceGeom], seams: list[SeamGeom]) -> list[tuple[SeamGeom, str, float, float]]:
    """(seam, "start"|"end", angle on side a, angle on side b) for every seam end where both sides
    continue into a free (unsewn) edge: the corners that must meet on one smooth edge.

    Not a vent or slit: where the seam stops part way along both edges (each side runs on straight,
    180 +- VENT_TOL_DEG), the free edges beyond it are the two lips of an opening (a side vent, a
    placket), which need not meet on one edge: nothing there folds or tears."""
    by_piece: dict[int, list[tuple[float, float]]] = {}
    for sm in seams:
        for side in (sm.a, sm.b):
            by_piece.setdefault(side.piece, []).append(_interval(side))
    out = []
    for sm in seams:
        for which in ("start", "end"):
            angles = []
            for side in (sm.a, sm.b):
                pg = pieces[side.piece]
                s = side.s0 if which == "start" else side.s0 + side.direction * side.length
                beyond = s - side.direction * 2 * SEAM_END_PROBE_M if which == "start" else \
                    s + side.direction * 2 * SEAM_END_PROBE_M
                if _covered(beyond, by_piece[side.piece], pg.outline.length):
                    break
                angles.append(interior_angle_at(pg, s))
            else:
                if not all(abs(a - 180.0) <= VENT_TOL_DEG for a in angles):
                    out.append((sm, which, angles[0], angles[1]))
    return out


def estimate_particles(pieces: list[PieceGeom]) -> int:
    """Grid particles the pieces will have (area / b^2 plus a boundary row); capped at 1e18, so a
    piece refused for its size (area overflowing to inf) still gives a number."""
    est = sum(p.polygon.area / p.cell ** 2 + p.outline.length / p.cell for p in pieces)
    return int(est) if est < 1e18 else 10**18


def check_pattern(source: Union[str, bytes, Path, dict], *, max_particles: int = DEFAULT_MAX_PARTICLES,
                  cell_override_m: Optional[float] = None, fabric_override: Optional[str] = None
                  ) -> tuple[Optional[PatternGeom], list[Problem]]:
    """Validate a pattern completely. Returns (geometry or None if any error, all problems)."""
    try:
        data = read_pattern_json(source)
    except PatternError as e:
        return None, e.problems
    pat, probs = parse_pattern(data)
    if pat is None:
        return None, probs
    if fabric_override is not None and fabric_override not in presets():
        probs.append(Problem("error", "options fabric", f"unknown fabric {fabric_override!r}; presets: "
                                                       f"{', '.join(sorted(presets()))}"))
    unit = UNIT_M[pat.units]
    pieces: list[PieceGeom] = []
    names: dict[str, PieceGeom] = {}
    bad: set[str] = set()
    for i, pc in enumerate(pat.pieces):
        if pc.name in names or pc.name in bad:
            probs.append(Problem("error", f"piece {pc.name!r}", "duplicate piece name"))
            continue
        g = _piece_geom(len(pieces), pc, pat, unit, probs, cell_override_m, fabric_override,
                        MAX_OUTLINE_POINTS - sum(len(p.outline.points) for p in pieces))
        if g is None:
            bad.add(pc.name)
            continue
        pieces.append(g)
        names[pc.name] = g
    seams: list[SeamGeom] = []
    by_piece: dict[int, list[tuple[str, tuple[float, float]]]] = {}
    for k, sm in enumerate(pat.seams):
        label = sm.name or f"#{k}"
        a = _resolve_side(sm.a, names, unit, f"seam {label!r} side a", probs, bad, pat.units)
        b = _resolve_side(sm.b, names, unit, f"seam {label!r} side b", probs, bad, pat.units)
        if a is None or b is None:
            continue
        for tag, side in (("a", a), ("b", b)):
            iv = _interval(side)
            L = pieces[side.piece].outline.length
            for other, oiv in by_piece.get(side.piece, []):
                ov = _overlap(iv, oiv, L)
                if ov > OVERLAP_TOL_M:
                    probs.append(Problem("error", f"seam {label!r} side {tag}",
                                         f"overlaps {other} on piece {pieces[side.piece].name!r} by {ov / unit:.3g} {pat.units}"))
            by_piece.setdefault(side.piece, []).append((f"seam {label!r} side {tag}", iv))
        ratio = max(a.length, b.length) / min(a.length, b.length)
        if ratio > SEAM_RATIO_ERROR:
            probs.append(Problem("error", f"seam {label!r}", f"side lengths {a.length / unit:.4g} and "
                                 f"{b.length / unit:.4g} {pat.units} differ by {ratio:.2f}x, over the {SEAM_RATIO_ERROR}x limit"))
        elif ratio > SEAM_RATIO_WARN:
            probs.append(Problem("warning", f"seam {label!r}", f"side lengths differ by {ratio:.2f}x (over "
                                 f"{SEAM_RATIO_WARN}x): heavy easing/gathering"))
        seams.append(SeamGeom(index=len(seams), name=sm.name or f"seam{k}", a=a, b=b))
    for sm, which, ang_a, ang_b in seam_end_corners(pieces, seams):
        if abs(ang_a + ang_b - 180.0) > SEAM_END_ANGLE_WARN_DEG:
            probs.append(Problem("warning", f"seam {sm.name!r} {which}", (
                f"the corners of {pieces[sm.a.piece].name!r} ({ang_a:.0f} deg) and {pieces[sm.b.piece].name!r} "
                f"({ang_b:.0f} deg) add up to {ang_a + ang_b:.0f} deg; the free edge across the seam needs "
                f"about 180, so the sewn corners must {'fold into a cone' if ang_a + ang_b > 180 else 'open a notch'} "
                f"and may not close")))
    if pieces:
        est = estimate_particles(pieces)
        if est > max_particles:
            probs.append(Problem("error", "pattern", f"about {est:,} particles, over the cap of {max_particles:,} "
                                 f"(use a larger cell size)"))
    if any(p.level == "error" for p in probs):
        return None, probs
    name = pat.name or (source.stem if isinstance(source, Path) else "pattern")
    geom = PatternGeom(name=name, pieces=pieces, seams=seams, warnings=[p for p in probs if p.level == "warning"])
    # build the grids and the ties (no masses, no simulation): a pattern that validates also builds
    from .seams import validate_build
    found, geom.built = validate_build(geom, max_points=MAX_TIE_POINTS)
    probs += [Problem("error", where, msg) for where, msg in found]
    if any(p.level == "error" for p in probs):
        return None, probs
    return geom, probs


def load_pattern(source: Union[str, bytes, Path, dict], **kw: Any) -> PatternGeom:
    """check_pattern that raises PatternError listing every error."""
    geom, probs = check_pattern(source, **kw)
    if geom is None:
        raise PatternError([p for p in probs if p.level == "error"])
    return geom
