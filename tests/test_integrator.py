"""engine.integrator's seam arrays: the pull's strain cap per bonding pair (pull_width)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.integrator import pull_width, seam_arrays
from engine.model import build_model
from engine.options import SimOptions
from engine.pattern import load_pattern
from pattern_util import stub_pattern


def test_pull_width_is_the_share_of_the_seam_and_at_least_of_one_cell():
    assert pull_width(0.01, 31, 0.01) == 0.01  # an equal seam: R_s = b
    assert pull_width(0.006, 11, 0.01) == 0.006  # a gathered seam 6 cm long: l_s = 6 cm >= b
    assert pull_width(0.0075, 2, 0.01) == 0.01  # GarmentCode's 7.5 mm armpit seam: one cell
    assert pull_width(0.00075, 2, 0.01) == 0.01  # the 0.75 mm stub beside a side dart
    assert pull_width(0.004, 3, 0.01) == pytest.approx(0.005)  # 8 mm in 2 spacings: half a cell each


def test_a_seam_shorter_than_a_cell_pulls_with_a_cells_strain_cap():
    """cap_max = seam_strain_cap x E_min x width: R_s for the long seam, the whole cell (not its
    0.5 cm) for the stub, so that its pairs close into the linear range that welds them."""
    model = build_model(load_pattern(stub_pattern()))
    opt = SimOptions()
    sa = seam_arrays(model, opt)
    pts = model.pts
    emin = min(min(p.lattice.tensile()) for p in model.pieces)
    long_, stub = (model.seam_names.index(n) for n in ("long", "stub"))
    assert pts.seam_n[stub] == 2 and pts.seam_ls[stub] == pytest.approx(0.005)
    cap = {s: sa.cap_max[pts.pair_seam == s] for s in (long_, stub)}
    assert cap[long_] == pytest.approx(opt.seam_strain_cap * emin * pts.seam_Rs[long_], rel=1e-12)
    assert cap[stub] == pytest.approx(opt.seam_strain_cap * emin * 0.02, rel=1e-12)
    assert (cap[stub] / sa.k_pair[pts.pair_seam == stub] > opt.weld_tol).all()  # linear beyond the weld gap


def test_a_seam_shorter_than_a_cell_pulls_on_a_cell_of_fabric():
    """A pair's strain cap is the force that strains the fabric it pulls on by seam_strain_cap: its
    share of the seam (R_s), but never less than its share of one cell, b / (N_s - 1) (a 3 mm seam
    at 2 cm cells has 2 pairs 3 mm apart; its cap would be 15 % of a long seam's and its linear
    range 0.2 mm)."""
    notch = [[0, 0], [12, 0], [12, 0.3], [12, 10], [0, 10]]  # edge 1 -> 2 is 3 mm long
    pat = {"units": "cm", "cell_size": 2.0, "fabric": "gray-interlock",
           "pieces": [{"name": "a", "outline": notch},
                      {"name": "b", "outline": notch, "placement": {"translation": [0, 0, 3]}}],
           "seams": [{"name": "long", "a": {"piece": "a", "from": 2, "to": 3, "dir": "+"},
                      "b": {"piece": "b", "from": 2, "to": 3, "dir": "+"}},
                     {"name": "short", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                      "b": {"piece": "b", "from": 1, "to": 2, "dir": "+"}}]}
    model = build_model(load_pattern(pat))
    opt = SimOptions()
    sa = seam_arrays(model, opt)
    pts, cell = model.pts, model.pieces[0].grid.cell
    emin = min(model.pieces[0].lattice.tensile())
    assert pts.seam_n[1] == 2 and pts.seam_Rs[1] == pytest.approx(0.003)
    assert pts.seam_Rs[0] > cell / (pts.seam_n[0] - 1)
    short, long_ = pts.pair_seam == 1, pts.pair_seam == 0
    assert sa.cap_max[short] == pytest.approx(opt.seam_strain_cap * emin * cell)
    assert sa.cap_max[long_] == pytest.approx(opt.seam_strain_cap * emin * pts.seam_Rs[0])


def test_held_pairs_caps_double_on_their_own_schedule():
    import numpy as np

    from engine.integrator import HELD_SPEED, HeldGrowth
    g = HeldGrowth(4, doubling=0.02, close_speed=0.5)
    open_ = np.array([True, True, True, False])
    below = np.array([True, True, False, True])
    gap0 = np.array([0.30, 0.30, 0.30, 0.30])
    assert (g.update(gap0, 0.0, open_, below) == 1.0).all()  # the first chunk only measures
    # 10 ms later: pair 0 closed 5 mm (0.5 m/s: pulled in, not held), pair 1 0.5 mm (0.05 m/s,
    # below HELD_SPEED x close_speed = 0.125 m/s: held), pair 2 held but at its limit, pair 3 welded
    gap1 = gap0 - np.array([0.005, 0.0005, 0.0, 0.0])
    f = g.update(gap1, 0.01, open_, below)
    assert HELD_SPEED * 0.5 == pytest.approx(0.125)
    assert f[0] == 1.0 and f[1] == pytest.approx(2.0 ** 0.5) and f[2] == 1.0 and f[3] == 1.0
    f = g.update(gap1, 0.03, open_, below)  # 20 ms with no closing: one more doubling for the held pair
    assert f[1] == pytest.approx(2.0 ** 1.5) and f[0] == pytest.approx(2.0)


def test_held_growth_is_off_by_default():
    from engine.integrator import Integrator
    model = build_model(load_pattern(stub_pattern()))
    assert Integrator(model, None, SimOptions()).held is None
    assert Integrator(model, None, SimOptions(held_doubling_time=0.025)).held is not None


def test_fold_guard_option_builds_the_guard_and_is_off_by_default():
    """SimOptions.fold_guard (cells) reaches SelfContact's fold guard (engine.selfcontact.fold_guard):
    its quads of particles in the walked list, the first radius entry FOLD_FLAT r, then each gap."""
    from engine.integrator import Integrator
    from engine.selfcontact import FOLD_FLAT
    model = build_model(load_pattern(stub_pattern()))
    off = Integrator(model, None, SimOptions()).self_contact
    assert len(off.zone_pq) == 0
    sc = Integrator(model, None, SimOptions(fold_guard=0.1)).self_contact
    b = float(model.rest[model.rest > 0].min())
    assert sc.zone_pq.shape[1] == 4 and len(sc.zone_pq) > 0
    assert sc.zone_r[0] == pytest.approx(FOLD_FLAT * sc.r) and np.allclose(sc.zone_r[1:], 0.1 * b)
