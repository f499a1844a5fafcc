"""engine.pushout: pieces that start up to 3 cm inside the body are pushed out before sewing."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh

from engine.body import body_from_arrays
from engine.model import build_model
from engine.pattern import load_pattern
from engine.pushout import PUSH_OUT_CLEARANCE, PUSH_OUT_MAX, push_out_start
from engine.simulate import SimOptions, SimulationError, simulate

SKIN = SimOptions().skin


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    """A 10 cm ball at the origin."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SEAMSIM_CACHE_DIR", str(tmp_path_factory.mktemp("sdf")))
        s = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
        yield body_from_arrays(np.asarray(s.vertices), np.asarray(s.faces), name="ball", spacing=0.005)


def _sheet(y_cm: float, name: str = "lid") -> dict:
    """A horizontal 30 x 30 cm sheet at height y_cm, centred over the ball."""
    return {"units": "cm", "cell_size": 1.0, "fabric": "gray-interlock",
            "pieces": [{"name": name, "outline": [[-15, -15], [15, -15], [15, 15], [-15, 15]],
                        "placement": {"translation": [0, y_cm, 0], "rotation_deg": [-90, 0, 0]}}]}


def _start(pat):
    model = build_model(load_pattern(pat))
    x = model.x0.reshape(-1, 3).copy()
    free = model.inv_mass.reshape(-1) > 0
    return model, x, free


def test_shallow_start_is_moved_out_as_a_whole(sphere):
    model, x, free = _start(_sheet(8.0))  # the sheet's centre is 2 cm inside the ball
    x_before = x.copy()
    msgs, refused = push_out_start(model, sphere, x, free, SKIN)
    assert not refused and len(msgs) == 1 and "'lid'" in msgs[0] and "2.0 cm inside" in msgs[0] and "as a whole" in msgs[0]
    phi, _ = sphere.sample(x[free])
    target = SKIN + PUSH_OUT_CLEARANCE
    assert phi.min() >= target - 1e-6 and phi.min() < target + 2e-3  # out to the skin, not far beyond
    d = x[free] - x_before[free]
    assert np.allclose(d, d[0], atol=1e-12) and np.hypot(d[0, 0], d[0, 2]) < 0.1 * d[0, 1]  # up (the facets tilt it)
    assert 0.02 < d[0, 1] < 0.02 + target + 2e-3


def test_outside_start_is_left_alone(sphere):
    model, x, free = _start(_sheet(11.0))
    x_before = x.copy()
    assert push_out_start(model, sphere, x, free, SKIN) == ([], "")
    assert np.array_equal(x, x_before)


def test_deeper_start_is_refused_naming_piece_and_depth(sphere):
    model, x, free = _start(_sheet(10.0 - 100 * PUSH_OUT_MAX - 1.0, name="deep"))  # 4 cm inside
    # (the facets lie up to 2 mm below the sphere at the top)
    x_before = x.copy()
    msgs, refused = push_out_start(model, sphere, x, free, SKIN)
    assert msgs == [] and np.array_equal(x, x_before)
    assert re.search(r"'deep' \(\d+ particles, 3\.[89] cm deep\); up to 3 cm is pushed out", refused), refused
    with pytest.raises(SimulationError, match="pieces start inside the body"):
        simulate(build_model(load_pattern(_sheet(6.0, name="deep"))), sphere, SimOptions(drape_time_max=0.05))


def test_wrapped_piece_is_projected_out(sphere):
    """A band wrapped 300 degrees around the ball at 9.5 cm: its inside normals cancel, so no
    rigid move can help; each particle is projected out instead."""
    r = 9.5
    width = 2 * np.pi * r * 300 / 360
    pat = {"units": "cm", "cell_size": 1.0, "fabric": "gray-interlock",
           "pieces": [{"name": "band", "outline": [[0, -5], [width, -5], [width, 5], [0, 5]],
                       "placement": {"wrap": {"radius": r, "axis": "v", "at": width / 2},
                                     "translation": [-width / 2, 0, r]}}]}
    model, x, free = _start(pat)
    phi0, _ = sphere.sample(x[free])
    assert -0.006 < phi0.min() < -0.004
    msgs, _ = push_out_start(model, sphere, x, free, SKIN)
    assert len(msgs) == 1 and "'band'" in msgs[0] and "particles projected out" in msgs[0]
    phi, _ = sphere.sample(x[free])
    assert phi.min() >= SKIN + PUSH_OUT_CLEARANCE - 1e-5


def test_run_reports_the_push_as_a_warning(sphere):
    from engine.metrics import compute_metrics

    model = build_model(load_pattern(_sheet(8.5)))
    res = simulate(model, sphere, SimOptions(drape_time_max=0.05, drape_time_min=0.0))
    assert len(res.warnings) == 1 and "'lid' started up to 1.5 cm inside" in res.warnings[0]
    m = compute_metrics(model, res, sphere)
    assert m["warnings"] == res.warnings and m["penetrating_particles"] == 0
