"""engine.threads.ThreadPicker: the thread count a run's chunks use, from their measured times."""

from __future__ import annotations

import numba
import pytest

from engine import threads as th


@pytest.fixture
def clock(monkeypatch):
    """A fake clock and numba with 2 threads configured: chunk k takes cost[threads] seconds per step."""
    state = {"t": 0.0, "set": []}
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 2)
    monkeypatch.setattr(th.numba, "set_num_threads", lambda n: state["set"].append(n))
    monkeypatch.setattr(th.time, "perf_counter", lambda: state["t"])
    return state


def _run(picker, clock, cost, chunks, steps=64):
    used = []
    for _ in range(chunks):
        n = picker.use()
        used.append(n)
        clock["t"] += cost(len(used) - 1, n) * steps
        picker.done(steps)
    return used


def test_picks_the_faster_count_and_probes_the_other(clock):
    # quiet host: 2 threads twice as fast -> after the first timed chunk on 1, a probe on 2, then 2
    p = th.ThreadPicker(0, 2)
    used = _run(p, clock, lambda k, n: 1e-3 / n, 40)
    assert used[:3] == [1, 1, 2] and set(used[3:]) == {2, 1} and used.count(1) == 3  # 1 probe back in 32 chunks
    assert p.current == 2 and clock["set"] == used
    # loaded host from chunk 10 on: 2 threads 3x slower than 1 -> back to 1 at the next chunk on 2
    p = th.ThreadPicker(0, 2)
    used = _run(p, clock, lambda k, n: 1e-3 / n if k < 10 else (1e-3 if n == 1 else 3e-3), 70)
    assert used[10] == 2 and set(used[11:]) <= {1, 2} and used[11:].count(2) <= 2 and p.current == 1


def test_fixed_count_and_one_core_measure_nothing(clock):
    p = th.ThreadPicker(2, 2)
    assert _run(p, clock, lambda k, n: 1e-3, 5) == [2] * 5 and not p.adaptive and p.per_step == {}
    p = th.ThreadPicker(0, 1)
    assert _run(p, clock, lambda k, n: 1e-3, 5) == [1] * 5 and not p.adaptive
    assert th.ThreadPicker(8, 2).fixed == 2  # never more than numba has
    s = th.ThreadPicker(0, 2).summary()
    assert s["threads"] == 1 and s["threads_adaptive"] and s["thread_switches"] == 0
