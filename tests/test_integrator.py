"""engine.integrator's seam arrays: the pull's strain cap per bonding pair (pull_width)."""

from __future__ import annotations

import pytest

from engine.integrator import pull_width, seam_arrays
from engine.model import build_model
from engine.options import SimOptions
from engine.pattern import load_pattern


def test_pull_width_is_the_share_of_the_seam_and_at_least_of_one_cell():
    assert pull_width(0.01, 31, 0.01) == 0.01  # an equal seam: R_s = b
    assert pull_width(0.006, 11, 0.01) == 0.006  # a gathered seam 6 cm long: l_s = 6 cm >= b
    assert pull_width(0.0075, 2, 0.01) == 0.01  # GarmentCode's 7.5 mm armpit seam: one cell
    assert pull_width(0.00075, 2, 0.01) == 0.01  # the 0.75 mm stub beside a side dart
    assert pull_width(0.004, 3, 0.01) == pytest.approx(0.005)  # 8 mm in 2 spacings: half a cell each


def _stub_seams() -> dict:
    """Two panels side by side: a 10 cm seam and, above it, a 0.5 cm stub on the same line (2 cm cells)."""
    a = {"name": "a", "outline": [[0, 0], [12, 0], [12, 10], [12, 10.5], [0, 10.5]]}
    b = {"name": "b", "outline": [[0, 0], [12, 0], [12, 10.5], [0, 10.5], [0, 10]],
         "placement": {"translation": [16.0, 0.0, 0.0]}}
    return {"units": "cm", "cell_size": 2.0, "fabric": "cotton", "pieces": [a, b],
            "seams": [{"name": "long", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "b", "from": 0, "to": 4, "dir": "-"}},
                      {"name": "stub", "a": {"piece": "a", "from": 2, "to": 3, "dir": "+"},
                       "b": {"piece": "b", "from": 4, "to": 3, "dir": "-"}}]}


def test_a_seam_shorter_than_a_cell_pulls_with_a_cells_strain_cap():
    """cap_max = seam_strain_cap x E_min x width: R_s for the long seam, the whole cell (not its
    0.5 cm) for the stub, so that its pairs close into the linear range that welds them."""
    model = build_model(load_pattern(_stub_seams()))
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
