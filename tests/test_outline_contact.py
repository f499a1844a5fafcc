"""engine.outline_contact: the embedded outline points collide with the body through their ties."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from engine.body import body_from_arrays
from engine.outline_contact import EMBED_NEAR_M, collide_outline

R, SKIN = 0.1, 0.001


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    import os
    os.environ.setdefault("SEAMSIM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=R)
    return body_from_arrays(mesh.vertices, mesh.faces, name="sphere", spacing=0.008, use_cache=False)


def _case(lift: float):
    """Two ties: x_0 on the skin + 0.5 mm at the sphere's +x pole, x_1 1 cm round it and `lift`
    farther out, and one point extrapolated past x_0: x_e = 2 x_0 - x_1 (weights 2, -1), as an
    outline point past a cloth that bends off the body; (lift 4 mm: 2 mm inside the body)."""
    r = R + SKIN + 5e-4
    x = np.array([[r, 0.0, 0.0], [r + lift, 0.01, 0.0]])
    idx = np.array([[0, 1]], np.int64)
    w = np.array([[2.0, -1.0]])
    return x, idx, w


def _embedded(x, idx, w):
    return (w[0, :, None] * x[idx[0]]).sum(axis=0)


def test_an_outline_point_below_the_skin_is_moved_out_to_it_by_its_ties(sphere):
    x, idx, w = _case(0.004)
    v = np.zeros_like(x)
    v[:, 0] = [-0.3, -0.1]  # the point moves inward at 2 * -0.3 + 0.1 = -0.5 m/s
    im = np.array([2.0, 1.0])
    phi0 = sphere.sample(_embedded(x, idx, w)[None])[0][0]
    assert phi0 < SKIN - 1e-3  # 3 mm below the skin
    clear = np.full(2, -1.0)  # both ties in contact
    x1 = x.copy()
    assert collide_outline(x1, v, im, idx, w, sphere.sdf, sphere.origin, sphere.inv_h, SKIN, 0.0, 0.0, clear) == 1
    xe, n = _embedded(x1, idx, w), sphere.sample(_embedded(x1, idx, w)[None])[1][0]
    assert sphere.sample(xe[None])[0][0] == pytest.approx(SKIN, abs=2e-7)
    d = x1 - x  # the positive tie by im w d / (im w^2) = d / w; the negative one (pushed inward) not at all
    de = xe - _embedded(x, idx, w)
    assert d[0] == pytest.approx(de / 2, abs=1e-12) and (d[1] == 0).all()
    assert np.dot(_embedded(v, idx, w), n) == pytest.approx(0.0, abs=1e-9)  # its inward speed cancelled


def test_points_above_the_skin_or_with_far_ties_are_left_alone(sphere):
    x, idx, w = _case(0.0)  # not bent: the point stays above the skin
    assert sphere.sample(_embedded(x, idx, w)[None])[0][0] > SKIN
    v = np.zeros_like(x)
    x1 = x.copy()
    assert collide_outline(x1, v, np.ones(2), idx, w, sphere.sdf, sphere.origin, sphere.inv_h, SKIN, 0.0, 0.0,
                           np.full(2, -1.0)) == 0 and (x1 == x).all()
    x, idx, w = _case(0.004)  # below the skin, but the clearance cache says its ties are far
    assert collide_outline(x, v, np.ones(2), idx, w, sphere.sdf, sphere.origin, sphere.inv_h, SKIN, 0.0, 0.0,
                           np.full(2, 2 * EMBED_NEAR_M)) == 0


def test_the_option_hands_every_embedded_point_to_the_step_or_none(sphere):
    """outline_contact on: the step's body tuple carries the model's embedded points (idx, w); off
    (the default): none, and the step skips the pass."""
    from engine.integrator import Integrator
    from engine.model import build_model
    from engine.options import SimOptions
    from engine.pattern import load_pattern
    from pattern_util import stub_pattern

    model = build_model(load_pattern(stub_pattern(1.0)))
    on = Integrator(model, sphere, SimOptions(outline_contact=True, skin=0.001))._outline
    assert on[0].shape == model.emb.idx.shape and (on[1] == model.emb.w).all()
    assert Integrator(model, sphere, SimOptions())._outline[0].shape[0] == 0
    assert not SimOptions().outline_contact and SimOptions().skin == 0.004
