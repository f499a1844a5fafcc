"""engine.guard: a numerical blow-up is told from a contact that resists."""

from __future__ import annotations

import numpy as np
import pytest

from engine.guard import judge_chunk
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
