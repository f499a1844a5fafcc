"""The drape's dynamic relaxation (engine.relax): the chunk kinetic energy, when it resets, and that
a reset ends a swing; the staging loop hands the calm back to the real dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import kernels
from engine.model import build_model
from engine.options import SimOptions
from engine.pattern import load_pattern
from engine.relax import RELAX_DROP, ChunkRelaxation, chunk_kinetic_energy
from engine.step import grid_group, grid_only, run_steps


def test_chunk_kinetic_energy_is_that_of_the_mean_velocity():
    x0 = np.zeros((3, 3))
    x1 = np.array([[0.003, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -0.006]])
    m = np.array([2e-3, 5e-3, 1e-3])
    dt = 0.003
    expected = 0.5 * (2e-3 * 1.0 ** 2 + 1e-3 * 2.0 ** 2)  # mean speeds 1 and 2 m/s
    assert chunk_kinetic_energy(x1, x0, dt, m) == pytest.approx(expected, rel=1e-12)


def test_reset_only_once_the_energy_is_a_drop_below_its_peak():
    """A jitter smaller than RELAX_DROP is no peak; a fall below (1 - RELAX_DROP) x peak is one, and
    the peak starts afresh after it."""
    m = np.ones(1)
    relax = ChunkRelaxation(m)
    dt = 1.0
    x = np.zeros((1, 3))
    t = 0.0
    assert not relax.after_chunk(x, t)  # the first chunk only remembers

    def chunk(speed: float) -> bool:
        nonlocal t
        t += dt
        x[0, 0] += speed * dt
        return relax.after_chunk(x, t)

    # energies 0.5 v^2: rising, a jitter 2 % below the peak, then 10 % below it
    assert not chunk(1.0) and not chunk(2.0)
    assert not chunk(2.0 * math.sqrt(1 - 0.4 * RELAX_DROP))
    assert chunk(2.0 * math.sqrt(1 - 2 * RELAX_DROP)) and relax.resets == 1 and relax.peak == 0.0
    assert not chunk(0.5)  # after a reset: a new peak
    relax.restart()
    assert not chunk(0.01)  # after a restart the first chunk only remembers again


def _oscillator_relaxed(relax_on: bool, damping: float, chunks: int, n: int = 16):
    """One x-link between a pinned node and a free one (omega = 100 rad/s), started at rest 1 mm out,
    run through the engine's step loop in chunks of n steps; with relaxation, the velocities are
    zeroed (and the next step starts from rest) when ChunkRelaxation says so. Returns |x| per chunk."""
    H, W, b, k, m, a = 1, 2, 0.01, 10.0, 1e-3, 1e-3
    w = math.sqrt(k / m)
    h = 0.05 / w
    rest = np.full((H, W), b)
    z = np.zeros((H, W))
    kx = z.copy()
    kx[0, 0] = k
    x = np.zeros((H * W, 3))
    x[1, 0] = b + a
    v = np.zeros((H * W, 3))
    v[1, 0] = -h / 2 * w * w * a  # leapfrog's start from rest: V_1/2 = h/2 a(r_0)
    inv_mass = np.array([0.0, 1.0 / m])
    args = grid_only(x, v, grid_group(rest, kx, z, z, z, z, z, kernels.full_spans(H, W)), inv_mass, h, damping)
    bufs = args[3]
    relax = ChunkRelaxation(np.array([0.0, m]))
    relax.after_chunk(x, 0.0)
    amp = []
    for c in range(chunks):
        run_steps(n, *args, None, None, None, None)
        if relax_on and relax.after_chunk(x, (c + 1) * n * h):
            v[:] = 0.0
            bufs[6][2] = 1.0
        amp.append(abs(x[1, 0] - b))
    return np.array(amp), relax.resets


def test_a_reset_ends_a_swing_where_light_damping_would_not():
    """Started at rest 1 mm out, the swing's chunk energy peaks as it passes its equilibrium: the
    reset there leaves a small fraction of the amplitude, and a few more end it; with the same light
    damping alone it still swings at most of its amplitude after as many periods."""
    chunks = 80  # 80 x 16 steps x 0.5 ms = 0.64 s: ~10 periods
    relaxed, resets = _oscillator_relaxed(True, damping=0.5, chunks=chunks)
    plain, _ = _oscillator_relaxed(False, damping=0.5, chunks=chunks)
    assert resets >= 1
    assert relaxed[-10:].max() < 0.05e-3
    assert plain[-10:].max() > 0.5e-3


def test_the_calm_is_measured_with_the_real_dynamics():
    """Opted in, with a body the drape relaxes under relax_damping; the first still window hands it back to
    drape_damping (the calm that ends the run starts then); in free space there is no relaxation."""
    from engine.simulate import WARM_PATTERN, Stages
    model = build_model(load_pattern(WARM_PATTERN))
    free = (model.mass > 0).reshape(-1)
    opt = SimOptions(drape_relaxation=True, eq_span=None)  # each window judged on its own drift
    stages = Stages(model, object(), opt, free)  # any body: Stages only asks whether there is one
    s = model.state()
    s.stage = "drape"
    assert stages.relax is not None and stages.control(s).damping == opt.relax_damping
    assert stages.control(s).learn_damping == opt.drape_damping  # the multipliers learn as before
    stages.after_chunk(s, 0.0)  # the window starts
    s.t += opt.eq_window
    stages.after_chunk(s, 0.0)  # nothing moved: still
    assert stages.relax is None and stages.calm == 0.0 and stages.control(s).damping == opt.drape_damping
    assert Stages(model, None, opt, free).relax is None
    assert Stages(model, object(), SimOptions(), free).relax is None  # opt-in
