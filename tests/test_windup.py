"""engine.windup: a welded pair whose gap does not answer its multiplier stops learning."""

import numpy as np

from engine.windup import WindupWatch


def _watch(n: int = 3) -> tuple[WindupWatch, np.ndarray]:
    cap = np.full(n, 4.0)
    return WindupWatch(cap, band=0.5e-3, reopen=1e-3, span=0.1, response=0.1), cap


def _run(watch, gaps, lams, welded, dt=0.02):
    for i, (g, l) in enumerate(zip(gaps, lams)):
        watch.update(i * dt, np.asarray(g, float), np.asarray(l, float), welded)


def test_a_pair_held_open_while_its_multiplier_grows_is_frozen_one_that_closes_is_not():
    """Pair 0 sits at 0.9 mm while its multiplier grows (a junction: windup): after 0.1 s its cap
    turns negative (kernels._learn_pair then leaves it alone). Pair 1 closes 10 % per window as
    it learns: left learning. Pair 2 inside the 0.5 mm band: not watched."""
    watch, cap = _watch()
    welded = np.ones(3, np.uint8)
    gaps = [[0.9e-3, 0.9e-3 * 0.9 ** i, 0.3e-3] for i in range(7)]
    lams = [[[0.1 * i, 0, 0], [0.1 * i, 0, 0], [0, 0, 0]] for i in range(7)]
    _run(watch, gaps, lams, welded)
    assert cap[0] == -4.0 and cap[1] == 4.0 and cap[2] == 4.0
    assert watch.frozen.tolist() == [True, False, False]


def test_a_pair_not_yet_past_the_span_or_not_learning_stays_free():
    """The same stuck gap for only 0.08 s, or 0.12 s with its multiplier unchanged (not learning,
    e.g. pulled above its cap while open): nothing frozen."""
    watch, cap = _watch(1)
    _run(watch, [[0.9e-3]] * 5, [[[0.1 * i, 0, 0]] for i in range(5)], np.ones(1, np.uint8))
    assert cap[0] == 4.0
    watch, cap = _watch(1)
    _run(watch, [[0.9e-3]] * 7, [[[0.5, 0, 0]]] * 7, np.ones(1, np.uint8))
    assert cap[0] == 4.0
    watch, cap = _watch(1)  # open (not welded) pairs are sewing's business
    _run(watch, [[0.9e-3]] * 7, [[[0.1 * i, 0, 0]] for i in range(7)], np.zeros(1, np.uint8))
    assert cap[0] == 4.0


def test_a_frozen_pair_learns_again_once_its_gap_grows_past_weld_tol_and_its_frozen_gap():
    """Frozen at 0.9 mm: at 0.98 mm (below 1.1 x 0.9 and weld_tol) it stays frozen; at 1.05 mm (a
    new load) its full cap is back. Frozen at 0.6 mm, 0.8 mm is still within weld_tol: frozen."""
    from engine.windup import WINDUP_REOPEN
    assert WINDUP_REOPEN == 1.1
    watch, cap = _watch(1)
    welded = np.ones(1, np.uint8)
    _run(watch, [[0.9e-3]] * 7, [[[0.1 * i, 0, 0]] for i in range(7)], welded)
    assert cap[0] == -4.0
    watch.update(0.2, np.array([0.98e-3]), np.array([[0.6, 0, 0]]), welded)
    assert cap[0] == -4.0
    watch.update(0.22, np.array([1.05e-3]), np.array([[0.6, 0, 0]]), welded)
    assert cap[0] == 4.0 and not watch.frozen[0]
    watch, cap = _watch(1)
    _run(watch, [[0.6e-3]] * 7, [[[0.1 * i, 0, 0]] for i in range(7)], welded)
    watch.update(0.2, np.array([0.8e-3]), np.array([[0.6, 0, 0]]), welded)
    assert cap[0] == -4.0
