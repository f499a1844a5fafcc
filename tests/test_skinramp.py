"""engine.skinramp: the body-contact skin that thins in the drape (skin_drape, 1 mm by default)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.skinramp import SkinRamp, skin_at


def test_the_skin_is_thick_until_the_ramp_starts_then_linear_to_its_final_value():
    assert skin_at(5.0, 0.004, 0.001, None, 0.05) == 0.004  # not started
    assert skin_at(0.99, 0.004, 0.001, 1.0, 0.05) == 0.004  # before it starts
    assert skin_at(1.0, 0.004, 0.001, 1.0, 0.05) == pytest.approx(0.004)  # starts thick
    assert skin_at(1.02, 0.004, 0.001, 1.0, 0.05) == pytest.approx(0.004 - 0.003 * 0.4)
    assert skin_at(1.05, 0.004, 0.001, 1.0, 0.05) == 0.001
    assert skin_at(3.0, 0.004, 0.001, 1.0, 0.05) == 0.001
    assert skin_at(1.0, 0.004, 0.001, 1.0, 0.0) == 0.001  # no ramp: at once


def test_the_ramp_starts_once_and_the_skin_counts_as_final_only_after_it():
    r = SkinRamp(0.004, 0.001, 0.05)
    assert r.active and not r.settled_skin(10.0)  # not started: not final
    r.start(1.0)
    r.start(2.0)  # a later calm window keeps the first start
    assert r.t0 == 1.0 and r.at(1.025) == pytest.approx(0.0025)
    assert not r.settled_skin(1.0499) and r.settled_skin(1.05)
    off = SkinRamp(0.004, None, 0.05)  # off (and final == skin): nothing changes, always final
    off.start(1.0)
    assert not off.active and off.t0 is None and off.at(2.0) == 0.004 and off.settled_skin(0.0)
    assert not SkinRamp(0.004, 0.004, 0.05).active
    assert not SkinRamp(0.0005, 0.001, 0.05).active  # a user's skin thinner than skin_drape stays: it only thins


def _still_drape(opt):
    """Stages and a State at rest in the drape stage (every window's drift 0, every seam welded)."""
    from engine.model import build_model
    from engine.pattern import load_pattern
    from engine.simulate import Stages
    from pattern_util import stub_pattern

    model = build_model(load_pattern(stub_pattern(1.0)))
    s = model.state()
    s.stage, s.welded[:] = "drape", 1
    stages = Stages(model, object(), opt, model.mass.reshape(-1) > 0)
    stages.window = (s.x.copy(), 0.0, 0)  # the first drift window starts with the drape (as Stages._end_sewing)
    return stages, s


def test_a_run_thins_its_skin_at_the_first_calm_window_or_a_set_drape_time_and_ends_on_the_test():
    """At rest from the drape's start: the first 20 ms window passes the test at t = 0.02 s, the
    skin goes 4 -> 1 mm over 0.05 s, and only the windows from t = 0.07 s count towards the 0.04 s
    calm (two 20 ms windows, from 0.08 s): the run ends at 0.12 s (off: at 0.04 s), with
    the final skin in every chunk's Control from 0.07 s."""
    from engine.options import SimOptions

    def run(**kw):
        # two 20 ms windows (their float sum), each judged on its own drift (eq_span off: the span's
        # first test would wait for 0.1 s of drape)
        opt = SimOptions(eq_time=0.039, drape_time_min=0.0, eq_span=None, **kw)
        stages, s = _still_drape(opt)
        skins, dt = [], 0.005
        for _ in range(1000):
            skins.append(stages.control(s).skin)
            s.t = s.t_stage = round(s.t + dt, 9)
            if stages.after_chunk(s, 0.0):
                return s.t, skins, stages
        raise AssertionError("never settled")

    t_off, skins_off, st = run(skin_drape=None)
    assert t_off == pytest.approx(0.04) and set(skins_off) == {None} and st.converged  # off: as before
    t_end, skins, st = run(skin_drape=0.001, skin_ramp_time=0.05, skin_ramp_after=3600.0)
    assert st.converged and st.stop_reason == "equilibrium"
    assert t_end == pytest.approx(0.12)
    assert skins[:4] == [0.004] * 4  # until the first calm window ends (t = 0.02): thick
    assert skins[4] == pytest.approx(0.004) and skins[8] == pytest.approx(0.004 - 0.003 * 0.4)
    assert np.allclose(skins[14:], 0.001) and st.skin.at(t_end) == 0.001
    # the default trigger: the ramp starts with the drape (its first chunk, t = 0.005), final from 0.105 s;
    # windows from 0.12 s count: the run ends at 0.16 s
    t_end, skins, st = run(skin_drape=0.001, skin_ramp_time=0.1)
    assert st.converged and t_end == pytest.approx(0.16) and st.skin.t0 == pytest.approx(0.005)
    assert skins[0] == 0.004 and skins[11] == pytest.approx(0.004 - 0.003 * 0.5) and np.allclose(skins[21:], 0.001)


def test_the_step_gets_the_chunks_skin_or_the_options():
    """Integrator.body_group hands the Control's skin to body contact (None: SimOptions.skin)."""
    import trimesh

    from engine.body import body_from_arrays
    from engine.integrator import Control, Integrator
    from engine.model import build_model
    from engine.options import SimOptions
    from engine.pattern import load_pattern
    from pattern_util import stub_pattern

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.1)
    ball = body_from_arrays(mesh.vertices, mesh.faces, name="ball", spacing=0.008, use_cache=False)
    integ = Integrator(build_model(load_pattern(stub_pattern(1.0))), ball, SimOptions())
    ctrl = Control(ramp=1.0, grow=1.0, gravity=-9.81, damping=8.0, friction=0.3)
    assert integ.body_group(ctrl)[3] == 0.004
    ctrl.skin = 0.0015
    assert integ.body_group(ctrl)[3] == 0.0015
