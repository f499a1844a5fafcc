"""Fabric presets in physical (SI) units and their source.

Measured fabrics come from Wang, Ramamoorthi & O'Brien, "Data-Driven Elastic Models for Cloth:
Modeling and Measurement", ACM TOG 30(4):71 (SIGGRAPH 2011); the numbers are in
assets/fabrics/wang2011_summary.csv (zero-strain stiffness C11, C12, C22, C33 and bending B at 0,
45 and 90 degrees).

How the published numbers become our parameters (documented in README "Fabric model"):
- The files store the stiffness of a Green-strain St.Venant-Kirchhoff membrane in N/m; ARCSim,
  the simulator the data were released for, multiplies every value by 2 when loading
  (`real_elastic *= 2`). We do the same, so E_file -> 2 * E_file.
- Uniaxial tensile stiffness along warp (direction 1) with the sides free:
  E_warp = 2 (C11 - C12^2 / C22), along weft E_weft = 2 (C22 - C12^2 / C11); shear G = 2 C33.
  Negative C12 values are fit artefacts (Wang's data): clamped to 0, and C12 <= 0.9 sqrt(C11 C22).
- Bending rigidity: B_warp = B(0 deg), B_weft = B(90 deg), uN*m -> N*m.
- Stiffening: the 16.7 %-strain rows give the tangent stiffness at large stretch; we keep their
  ratio to the zero-strain value (`stiffening_warp`, `stiffening_weft`) for the stiffening law.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

_CSV = Path(__file__).parent / "assets" / "fabrics" / "wang2011_summary.csv"
WANG2011 = ("H. Wang, R. Ramamoorthi, J. F. O'Brien, Data-Driven Elastic Models for Cloth: "
            "Modeling and Measurement, ACM TOG 30(4):71, SIGGRAPH 2011")


@dataclass(frozen=True)
class Fabric:
    """Physical fabric parameters, SI units (kg/m^2, N/m, N*m)."""

    name: str
    areal_density: float  # kg/m^2
    stretch_warp: float  # N/m, uniaxial tensile stiffness along the warp
    stretch_weft: float  # N/m, along the weft
    shear: float  # N/m, in-plane shear stiffness
    bending_warp: float  # N*m, bending rigidity for curvature along the warp
    bending_weft: float  # N*m
    friction: float = 0.5  # Coulomb coefficient against the body (kinetic; static = 1.2x)
    stiffening_warp: float = 1.0  # tangent stiffness at 16.7 % strain / zero-strain stiffness
    stiffening_weft: float = 1.0
    source: str = ""
    description: str = ""

    def scaled(self, stretch: float = 1.0, mass: float = 1.0, bending: float = 1.0) -> "Fabric":
        """A copy with stiffness/mass/bending multiplied (used by the stability benchmarks)."""
        return replace(self, name=f"{self.name}*", areal_density=self.areal_density * mass,
                       stretch_warp=self.stretch_warp * stretch, stretch_weft=self.stretch_weft * stretch,
                       shear=self.shear * stretch, bending_warp=self.bending_warp * bending,
                       bending_weft=self.bending_weft * bending)


def _from_wang_row(row: dict[str, str]) -> Fabric:
    c11, c22, c33 = float(row["C11_0"]), float(row["C22_0"]), float(row["C33_0"])
    c12 = min(max(float(row["C12_0"]), 0.0), 0.9 * math.sqrt(c11 * c22))
    e_warp = 2.0 * (c11 - c12 * c12 / c22)
    e_weft = 2.0 * (c22 - c12 * c12 / c11)
    return Fabric(
        name=row["fabric"],
        areal_density=float(row["areal_density_g_m2"]) * 1e-3,
        stretch_warp=e_warp,
        stretch_weft=e_weft,
        shear=2.0 * c33,
        bending_warp=float(row["B0_uNm_0deg"]) * 1e-6,
        bending_weft=float(row["B0_uNm_90deg"]) * 1e-6,
        friction=0.5,
        stiffening_warp=max(1.0, float(row["C11_16pct_0deg"]) / c11),
        stiffening_weft=max(1.0, float(row["C22_16pct_90deg"]) / c22),
        source=WANG2011,
        description=row["description"],
    )


@lru_cache(maxsize=1)
def presets() -> dict[str, Fabric]:
    """All named fabrics: Wang 2011's ten measured fabrics plus the plain "cotton" default."""
    with _CSV.open(newline="") as fh:
        out = {f.name: f for f in map(_from_wang_row, csv.DictReader(fh))}
    # "cotton": a plain medium-weight woven cotton. The only measured cotton-rich woven in the data
    # is royal-target (65 % cotton, 35 % PES, trousers); we use its stiffness and bending and a
    # typical 150 g/m^2 shirting weight (Penava et al. 2014 measured 150.3 g/m^2 for plain cotton).
    rt = out["royal-target"]
    out["cotton"] = replace(rt, name="cotton", areal_density=0.150,
                            description="plain woven cotton (royal-target stiffness, 150 g/m^2)",
                            source=WANG2011 + "; weight: Penava et al., Fibres & Textiles in "
                            "Eastern Europe 22(2):57-63, 2014")
    return out


DEFAULT_FABRIC = "cotton"


def get_fabric(name: str) -> Fabric:
    """Look up a preset by name; KeyError message lists the choices."""
    table = presets()
    if name not in table:
        raise KeyError(f"unknown fabric {name!r}; presets: {', '.join(sorted(table))}")
    return table[name]
