"""Square-grid discretisation of one piece (docs/METHOD.md section 2).

A uniform grid of SQUARE cells of edge b, aligned with the grain (rows follow the warp, columns
the weft), is laid over the piece's exact outline; particles sit at the grid nodes inside it.
Masses: each particle carries the part of the piece's area in its dual square (node +- b/2),
clipped to the outline; area of dual squares whose node lies outside goes to the nearest particle,
so the piece's mass is exactly areal density x polygon area.

Links follow the fabric, not the grid: a link (structural, shear, and so the bending stencil made
of two structural links) between two particles is made only if its segment stays inside the piece.
Two particles on either side of a cut (a dart's narrow wedge, a slit, a concave notch) are not
linked even though the grid joins them; they are edge particles (they border the outline). The
test is exact (shapely `covers` of each segment by the outline polygon, widened by the same 1 nm
that counts a node on the outline as inside), done once, and only for links near the outline: a
segment that crosses the outline has both ends within 3 nodes of an outline sample (see
`_near_outline`), so the interior costs nothing.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import shapely

from .geom import PieceGeom
from .visibility import OutlineIndex

ON_OUTLINE_TOL_M = 1e-9
# (di, dj) of the links owned by node (i, j): weft (right), warp (up), shear up-right, shear up-left
LINK_STEPS = ((0, 1), (1, 0), (1, 1), (1, -1))
NEAR_NODES = 3  # index radius, around outline samples, of the nodes whose links are tested
DIP_RATIO = 2.0  # outline arc / chord above which an outside stretch of a segment is a cut (PieceGrid.visible)


@dataclass
class PieceGrid:
    """One piece's grid. Arrays are (ny, nx): row i along the warp, column j along the weft."""

    piece: int
    cell: float
    origin: np.ndarray  # (2,) grain-frame position of node (0, 0)
    frame: np.ndarray  # (2, 2): columns = weft and warp unit vectors in piece (u, v) coordinates
    mask: np.ndarray  # bool, node is a particle
    area: np.ndarray  # m^2 carried by each particle (0 where not a particle)
    uv: np.ndarray  # (ny, nx, 2) node positions in the piece plane
    links: np.ndarray  # (4, ny, nx) bool: link from (i, j) to (i + di, j + dj), LINK_STEPS order, is made
    inside: shapely.Polygon  # the piece in (u, v), widened by ON_OUTLINE_TOL_M, prepared: segment tests
    outline: shapely.LinearRing  # the exact outline in (u, v)
    _index: Optional[OutlineIndex] = field(default=None, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    def cut(self) -> np.ndarray:
        """Particles beside a cut: one of their 8 grid links joins two particles but leaves the piece."""
        out = np.zeros(self.shape, dtype=bool)
        for k, (di, dj) in enumerate(LINK_STEPS):
            broken = _pair_mask(self.mask, di, dj) & ~self.links[k]
            out |= broken
            out |= _shift(broken, di, dj)  # the link's other end
        return out

    def edge(self) -> np.ndarray:
        """Edge particles: a structural (4-)neighbour missing or not linked, or a link cut."""
        lx, ly = self.links[0], self.links[1]
        full = lx & _shift(lx, 0, 1) & ly & _shift(ly, 1, 0)
        return self.mask & (~full | self.cut())

    def visible(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Whether each segment p -> q[k] (or p[k] -> q[k]; uv) crosses no cut: it stays inside the
        piece, or leaves it only across shallow dips of the outline (see _dips_only). Ties and frames
        use this; links are stricter (no part outside at all, see _links_inside)."""
        n = len(q)
        if n == 0:
            return np.zeros(0, dtype=bool)
        if self._index is None:  # built on first use: most segments are decided without shapely
            self._index = OutlineIndex(shapely.get_coordinates(self.outline)[:-1], shapely.is_ccw(self.outline), self.cell)
        ok = self._index.certain(p, q)
        todo = np.flatnonzero(~ok)
        if len(todo) == 0:
            return ok
        coords = np.empty((2 * len(todo), 2))
        coords[0::2] = p if np.ndim(p) == 1 else p[todo]
        coords[1::2] = q[todo]
        segs = shapely.linestrings(coords, indices=np.repeat(np.arange(len(todo)), 2))
        cov = shapely.covers(self.inside, segs)
        bad = np.flatnonzero(~cov)  # few: only near a concave stretch of the outline
        if len(bad):
            cov[bad] = self._dips_only(shapely.difference(segs[bad], self.inside))
        ok[todo] = cov
        return ok

    def _dips_only(self, outside: np.ndarray) -> np.ndarray:
        """Per segment, whether every part of it outside the piece (`outside`: the segments less the
        piece) crosses a shallow dip of the outline, not a cut: _dips_only_one for all at once (the
        same arithmetic; ~0.1-0.3 s of a corpus design's validation was shapely's per-call overhead)."""
        parts, owner = shapely.get_parts(outside, return_index=True)
        if (shapely.get_num_coordinates(parts) < 1).any():
            return np.array([self._dips_only_one(g) for g in outside], dtype=bool)
        xy, pid = shapely.get_coordinates(parts, return_index=True)
        A = xy[np.searchsorted(pid, np.arange(len(parts)))]  # each part's first point ...
        C = xy[np.searchsorted(pid, np.arange(len(parts)), side="right") - 1]  # ... and its last
        L = self.outline.length
        ok = np.ones(len(outside), dtype=bool)
        undecided = []
        for j in range(len(parts)):
            d = C[j] - A[j]
            chord = DIP_RATIO * math.sqrt(d.dot(d))  # np.linalg.norm's arithmetic for a vector
            s1, s2 = self._index.arc_at(A[j]), self._index.arc_at(C[j])
            if s1 is not None and s2 is not None:
                arc = min(abs(s1 - s2), L - abs(s1 - s2))
                if abs(arc - chord) > 1e-8:
                    ok[owner[j]] &= not arc > chord
                    continue
            undecided.append((j, chord))
        if undecided:
            js = [j for j, _ in undecided]
            s = shapely.line_locate_point(self.outline, shapely.points(np.stack([A[js], C[js]], axis=1)))
            for (j, chord), (s1, s2) in zip(undecided, s):
                ok[owner[j]] &= not min(abs(s1 - s2), L - abs(s1 - s2)) > chord
        return ok

    def _dips_only_one(self, outside: shapely.Geometry) -> bool:
        """Whether every part of a segment outside the piece (`outside`: the segment less the piece)
        crosses a shallow dip of the outline, not a cut.

        A cut (a dart's wedge, a slit, a notch narrower than 60 deg) separates the fabric on its two
        sides: the outline around the outside part is much longer than the part (for a wedge of
        angle a, 1 / sin(a / 2) times). Across a shallow concave dip (a neckline, an armhole, a crotch
        curve) the outline runs nearly along the part, and the fabric either side is one: a tie there
        is a tie of the paper's, as it always was. DIP_RATIO = 2: wedges under 60 deg are cuts."""
        ring = self.outline
        L = ring.length
        for part in shapely.get_parts(outside):
            xy = shapely.get_coordinates(part)
            a, c = xy[0], xy[-1]
            chord = DIP_RATIO * float(np.linalg.norm(c - a))
            # the arc from the index (to ~1e-11 m; LinearRing.project walks all of a long outline),
            # and from project itself wherever that could change the answer
            s1, s2 = self._index.arc_at(a), self._index.arc_at(c)
            if s1 is not None and s2 is not None:
                arc = min(abs(s1 - s2), L - abs(s1 - s2))
                if abs(arc - chord) > 1e-8:
                    if arc > chord:
                        return False
                    continue
            s1, s2 = shapely.line_locate_point(ring, shapely.points(xy[[0, -1]]))  # ring.project of each
            arc = min(abs(s1 - s2), L - abs(s1 - s2))
            if arc > chord:
                return False
        return True


def _shift(a: np.ndarray, di: int, dj: int) -> np.ndarray:
    """out[i + di, j + dj] = a[i, j] (zero-filled): moves a link flag from its start to its end."""
    out = np.zeros_like(a)
    ny, nx = a.shape
    out[max(di, 0):ny + min(di, 0), max(dj, 0):nx + min(dj, 0)] = \
        a[max(-di, 0):ny + min(-di, 0), max(-dj, 0):nx + min(-dj, 0)]
    return out


def _pair_mask(mask: np.ndarray, di: int, dj: int) -> np.ndarray:
    """At (i, j): both (i, j) and (i + di, j + dj) are particles (the grid would link them)."""
    return mask & _shift(mask, -di, -dj)


def grain_frame(grain: float) -> np.ndarray:
    """Columns: weft and warp unit vectors in (u, v); warp at angle `grain` from +u."""
    warp = np.array([math.cos(grain), math.sin(grain)])
    weft = np.array([warp[1], -warp[0]])  # warp rotated by -90 deg: (weft, warp) is right-handed
    return np.column_stack([weft, warp])


def _near_outline(q: np.ndarray, origin: np.ndarray, b: float, shape: tuple[int, int]) -> np.ndarray:
    """Nodes within NEAR_NODES (index distance) of an outline sample; samples at most b/2 apart.

    Why 3 suffices: a link (length <= sqrt(2) b) crossing the outline at x has both ends within
    sqrt(2) b of x; x is within b/4 of a sample, whose nearest node is within b/sqrt(2) of it, so
    both ends are within 2.4 b, hence at most 2 index steps in i and in j from that node."""
    ring = np.vstack([q, q[:1]])
    seg = np.diff(ring, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / (b / 2))).astype(int)
    start = np.repeat(np.arange(len(seg)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / n[start]  # k / n within each segment
    pts = ring[start] + seg[start] * t[:, None]
    ij = np.rint((pts - origin) / b).astype(np.int64)[:, ::-1]  # (i, j) = (warp row, weft column)
    ny, nx = shape
    near = np.zeros(shape, dtype=bool)
    r = NEAR_NODES
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            i, j = ij[:, 0] + di, ij[:, 1] + dj
            ok = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
            near[i[ok], j[ok]] = True
    return near


def _links_inside(poly: shapely.Polygon, X: np.ndarray, Y: np.ndarray, mask: np.ndarray,
                  near: np.ndarray, index: OutlineIndex) -> np.ndarray:
    """(4, ny, nx): the grid's links between particles whose segment the (widened) polygon covers;
    those the outline index finds certainly inside (either end as its start) skip shapely."""
    links = np.zeros((4,) + mask.shape, dtype=bool)
    ny, nx = mask.shape
    for k, (di, dj) in enumerate(LINK_STEPS):
        both = _pair_mask(mask, di, dj)
        test = both & near
        i, j = np.nonzero(test)
        if len(i):
            a = np.column_stack([X[i, j], Y[i, j]])
            c = np.column_stack([X[i + di, j + dj], Y[i + di, j + dj]])
            ok = index.certain(a, c)
            ok[~ok] = index.certain(c[~ok], a[~ok])
            todo = np.flatnonzero(~ok)
            if len(todo):
                coords = np.empty((2 * len(todo), 2))
                coords[0::2], coords[1::2] = a[todo], c[todo]
                segs = shapely.linestrings(coords, indices=np.repeat(np.arange(len(todo)), 2))
                ok[todo] = shapely.covers(poly, segs)
            both[i, j] = ok
        links[k] = both
    return links


def linked_layers(links: np.ndarray, start: np.ndarray):
    """Breadth-first layers (flat indices) of the particles reachable from `start` along made links:
    the particles reachable inside the piece, on the start's own side of every cut."""
    _, ny, nx = links.shape
    # (di, dj, link kind, row and column offset of the link's owner relative to the node)
    steps = ((0, 1, 0, 0, 0), (0, -1, 0, 0, -1), (1, 0, 1, 0, 0), (-1, 0, 1, -1, 0),
             (1, 1, 2, 0, 0), (-1, -1, 2, -1, -1), (1, -1, 3, 0, 0), (-1, 1, 3, -1, 1))
    seen = np.zeros(ny * nx, dtype=bool)
    seen[start] = True
    front = np.asarray(start, dtype=np.int64)
    while len(front):
        i, j = np.divmod(front, nx)
        nxt = []
        for di, dj, k, oi, oj in steps:
            a, c = i + oi, j + oj
            ok = (a >= 0) & (a < ny) & (c >= 0) & (c < nx)
            ok[ok] = links[k][a[ok], c[ok]]
            nxt.append((i[ok] + di) * nx + j[ok] + dj)
        front = np.unique(np.concatenate(nxt))
        front = front[~seen[front]]
        seen[front] = True
        if len(front):
            yield front


def _crumbs(mask: np.ndarray, links: np.ndarray) -> np.ndarray:
    """Particles of linked parts smaller than 3: a node in the tip of a corner whose
    every grid link leaves the piece, or two such nodes linked only to each other. Linked to no
    fabric they would fall on their own; they are no particles (their area goes to the nearest
    particle, see _dual_areas). Vectorised: such a part is a node of degree 0, or a node of degree 1
    whose one neighbour has degree 1."""
    deg = np.zeros(mask.shape, dtype=np.int64)
    for k, (di, dj) in enumerate(LINK_STEPS):
        deg += links[k]
        deg += _shift(links[k], di, dj)
    out = mask & (deg == 0)
    for k, (di, dj) in enumerate(LINK_STEPS):
        # start and end of link k both of degree 1: an isolated pair
        pair = links[k] & (deg == 1) & _shift(deg == 1, -di, -dj)
        out |= pair | _shift(pair, di, dj)
    return out


def with_area(grid: PieceGrid, pg: PieceGeom) -> PieceGrid:
    """A grid that discretize_piece(pg, with_area=False) made, with its masses' areas (the same as
    discretize_piece(pg) gives: the same grid nodes, polygon and mask)."""
    b = grid.cell
    poly = shapely.Polygon(pg.outline.points @ grid.frame)
    ny, nx = grid.mask.shape
    X, Y = np.meshgrid(grid.origin[0] + b * np.arange(nx), grid.origin[1] + b * np.arange(ny))
    return dataclasses.replace(grid, area=_dual_areas(poly, X, Y, grid.mask, b))


def discretize_piece(pg: PieceGeom, with_area: bool = True) -> PieceGrid:
    """Lay the grain-aligned square grid over the outline, make the links that stay inside it, and
    spread the mass (vectorised). with_area=False skips the mass (validation needs only the links)."""
    b = pg.cell
    frame = grain_frame(pg.grain)
    q = pg.outline.points @ frame  # outline in grain coordinates (x = weft, y = warp)
    poly = shapely.Polygon(q)
    lo, hi = q.min(axis=0), q.max(axis=0)
    n = np.floor((hi - lo) / b + 1e-9).astype(int) + 1
    origin = lo + ((hi - lo) - (n - 1) * b) / 2.0  # grid centred on the piece
    xs = origin[0] + b * np.arange(n[0])
    ys = origin[1] + b * np.arange(n[1])
    X, Y = np.meshgrid(xs, ys)  # (ny, nx)
    # nodes on the outline count as inside (to 1 nm), so grid-aligned edges are represented exactly
    widened = poly.buffer(ON_OUTLINE_TOL_M, join_style="mitre")
    shapely.prepare(widened)
    mask = shapely.intersects_xy(widened, X, Y)
    if not mask.any():
        raise ValueError(f"piece {pg.name!r} is smaller than one cell ({b * 100:g} cm): no grid node inside")
    index = OutlineIndex(q, shapely.is_ccw(shapely.LinearRing(q)), b)
    links = _links_inside(widened, X, Y, mask, _near_outline(q, origin, b, mask.shape), index)
    crumbs = _crumbs(mask, links)
    if crumbs.any():
        mask = mask & ~crumbs
        for k, (di, dj) in enumerate(LINK_STEPS):
            links[k] &= ~crumbs & ~_shift(crumbs, -di, -dj)
        if not mask.any():
            raise ValueError(f"piece {pg.name!r} is too small for its cell ({b * 100:g} cm): no two grid "
                             f"nodes inside it are linked")
    area = _dual_areas(poly, X, Y, mask, b) if with_area else np.zeros(mask.shape)
    uv = np.stack([X, Y], axis=-1) @ frame.T
    inside = pg.polygon.buffer(ON_OUTLINE_TOL_M, join_style="mitre")
    shapely.prepare(inside)
    return PieceGrid(piece=pg.index, cell=b, origin=origin, frame=frame, mask=mask, area=area, uv=uv,
                     links=links, inside=inside, outline=shapely.LinearRing(pg.outline.points))


def _dual_areas(poly: shapely.Polygon, X: np.ndarray, Y: np.ndarray, mask: np.ndarray, b: float) -> np.ndarray:
    """Area of each particle's dual square clipped by the outline (one vectorised shapely call);
    area of squares whose node is outside goes to the nearest particle; sums to the polygon area."""
    h = b / 2.0
    boxes = shapely.box(X - h, Y - h, X + h, Y + h)
    # only the squares the outline crosses need clipping (the costly call: 80 % of a model's build);
    # a square wholly inside keeps its own area, one wholly outside has none
    shapely.prepare(poly)
    whole = shapely.contains_properly(poly, boxes)
    cut = ~whole & shapely.intersects(poly, boxes)
    area = np.zeros(X.shape)
    area[whole] = shapely.area(boxes[whole])
    area[cut] = shapely.area(shapely.intersection(boxes[cut], poly))
    area = np.where(area > 0, area, 0.0)
    orphan = (~mask) & (area > 0)
    if orphan.any():
        pi, pj = np.nonzero(mask)
        for oi, oj in zip(*np.nonzero(orphan)):  # boundary nodes only: O(perimeter / b)
            d2 = (pi - oi) ** 2 + (pj - oj) ** 2
            k = int(np.argmin(d2))
            area[pi[k], pj[k]] += area[oi, oj]
        area[orphan] = 0.0
    # rescale the tiny round-off so that sum(area) is the polygon area to machine precision
    return np.where(mask, area, 0.0) * (poly.area / area[mask].sum())
