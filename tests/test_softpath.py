"""engine.softpath: the soft model scales the membrane (grid links and the pieces' lattices, which
the seam springs and pull caps follow) and nothing else, so its step is ~1/sqrt(alpha) longer; a
run on the soft path switches to the real fabric when sewing ends (or later, with
soft_path_drape) and ends on the real fabric's equilibrium, near the default run's."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import geom_of, pattern, rect, seam, side
from engine.integrator import Integrator, seam_arrays
from engine.model import build_model
from engine.options import SimOptions
from engine.simulate import simulate
from engine.softpath import SOFT_LINKS, soft_model


@pytest.fixture(scope="module")
def model():
    return build_model(geom_of(pattern([rect("a", 8, 6), rect("b", 8, 6, placement={"translation": [0, 0, 2]})],
                                       [seam("s", side("a", 0, 1), side("b", 0, 1))], cell_size=1.0)))


@pytest.fixture(scope="module")
def ref(model):
    """The default run (no soft path)."""
    return simulate(model, None, SimOptions())


def _aligned(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """x moved by the rigid motion that best fits it to ref (free space: the garment may drift)."""
    cx, cr = x.mean(0), ref.mean(0)
    u, _, vt = np.linalg.svd((x - cx).T @ (ref - cr))
    r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return (x - cx) @ r + cr


def test_the_soft_model_scales_the_membrane_only_and_its_step_is_longer(model):
    soft = soft_model(model, 0.25)
    for k in SOFT_LINKS:
        assert np.array_equal(getattr(soft, k), 0.25 * getattr(model, k))
    for k in ("kbx", "kby", "mass", "rest", "x0"):
        assert np.array_equal(getattr(soft, k), getattr(model, k))
    assert soft.pieces[0].lattice.kx == pytest.approx(0.25 * model.pieces[0].lattice.kx)
    assert soft.pieces[0].lattice.kb_warp == model.pieces[0].lattice.kb_warp
    # the pull caps follow the soft fabric (the strain cap strains it as far); the speed cap does not
    real_sa, soft_sa = seam_arrays(model, SimOptions()), seam_arrays(soft, SimOptions())
    assert soft_sa.cap_max == pytest.approx(0.25 * real_sa.cap_max)
    h_real, h_soft = Integrator(model, None, SimOptions()).h, Integrator(soft, None, SimOptions()).h
    assert 1.8 < h_soft / h_real < 2.05  # 1/sqrt(0.25) = 2 where the membrane sets the bound


@pytest.mark.parametrize("gap", [0.0, 0.005])
def test_a_soft_path_run_switches_while_sewing_and_ends_near_the_default_state(model, ref, gap):
    res = simulate(model, None, SimOptions(soft_path=1 / 9, soft_path_gap=gap))
    sp = res.soft_path
    assert res.converged and res.stop_reason == "equilibrium" and res.sew_end == "all welded"
    if gap:  # the last mm of the 2 cm gap close on the real fabric
        assert 0.0 < sp["t_switch"] < res.sew_time
    else:  # the switch at the end of sewing
        assert sp["t_switch"] == pytest.approx(res.sew_time)
    assert sp["dt_soft_us"] > 2.5 * sp["dt_real_us"] and res.dt == pytest.approx(sp["dt_real_us"] * 1e-6)
    assert res.dt == pytest.approx(ref.dt)  # the run ends on the real fabric's step
    assert res.steps < ref.steps and not ref.soft_path
    live = model.mass.reshape(-1) > 0
    d = np.linalg.norm(_aligned(res.x[live], ref.x[live]) - ref.x[live], axis=1)
    assert d.max() < 2e-3  # a default run with seed 1 ends 0.92 mm (max) from the default's
    assert res.seam_gap_max < SimOptions().weld_tol


def test_soft_path_drape_switches_in_the_drape_and_the_option_is_checked(model):
    res = simulate(model, None, SimOptions(soft_path=0.25, soft_path_drape=0.05))
    assert res.converged and res.soft_path["t_switch"] > res.sew_time
    with pytest.raises(ValueError, match="option soft_path: "):
        SimOptions(soft_path=0.0)
    with pytest.raises(ValueError, match="option soft_path: "):
        SimOptions(soft_path=1.5)
    assert not simulate(model, None, SimOptions(soft_path=1.0, sew_time_max=0.01, drape_time_max=0.01)).soft_path
