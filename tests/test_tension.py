"""engine.tension: link strains, per-particle strain/stress, the strain colour map, sRGB helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import tension as T
from engine.model import build_model
from engine.pattern import load_pattern


def _model(grain_deg: float = 90.0, curved: bool = True):
    piece = {"name": "p", "outline": [[0, 0], [20, 0], [24, 25], [0, 25]], "grain_deg": grain_deg}
    if curved:
        piece["curves"] = [{"edge": 2, "kind": "quadratic", "control": [[12, 30]]}]
    return build_model(load_pattern({"units": "cm", "cell_size": 1.0, "pieces": [piece]}))


@pytest.fixture(scope="module")
def model():
    return _model()


def _scaled_along(model, direction, factor):
    """x0 stretched by `factor` along the unit vector `direction` (in the z = 0 piece plane)."""
    x = model.x0.reshape(-1, 3).copy()
    d = np.array([direction[0], direction[1], 0.0])
    return x + (factor - 1.0) * (x @ d)[:, None] * d[None, :]


def test_rest_has_zero_strain(model):
    t = T.particle_tension(model, model.x0.reshape(-1, 3))
    for a in (t.warp, t.weft, t.shear, t.tension):
        assert np.abs(a).max() < 1e-12
    for a in (t.stress_warp, t.stress_weft, t.stress_shear):  # N/m
        assert np.abs(a).max() < 1e-9


@pytest.mark.parametrize("grain_deg", [90.0, 30.0])
def test_uniform_warp_stretch(grain_deg):
    m = _model(grain_deg)
    g = math.radians(grain_deg)
    x = _scaled_along(m, (math.cos(g), math.sin(g)), 1.05)
    t = T.particle_tension(m, x)
    ls = t.links
    assert np.allclose(ls.warp[ls.warp_mask], 0.05, atol=1e-12)
    assert np.abs(ls.weft[ls.weft_mask]).max() < 1e-12
    # both diagonals stretch alike: no shear
    assert np.allclose(ls.d1[ls.d1_mask], ls.d1[ls.d1_mask][0], atol=1e-12)
    assert np.abs(ls.cell_gamma[ls.cell_mask]).max() < 1e-12
    has_warp = np.zeros(m.H * m.W, bool)
    wm = ls.warp_mask
    has_warp |= wm.reshape(-1)
    has_warp[m.W:] |= wm[:-1].reshape(-1)  # end nodes of the warp links
    assert has_warp.sum() > 0.9 * m.n_particles
    assert np.allclose(t.warp[has_warp], 0.05, atol=1e-12)
    assert np.abs(t.weft).max() < 1e-12
    assert np.allclose(t.tension[has_warp], 0.05, atol=1e-12)
    # stress: the link family carries K eps; the lattice law adds the diagonals' share
    lat = m.pieces[0].lattice
    st = T.link_stress(m, ls)
    assert np.allclose(st["warp"][ls.warp_mask], lat.ky * 0.05)
    assert np.allclose(t.stress_warp[has_warp], (lat.ky + lat.kd) * 0.05)
    assert np.allclose(t.stress_weft[has_warp], lat.kd * 0.05)


def test_weft_compression_is_negative(model):
    x = _scaled_along(model, (1.0, 0.0), 0.98)  # grain 90: the weft is along +u
    t = T.particle_tension(model, x)
    ls = t.links
    assert np.allclose(ls.weft[ls.weft_mask], -0.02, atol=1e-12)
    assert np.abs(ls.warp[ls.warp_mask]).max() < 1e-12
    live = model.mass.reshape(-1) > 0
    assert t.tension[live].max() < 1e-12  # nothing is stretched
    assert ls.structural().min() == pytest.approx(-0.02)


def test_simple_shear(model):
    g = 0.01
    x = model.x0.reshape(-1, 3).copy()
    x[:, 0] += g * x[:, 1]  # weft (u) displaced in proportion to warp (v)
    ls = T.link_strains(model, x)
    assert np.allclose(ls.cell_gamma[ls.cell_mask], g, rtol=1e-4)
    t = T.particle_tension(model, x)
    # principal strain of pure shear ~ gamma / 2 (+ the tiny warp stretch g^2 / 2)
    inner = t.links.cell_mask.reshape(-1) & (model.mass.reshape(-1) > 0)
    assert np.allclose(t.tension[inner], g / 2, rtol=0.02)


def test_colour_scale_endpoints():
    e = np.array([0.0, 0.025, 0.05, 0.075, 0.10, 0.5, -0.05, -0.2, np.nan])
    c = T.strain_colors(e)
    assert c.dtype == np.uint8 and c.shape == (len(e), 3)
    assert c[0].tolist() == [0, 0, 255]  # 0 %: blue
    assert c[1].tolist() == [0, 255, 255]
    assert c[2].tolist() == [0, 255, 0]  # half the scale: green
    assert c[3].tolist() == [255, 255, 0]  # yellow
    assert c[4].tolist() == [255, 0, 0]  # 10 %: red
    assert c[5].tolist() == [255, 0, 0]  # clamped
    assert c[6].tolist() == list(T.COMPRESSION_COLOR)  # -5 %: violet
    assert c[7].tolist() == list(T.COMPRESSION_COLOR)  # clamped
    assert c[8].tolist() == [128, 128, 128]
    # a custom scale, compression shown as 0
    c2 = T.strain_colors(np.array([0.2, -0.1]), scale=0.2, compression_scale=None)
    assert c2.tolist() == [[255, 0, 0], [0, 0, 255]]
    # monotone hue walk: red channel never decreases on the stretch side
    ramp = T.strain_colors(np.linspace(0, 0.1, 101))
    assert np.all(np.diff(ramp[:, 0].astype(int)) >= 0)
    with pytest.raises(ValueError):
        T.strain_colors(e, scale=0.0)


def test_srgb_linear_helpers():
    assert T.srgb_to_linear(np.array([0, 255], np.uint8)).tolist() == [0.0, 1.0]
    assert T.srgb_to_linear(np.array([0.5]))[0] == pytest.approx(0.21404, abs=1e-4)
    assert T.srgb_to_linear(np.array([0.04]))[0] == pytest.approx(0.04 / 12.92)
    v = np.linspace(0, 1, 257)
    assert np.allclose(T.linear_to_srgb(T.srgb_to_linear(v)), v, atol=1e-12)
    c8 = np.array([[128, 64, 255, 200]], np.uint8)
    lin = T.srgb8_to_linear8(c8)
    assert lin.tolist() == [[55, 13, 255, 200]]  # alpha kept


def test_embedded_values_interpolate_positions(model):
    xe = T.embedded_values(model, model.x0.reshape(-1, 3))
    assert np.abs(xe - model.emb_x0).max() < 1e-12  # flat piece: the embedding reproduces rest positions
    cp, ce = T.tension_colors(model, model.x0.reshape(-1, 3))
    assert cp.shape == (model.H * model.W, 3) and ce.shape == (len(model.pts.uv), 3)
    assert (ce == [0, 0, 255]).all()
