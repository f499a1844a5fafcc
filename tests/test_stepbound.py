"""engine/stepbound.py: K u is the linearised force of the engine's kernels, and Lanczos finds the
largest eigenvalue of M^-1 K (checked against a dense solve), about half the Gershgorin row sum."""

from __future__ import annotations

import numpy as np
import pytest

from engine import kernels
from engine.integrator import NONLINEAR_MARGIN, inertia, seam_arrays, stiffness_bound
from engine.model import build_model
from engine.options import SimOptions
from engine.pattern import load_pattern
from engine.stepbound import Stiffness, max_eigenvalue


def _panels(cell_cm: float = 2.0) -> dict:
    """Two panels, a's right edge sewn to b's left edge (as in bench.stability.two_panels)."""
    def rect(name, tx):
        return {"name": name, "outline": [[0, 0], [12, 0], [12, 10], [0, 10]],
                "placement": {"translation": [tx, 0.0, 0.0]}}
    return {"units": "cm", "cell_size": cell_cm, "fabric": "cotton", "pieces": [rect("a", 0.0), rect("b", 16.0)],
            "seams": [{"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}]}


@pytest.fixture(scope="module")
def model():
    return build_model(load_pattern(_panels()))


def _grid_force(model, x):
    f = np.zeros((model.H, model.W, 3))
    kernels.grid_forces(x.reshape(model.H, model.W, 3), np.zeros_like(f), model.rest, model.kx, model.ky,
                        model.kd1, model.kd2, model.kbx, model.kby, model.area, 0.0, f, np.zeros(model.H))
    return f.reshape(-1, 3)


def test_stiffness_is_the_kernels_linearised_force(model):
    """Without seams, K u = -(F(x0 + eps u) - F(x0)) / eps for the grid kernel's links and bending
    (a jittered start, so that directions and bending both matter)."""
    sa = seam_arrays(model, SimOptions())
    none = type(sa)(**{k: (v[:0] if isinstance(v, np.ndarray) else v) for k, v in vars(sa).items()})
    rng = np.random.default_rng(1)
    live = (model.mass > 0).reshape(-1, 1)
    x = model.x0.reshape(-1, 3) + 2e-4 * rng.standard_normal((model.H * model.W, 3)) * live
    u = rng.standard_normal(x.shape) * live
    eps = 1e-7
    fd = -(_grid_force(model, x + eps * u) - _grid_force(model, x - eps * u)) / (2 * eps)
    Ku = Stiffness(model, x, none).apply(u)
    # the tension term (T/l)(I - d d^T) is left out on purpose: at 0.2 mm jitter on 2 cm cells (strains
    # ~1 %) it is a few per cent of the link stiffness (12 % at 2 mm)
    assert np.linalg.norm(Ku - fd) < 0.05 * np.linalg.norm(fd)
    flat = Stiffness(model, model.x0, none).apply(u)  # at rest there is no tension: exact
    x0 = model.x0.reshape(-1, 3)
    fd0 = -(_grid_force(model, x0 + eps * u) - _grid_force(model, x0 - eps * u)) / (2 * eps)
    assert np.allclose(flat, fd0, rtol=0, atol=1e-6 * np.abs(fd0).max())


def test_lanczos_finds_the_largest_eigenvalue(model):
    opt = SimOptions(step_bound="gershgorin")
    sa = seam_arrays(model, opt)
    inv_mass, _, h_gershgorin = inertia(model, sa, opt)
    K = Stiffness(model, model.x0, sa)
    n = model.H * model.W
    s = np.sqrt(inv_mass)[:, None]
    A = np.zeros((3 * n, 3 * n))
    for c in range(3 * n):
        e = np.zeros(3 * n)
        e[c] = 1.0
        A[:, c] = (s * K.apply(s * e.reshape(n, 3))).reshape(-1)
    assert np.abs(A - A.T).max() <= 1e-12 * np.abs(A).max()  # K is symmetric
    dense = np.linalg.eigvalsh(A)[-1]
    lam = max_eigenvalue(K, inv_mass)
    assert dense * (1 - 1e-9) <= lam <= 1.02 * dense  # Ritz value + residual bound, rounded up
    # the Gershgorin step's lambda (the mass scaling's quantile) is about twice the real one
    lam_g = (opt.safety * 2 / h_gershgorin) ** 2
    assert 1.4 < lam_g / dense < 2.2
    h = inertia(model, sa, SimOptions())[2]
    assert h == pytest.approx(0.9 * NONLINEAR_MARGIN * 2 / np.sqrt(lam), rel=1e-12)
    assert (stiffness_bound(model, sa) >= 0).all()


def test_lanczos_of_nothing_free_is_zero(model):
    sa = seam_arrays(model, SimOptions())
    assert max_eigenvalue(Stiffness(model, model.x0, sa), np.zeros(model.H * model.W)) == 0.0
