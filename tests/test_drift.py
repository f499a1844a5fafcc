"""engine.drift: drift speeds with the garment's best-fit rigid motion taken out (free space)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.drift import garment_groups, rigid_fit, shape_drift_speed
from engine.model import build_model
from engine.pattern import load_pattern


def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_rigid_motion_is_no_drift():
    rng = np.random.default_rng(0)
    x0 = rng.uniform(-0.3, 0.3, (500, 3))
    x1 = x0 @ _rot([1, 2, 0.5], 0.03).T + [0.002, -0.001, 0.004]  # a slow spin and drift over a window
    groups, mass = np.zeros(500, int), rng.uniform(1e-5, 3e-5, 500)
    assert np.allclose(rigid_fit(x0, x1, mass), x1, atol=1e-12)
    assert shape_drift_speed(x1, x0, 0.02, groups, mass).max() < 1e-9
    plain = np.linalg.norm(x1 - x0, axis=1) / 0.02
    assert plain.max() > 0.3  # what the plain drift would have counted: up to ~0.6 m/s


def test_deformation_is_measured_on_top_of_a_rigid_motion():
    rng = np.random.default_rng(1)
    x0 = rng.uniform(-0.3, 0.3, (400, 3))
    bump = np.zeros_like(x0)
    bump[:20, 2] = 1e-4  # 20 particles move 0.1 mm in z: 5 mm/s over 20 ms
    R = _rot([0, 1, 0], 0.05)
    x1 = (x0 + bump) @ R.T + [0.01, 0.0, 0.0]
    sp = shape_drift_speed(x1, x0, 0.02, np.zeros(400, int), np.ones(400))
    assert sp[:20] == pytest.approx(5e-3, rel=0.1)
    assert sp[20:].max() < 5e-4  # the fit moves a little for the bump's sake, never as much


def test_groups_follow_the_seams():
    rect = lambda n, tx: {"name": n, "outline": [[0, 0], [10, 0], [10, 10], [0, 10]],  # noqa: E731
                          "placement": {"translation": [tx, 0, 0]}}
    pat = {"units": "cm", "fabric": "gray-interlock", "pieces": [rect("a", 0), rect("b", 14), rect("c", 40)],
           "seams": [{"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                      "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}]}
    model = build_model(load_pattern(pat))
    g = garment_groups(model)
    pid = model.piece_id.reshape(-1)
    live = model.mass.reshape(-1) > 0
    assert np.all(g[~live] == -1)
    ga, gb, gc = (np.unique(g[live & (pid == p)]) for p in range(3))
    assert len(ga) == len(gb) == len(gc) == 1 and ga[0] == gb[0] != gc[0]
