"""engine.guard: a numerical blow-up is told from a contact that resists."""

from __future__ import annotations

import numpy as np
import pytest

from engine.guard import HELD_NEAR_M, judge_chunk, on_body
from engine.model import build_model
from engine.pattern import load_pattern
from engine.simulate import SimOptions, SimulationError, simulate

T = 64 * 2e-5  # a chunk
VMAX = 50.0


def _scene(n=10):
    x0 = np.random.default_rng(0).uniform(-0.1, 0.1, (n, 3))
    return x0, x0.copy(), np.zeros((n, 3)), np.zeros(n, np.uint8), np.ones(n, bool)


def test_fast_particle_pressed_on_the_body_that_stays_put_is_a_held_contact():
    x0, x1, v, contact, free = _scene()
    v[3] = [40.0, 30.0, 10.0]  # 51 m/s
    x1[3] += [1e-6, 0.0, 0.0]  # moved 1 um in the chunk
    contact[3] = 1
    out = judge_chunk(x0, x1, v, contact, free, T, True, VMAX, 0.01, 0.011, 0.1)
    assert not out.blowup and out.detail.startswith("held contact") and out.particles == 1
    assert np.allclose(v[3], [1e-6 / T, 0.0, 0.0]) and not v[np.arange(10) != 3].any()


def test_fast_particle_that_really_moves_is_a_blowup():
    x0, x1, v, contact, free = _scene()
    v[3] = [60.0, 0.0, 0.0]
    x1[3] += [60.0 * T, 0.0, 0.0]
    contact[3] = 1  # even in contact
    out = judge_chunk(x0, x1, v, contact, free, T, True, VMAX, 0.01, 0.011, 0.1)
    assert out.blowup and "moving at up to 60" in out.detail
    assert v[3, 0] == 60.0  # untouched: the chunk is thrown away


def test_ringing_particle_with_energy_growing_is_a_blowup():
    """A stiff mode going unstable moves a particle back and forth: tiny net displacement over
    the chunk, but the springs' energy explodes."""
    x0, x1, v, contact, free = _scene()
    v[3] = [0.0, 80.0, 0.0]
    contact[3] = 1
    out = judge_chunk(x0, x1, v, contact, free, T, True, VMAX, 0.01, 0.05, 0.1)
    assert out.blowup and "elastic energy" in out.detail


def test_fast_free_particle_that_does_not_move_is_a_blowup():
    x0, x1, v, contact, free = _scene()
    v[3] = [0.0, 80.0, 0.0]
    out = judge_chunk(x0, x1, v, contact, free, T, True, VMAX, 0.01, 0.011, 0.1)
    assert out.blowup and "1 of them free of the body" in out.detail


def test_fast_particle_just_off_the_body_counts_as_pressed_on_it():
    """A particle ticking against the body (off it at the chunk's end) or a cell out from neighbours
    in contact is held there all the same; one far from the body is not."""
    import trimesh
    from engine.body import body_from_arrays
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    body = body_from_arrays(ball.vertices, ball.faces, name="ball", spacing=0.01, use_cache=False)
    skin = 0.004
    x = np.array([[0.1 + skin + 0.5 * HELD_NEAR_M, 0.0, 0.0], [0.0, 0.1 + skin + 3 * HELD_NEAR_M, 0.0],
                  [0.0, 0.0, 0.1 + skin]])
    v = np.array([[0.0, 60.0, 0.0], [0.0, 0.0, 60.0], [1.0, 0.0, 0.0]])  # two fast, one slow
    contact = np.zeros(3, np.uint8)
    pressed = on_body(contact, x, v, np.ones(3, bool), VMAX, body, skin)
    assert pressed.tolist() == [1, 0, 0] and not contact.any()  # only the fast one near the skin
    out = judge_chunk(x, x.copy(), v, pressed, np.array([True, False, True]), T, True, VMAX, 0.01, 0.011, 0.1)
    assert not out.blowup and out.detail.startswith("held contact")
    assert on_body(contact, x, v, np.ones(3, bool), VMAX, None, skin).tolist() == [0, 0, 0]  # no body


@pytest.mark.parametrize("share, held", [(0.3, True), (0.6, False)])
def test_a_pressed_particle_sliding_slower_than_half_the_limit_is_held(share, held):
    """s000's cuffs slid on the forearm at 1-6 m/s with peaks over the limit, energy flat: held.
    Moving at more than HELD_MOTION x the limit is not a contact that resists."""
    x0, x1, v, contact, free = _scene()
    v[3] = [0.0, 0.0, 55.0]
    x1[3] += [share * VMAX * T, 0.0, 0.0]
    contact[3] = 1
    out = judge_chunk(x0, x1, v, contact, free, T, True, VMAX, 0.01, 0.011, 0.1)
    assert out.blowup is not held


def test_non_finite_is_a_blowup():
    x0, x1, v, contact, free = _scene()
    x1[2, 0] = np.nan
    out = judge_chunk(x0, x1, v, contact, free, T, False, VMAX, 0.01, np.inf, 0.1)
    assert out.blowup and "non-finite" in out.detail


def test_a_step_far_too_long_fails_naming_a_numerical_blowup():
    pat = {"units": "cm", "fabric": "gray-interlock",
           "pieces": [{"name": "a", "outline": [[0, 0], [12, 0], [12, 10], [0, 10]]},
                      {"name": "b", "outline": [[0, 0], [12, 0], [12, 10], [0, 10]],
                       "placement": {"translation": [16, 0, 0]}}],
           "seams": [{"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                      "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}]}
    model = build_model(load_pattern(pat))
    with pytest.raises(SimulationError, match=r"unstable \(numerical blow-up: .*\) at t = .* after 2 back-offs"):
        simulate(model, None, SimOptions(dt=2e-3, max_backoffs=2, drape_time_max=0.5))
