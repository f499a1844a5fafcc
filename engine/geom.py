"""The validated pattern geometry in SI units (what engine.pattern.check_pattern produces and the
grid, seams and model read). A module of its own, below engine.pattern, so that engine.pattern can
build the grids and ties while validating (engine.discretize and engine.seams import this, not it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
import shapely

from . import geometry
from .fabrics import Fabric
from .problems import Problem


@dataclass
class PieceGeom:
    """A validated piece in metres: exact outline, polygon, grain, fabric, cell, placement."""

    index: int
    name: str
    outline: geometry.Outline
    polygon: shapely.Polygon
    ccw: bool
    grain: float  # radians, warp direction from +u
    fabric: Fabric
    cell: float
    translation: np.ndarray
    rotation: np.ndarray
    wrap_radius: Optional[float]
    wrap_axis: str
    wrap_at: float

    def to_world(self, uv: np.ndarray) -> np.ndarray:
        return geometry.place(uv, self.translation, self.rotation, self.wrap_radius, self.wrap_axis, self.wrap_at)


@dataclass
class SideGeom:
    piece: int
    s0: float  # arc length of the side's start, file vertex order, metres
    direction: int  # +1 increasing vertex order, -1 decreasing
    length: float  # metres


@dataclass
class SeamGeom:
    index: int
    name: str
    a: SideGeom
    b: SideGeom


@dataclass
class PatternGeom:
    """The pattern after validation: everything downstream needs, in SI units."""

    name: str
    pieces: list[PieceGeom]
    seams: list[SeamGeom]
    warnings: list[Problem] = field(default_factory=list)
    placement_warnings: list[str] = field(default_factory=list)  # what moved the placement (engine.ringfit)
    ring_shift: float = 0.0  # m the garment was moved up to where its top ring fits (engine.ringfit)
    built: Any = field(default=None, compare=False, repr=False)  # validation's grids and ties (engine.seams.Validated)

    def summary(self) -> str:
        lines = [f"pattern {self.name!r}: {len(self.pieces)} pieces, {len(self.seams)} seams"]
        for p in self.pieces:
            lines.append(f"  piece {p.name!r}: area {p.polygon.area * 1e4:.1f} cm^2, perimeter "
                         f"{p.outline.length * 100:.1f} cm, cell {p.cell * 100:.2f} cm, fabric {p.fabric.name}")
        for s in self.seams:
            lines.append(f"  seam {s.name!r}: {self.pieces[s.a.piece].name} {s.a.length * 100:.2f} cm <-> "
                         f"{self.pieces[s.b.piece].name} {s.b.length * 100:.2f} cm")
        return "\n".join(lines)
