"""engine.material: the lattice reproduces each fabric's tensile stiffness; shear and bending maps."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.fabrics import Fabric, presets
from engine.material import LatticeStiffness, lattice_for, solve_lattice

PRESETS = sorted(presets())


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("cell", [0.005, 0.01, 0.02])
def test_presets_tensile_reproduced(name, cell):
    f = presets()[name]
    lat = lattice_for(f, cell)
    e_warp, e_weft = lat.tensile()
    assert e_warp == pytest.approx(f.stretch_warp, rel=1e-6)
    assert e_weft == pytest.approx(f.stretch_weft, rel=1e-6)
    assert lat.kx > 0 and lat.ky > 0
    assert 0 <= lat.kd <= f.shear * (1 + 1e-12)
    assert lat.shear == lat.kd
    assert lat.kb_warp == pytest.approx(f.bending_warp / cell ** 2)
    assert lat.kb_weft == pytest.approx(f.bending_weft / cell ** 2)


def test_woven_shear_is_matched_exactly():
    """Wovens (G well below E) keep their measured shear: k_d = G."""
    for name in ("11oz-black-denim", "royal-target", "cotton", "white-dots-on-blk"):
        f = presets()[name]
        assert lattice_for(f, 0.01).kd == pytest.approx(f.shear, rel=1e-12)


def test_warp_is_the_y_spring():
    f = presets()["11oz-black-denim"]  # weft ~5x stiffer than warp
    lat = lattice_for(f, 0.01)
    assert lat.kx > lat.ky


def test_tensile_formula():
    lat = LatticeStiffness(kx=3.0, ky=5.0, kd=2.0, kb_warp=0, kb_weft=0, shear=2.0)
    assert lat.tensile() == pytest.approx((5 + 2 * 3 / 5, 3 + 2 * 5 / 7))


stiff = st.floats(1.0, 1e4)


@settings(max_examples=200)
@given(stiff, stiff, st.floats(0.01, 100.0))
def test_random_fabrics_tensile_reproduced(e_warp, e_weft, shear_ratio):
    """Any E_warp, E_weft, G (G up to 100x the tensile stiffness, like soft knits): tensile matched
    within 1e-6, k_d <= G, springs positive."""
    g = shear_ratio * min(e_warp, e_weft)
    kx, ky, kd = solve_lattice(e_warp, e_weft, g)
    lat = LatticeStiffness(kx=kx, ky=ky, kd=kd, kb_warp=0, kb_weft=0, shear=kd)
    ew, ef = lat.tensile() if kd > 0 else (ky, kx)
    assert ew == pytest.approx(e_warp, rel=1e-6)
    assert ef == pytest.approx(e_weft, rel=1e-6)
    assert kx > 0 and ky > 0 and 0 <= kd <= g


def test_near_isotropic_knit_with_large_shear():
    """Ill-conditioned case (E_warp ~ E_weft, G >> E): a plain fixed-point iteration stalls here."""
    kx, ky, kd = solve_lattice(144.6378605677792, 142.36751433538458, 7305.619755522525)
    lat = LatticeStiffness(kx=kx, ky=ky, kd=kd, kb_warp=0, kb_weft=0, shear=kd)
    assert lat.tensile() == pytest.approx((144.6378605677792, 142.36751433538458), rel=1e-9)


def test_inline_fabric():
    f = Fabric(name="jersey", areal_density=0.19, stretch_warp=40.0, stretch_weft=70.0, shear=70.0,
               bending_warp=2.3e-5, bending_weft=1.4e-5)
    lat = lattice_for(f, 0.01)
    assert lat.tensile() == pytest.approx((40.0, 70.0), rel=1e-6)
    assert lat.kd <= 70.0
