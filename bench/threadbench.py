"""Thread or process for the frame work? `python -m bench.threadbench [--body none] [--cycles 3]`

Runs the T-shirt in a simulation thread (no end: equilibrium disabled) and alternates 4-s windows:
nothing else running; the live view's per-frame work (embedded points, vertex positions, tension
colours, GLB encoding) at 30 Hz in a second thread of the same process; the same work in a separate
process. If the GIL mattered, the thread would cost the simulation more than the process. Prints
steps/s and the simulation thread's CPU use (cores) per mode.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import threading
import time
from pathlib import Path

import numpy as np

PAT = Path(__file__).resolve().parent.parent / "patterns" / "tshirt.json"
_state = {"x": None, "steps": 0, "cpu": 0.0}


def _progress(p) -> None:
    _state["x"] = np.array(p.x, copy=True)
    _state["steps"] = p.steps
    _state["cpu"] = time.thread_time()


def _work(m, topo, w, xe, x) -> bytes:
    from engine.kernels import embedded_positions
    from engine.tension import tension_colors
    embedded_positions(x, m.emb.idx, m.emb.w, xe)
    V = topo.positions(x, xe)
    cp, ce = tension_colors(m, x, xe)
    return w.encode(V, topo.values(cp, ce))


def _setup(model=None):
    from engine.export import mesh_topology
    from engine.model import build_model
    from engine.pattern import load_pattern

    from server.glb import GlbWriter
    m = model if model is not None else build_model(load_pattern(PAT))
    topo = mesh_topology(m)
    return m, topo, GlbWriter(topo.faces), np.zeros((len(m.pts.uv), 3))


def _in_thread(stop, hz, model) -> None:
    m, topo, w, xe = _setup(model)
    while not stop.is_set():
        if _state["x"] is not None:
            _work(m, topo, w, xe, _state["x"])
        time.sleep(1 / hz)


def _in_process(stop, hz) -> None:
    m, topo, w, xe = _setup()
    x = np.ascontiguousarray(m.x0.reshape(-1, 3), dtype=np.float64)
    while not stop.is_set():
        _work(m, topo, w, xe, x + 1e-4 * np.random.rand(*x.shape))
        time.sleep(1 / hz)


def main(argv=None) -> int:
    from engine.assemble import AssembleOptions, prepare
    from engine.simulate import SimOptions, simulate, warm_up
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--body", default="none")
    ap.add_argument("--cycles", type=int, default=3)
    ap.add_argument("--hz", type=float, default=30.0)
    args = ap.parse_args(argv)
    warm_up()
    model, body = prepare(PAT, AssembleOptions(body=args.body))
    sim_stop = threading.Event()
    sim = threading.Thread(target=lambda: simulate(model, body, SimOptions(sew_time_max=1e3, drape_time_max=1e3,
                                                                           drape_time_min=1e3),  # no early end
                                                   progress=_progress, should_stop=sim_stop.is_set), daemon=True)
    sim.start()
    time.sleep(3)
    modes = ("alone", "thread", "process")
    res: dict[str, list[tuple[float, float]]] = {m: [] for m in modes}
    ctx = mp.get_context("spawn")
    for cyc in range(args.cycles):
        for mode in modes:
            stop = ctx.Event() if mode == "process" else threading.Event()
            helper = None
            if mode == "thread":
                helper = threading.Thread(target=_in_thread, args=(stop, args.hz, model))
                helper.start()
            elif mode == "process":
                helper = ctx.Process(target=_in_process, args=(stop, args.hz))
                helper.start()
                time.sleep(3.0)  # imports and model build, not measured
            time.sleep(0.5)
            s0, c0, t0 = _state["steps"], _state["cpu"], time.perf_counter()
            time.sleep(4)
            s1, c1, t1 = _state["steps"], _state["cpu"], time.perf_counter()
            stop.set()
            if helper is not None:
                helper.join()
            rate, cpu = (s1 - s0) / (t1 - t0), (c1 - c0) / (t1 - t0)
            res[mode].append((rate, cpu))
            print(f"cycle {cyc} {mode:8s} {rate:8.0f} steps/s, simulation thread {cpu:.2f} cores", flush=True)
    sim_stop.set()
    for mode, v in res.items():
        print(f"{mode:8s} mean {sum(a for a, _ in v) / len(v):8.0f} steps/s, "
              f"{sum(b for _, b in v) / len(v):.2f} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
