"""engine.tophold: the opt-in vertical hold of a bottom garment's top edge while sewing."""

from __future__ import annotations

import numpy as np

from conftest import PATTERNS_DIR
from engine.body import load_body
from engine.integrator import Control, Integrator
from engine.model import build_model
from engine.options import SimOptions
from engine.pattern import load_pattern
from engine.tophold import TOP_DEPTH, TopHold, top_edge, top_hold_forces


def _model(name: str):
    return build_model(load_pattern(PATTERNS_DIR / f"{name}.json"))


def test_the_trousers_waist_is_held_and_the_tshirt_is_not():
    body = load_body("default")
    trousers = _model("trousers")
    sel = top_edge(trousers, body, 0.004)
    assert len(sel) > 20
    y = trousers.x0.reshape(-1, 3)[sel, 1]
    live_y = trousers.x0.reshape(-1, 3)[trousers.mass.reshape(-1) > 0, 1]
    assert y.min() >= live_y.max() - TOP_DEPTH - 0.03  # the waist, not the cuffs
    names = {trousers.pieces[k].name for k in trousers.piece_id.reshape(-1)[sel]}
    assert len(names) == 4  # round the trunk: every leg piece's top
    assert len(top_edge(_model("tshirt"), body, 0.004)) == 0  # a neckline is no waist
    assert len(top_edge(trousers, None, 0.004)) == 0
    deeper = top_edge(trousers, body, 0.004, depth=0.05)
    assert set(sel) < set(deeper)


def test_the_force_lifts_only_particles_below_their_start_within_the_cap():
    x = np.zeros((4, 3))
    v = np.zeros((4, 3))
    x[:, 1] = [0.99, 0.5, 1.01, 0.999]  # 1 cm below, 50 cm below, above, 1 mm below (moving up fast)
    v[3, 1] = 10.0
    f = np.zeros((4, 3))
    y0 = np.ones(4)
    m = np.full(4, 2e-5)
    w2, cap = 1000.0, 50.0
    top_hold_forces(x, v, f, np.arange(4, dtype=np.int64), y0, m, np.array([w2, cap, 2 * np.sqrt(w2)]))
    assert np.isclose(f[0, 1], 2e-5 * w2 * 0.01)  # the spring, below the cap
    assert np.isclose(f[1, 1], 2e-5 * cap)  # capped
    assert f[2, 1] == 0.0  # above its start: never pulled down
    assert f[3, 1] == 0.0  # its damping would pull it down: nothing
    assert np.array_equal(f[:, [0, 2]], np.zeros((4, 2)))


def test_off_or_draping_the_step_gets_no_held_particles():
    body = load_body("default")
    model = _model("trousers")
    ctrl = Control(ramp=1.0, grow=1.0, gravity=0.0, damping=6.0, friction=0.0, top_hold=True)
    off = Integrator(model, body, SimOptions())
    assert off.body_group(ctrl)[15].shape[0] == 0
    on = Integrator(model, body, SimOptions(sew_top_hold=50.0))
    assert on.body_group(ctrl)[15].shape[0] > 20
    ctrl.top_hold = False  # the drape
    assert on.body_group(ctrl)[15].shape[0] == 0
    hold = on.top_hold
    assert np.array_equal(hold.y0, model.x0.reshape(-1, 3)[hold.idx, 1])
    assert isinstance(hold, TopHold) and np.isclose(hold.par[1], 50.0 * 9.81)
