"""Square-grid discretisation of one piece (docs/METHOD.md section 2).

A uniform grid of SQUARE cells of edge b, aligned with the grain (rows follow the warp, columns
the weft), is laid over the piece's exact outline; particles sit at the grid nodes inside it.
Masses: each particle carries the part of the piece's area in its dual square (node +- b/2),
clipped to the outline; area of dual squares whose node lies outside goes to the nearest particle,
so the piece's mass is exactly areal density x polygon area.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from .pattern import PieceGeom

ON_OUTLINE_TOL_M = 1e-9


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

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    def edge(self) -> np.ndarray:
        """Edge particles: particles with at least one missing structural (4-)neighbour."""
        m = np.pad(self.mask, 1)
        full = m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
        return self.mask & ~full


def grain_frame(grain: float) -> np.ndarray:
    """Columns: weft and warp unit vectors in (u, v); warp at angle `grain` from +u."""
    warp = np.array([math.cos(grain), math.sin(grain)])
    weft = np.array([warp[1], -warp[0]])  # warp rotated by -90 deg: (weft, warp) is right-handed
    return np.column_stack([weft, warp])


def discretize_piece(pg: PieceGeom) -> PieceGrid:
    """Lay the grain-aligned square grid over the outline and spread the mass (vectorised)."""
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
    mask = shapely.intersects_xy(poly.buffer(ON_OUTLINE_TOL_M, join_style="mitre"), X, Y)
    if not mask.any():
        raise ValueError(f"piece {pg.name!r} is smaller than one cell ({b * 100:g} cm): no grid node inside")
    # dual squares, clipped by the outline (one vectorised shapely call)
    h = b / 2.0
    boxes = shapely.box(X - h, Y - h, X + h, Y + h)
    area = shapely.area(shapely.intersection(boxes, poly))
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
    area = np.where(mask, area, 0.0) * (poly.area / area[mask].sum())
    uv = np.stack([X, Y], axis=-1) @ frame.T
    return PieceGrid(piece=pg.index, cell=b, origin=origin, frame=frame, mask=mask, area=area, uv=uv)
