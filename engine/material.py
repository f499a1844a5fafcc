"""From a fabric's physical parameters to spring constants on the square grid.

Stretch and shear (derivation in README, "Fabric model"). On a square lattice with structural
springs k_x (weft), k_y (warp) and both diagonals k_d in every cell, the small-strain energy per
unit area is
    W = 1/2 k_x e_xx^2 + 1/2 k_y e_yy^2 + 1/2 k_d (e_xx + e_yy)^2 + 1/2 k_d gamma^2
(spring constants in N per metre of elongation, equal to the 2D moduli because the cell area b^2
cancels). Hence the in-plane shear stiffness is G = k_d, and a uniaxial pull along the warp with
free sides has the tensile stiffness
    E_warp = k_y + k_d k_x / (k_x + k_d),   E_weft = k_x + k_d k_y / (k_y + k_d).
We solve these for k_x, k_y given the fabric's E_warp, E_weft and k_d = G. Knits have G larger
than E; where no non-negative solution exists, k_d is lowered until one does (tensile stiffness is
matched exactly, shear is then softer than measured, and `LatticeStiffness.shear` says by how much).

Bending: second differences along warp and weft (a quadratic, linear-force bending model for a flat
rest shape, cf. Bergou et al. 2006): energy per node 1/2 k_b |x_{-1} - 2 x_0 + x_{+1}|^2. A strip
bent to curvature kappa has |x_{-1} - 2 x_0 + x_{+1}| = b^2 kappa, so matching 1/2 B kappa^2 per area
gives k_b = B / b^2. Chosen over springs across two cells because those resist bending only at
fourth order in the angle (zero stiffness for small bends) and over dihedral hinges because it is
linear (stable at larger steps) and fits the stencil.
"""

from __future__ import annotations

from dataclasses import dataclass

from .fabrics import Fabric


@dataclass(frozen=True)
class LatticeStiffness:
    kx: float  # weft structural spring, N/m
    ky: float  # warp structural spring, N/m
    kd: float  # each diagonal spring, N/m
    kb_warp: float  # second-difference bending along the warp, N/m
    kb_weft: float
    shear: float  # effective shear stiffness (= kd), N/m

    def tensile(self) -> tuple[float, float]:
        """(E_warp, E_weft) this lattice reproduces, N/m."""
        kx, ky, kd = self.kx, self.ky, self.kd
        return ky + kd * kx / (kx + kd), kx + kd * ky / (ky + kd)


def _solve_fixed_kd(e_warp: float, e_weft: float, kd: float) -> tuple[float, float] | None:
    """k_x, k_y (each above 2 % of its target) matching e_warp, e_weft for this k_d, or None.

    With k_y(k_x) = e_warp - k_d k_x / (k_x + k_d) substituted, the weft equation
    f(k_x) = k_x + k_d k_y / (k_y + k_d) - e_weft is strictly increasing in k_x while k_y > 0
    (f' = 1 - k_d^4 / ((k_x + k_d)^2 (k_y + k_d)^2) > 0), so bisection finds its root to machine
    precision however ill-conditioned the system is (k_d >> k_x, k_y: knits with E_warp ~ E_weft,
    where plain fixed-point iteration converges arbitrarily slowly).
    """
    def ky_of(kx: float) -> float:
        return e_warp - kd * kx / (kx + kd)

    def f(kx: float) -> float:
        ky = ky_of(kx)
        return kx + kd * ky / (ky + kd) - e_weft

    lo = 0.02 * e_weft
    hi = e_weft
    if kd > 0.98 * e_warp:  # k_y reaches its 2 % floor at this k_x
        hi = min(hi, 0.98 * e_warp * kd / (kd - 0.98 * e_warp))
    if hi <= lo or ky_of(lo) <= 0.02 * e_warp or f(lo) > 0 or f(hi) < 0:
        return None
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if f(mid) < 0:
            lo = mid
        else:
            hi = mid
    kx = lo if abs(f(lo)) <= abs(f(hi)) else hi
    ky = ky_of(kx)
    if kx <= 0.02 * e_weft or ky <= 0.02 * e_warp:
        return None
    return kx, ky


def solve_lattice(e_warp: float, e_weft: float, g: float) -> tuple[float, float, float]:
    """k_x, k_y, k_d >= 0 with the lattice's uniaxial stiffness equal to e_warp, e_weft."""
    kd = g
    for _ in range(60):
        if kd <= 0:
            break
        sol = _solve_fixed_kd(e_warp, e_weft, kd)
        if sol is not None:
            return sol[0], sol[1], kd
        kd *= 0.85
    return e_weft, e_warp, 0.0


def lattice_for(fabric: Fabric, cell: float) -> LatticeStiffness:
    kx, ky, kd = solve_lattice(fabric.stretch_warp, fabric.stretch_weft, fabric.shear)
    return LatticeStiffness(kx=kx, ky=ky, kd=kd, kb_warp=fabric.bending_warp / cell ** 2,
                            kb_weft=fabric.bending_weft / cell ** 2, shear=kd)
