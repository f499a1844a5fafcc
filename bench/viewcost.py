"""Measure what the live view costs the simulation: `python -m bench.viewcost`.

Starts `seamsim serve` on a free loopback port with a fresh data directory, runs one long job
and alternates windows without and with a connected viewer (the protocol-level client of
server/viewclient.py, or a headless chromium with --browser), reading the job's step counter
at the start and end of every window. Alternating windows of the same job cancel the drift of
the simulation's own speed between stages. Prints the steps/s of every window and the mean ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

from server.viewclient import watch_sync

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_service(data_dir: Path, port: int, *extra: str, log: Path | None = None,
                  env: dict | None = None) -> subprocess.Popen:
    """`seamsim serve` in a subprocess (its log appended to `log`, default data_dir/../service.log)."""
    exe = Path(sys.executable).with_name("seamsim")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "seamsim"]
    data_dir = Path(data_dir)
    log = Path(log) if log else data_dir.parent / "service.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as fh:  # a file, not a pipe: a full pipe would block the service
        proc = subprocess.Popen([*cmd, "serve", "--port", str(port), "--data-dir", str(data_dir), *extra],
                                cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, text=True,
                                env={**os.environ, **(env or {})})
    proc.log_path = log
    base = f"http://127.0.0.1:{port}"
    for _ in range(600):
        if proc.poll() is not None:
            raise RuntimeError(f"service exited: {log.read_text()[-3000:]}")
        try:
            if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError("service did not start")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (Linux /proc), seconds; 0 where /proc is missing."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def thread_cpu(pid: int) -> dict[int, float]:
    """CPU seconds of every thread of a process, by thread id (Linux /proc)."""
    out = {}
    tck = os.sysconf("SC_CLK_TCK")
    for d in Path(f"/proc/{pid}/task").glob("*"):
        try:
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            out[int(d.name)] = (int(f[11]) + int(f[12])) / tck
        except (OSError, IndexError, ValueError):
            pass
    return out


def steps_of(base: str, jid: str) -> tuple[int, float, dict]:
    j = httpx.get(f"{base}/api/jobs/{jid}", timeout=5).json()
    return j["steps"], time.perf_counter(), j


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pattern", default="tshirt", help="bundled pattern (default tshirt)")
    ap.add_argument("--body", default="default")
    ap.add_argument("--cell-cm", type=float)
    ap.add_argument("--window", type=float, default=6.0, help="seconds per window")
    ap.add_argument("--cycles", type=int, default=4, help="off/on window pairs")
    ap.add_argument("--browser", action="store_true", help="view with headless chromium instead of the "
                                                           "protocol-level client (the browser's own CPU counts)")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)

    data_dir = Path(tempfile.mkdtemp(prefix="seamsim-viewcost-"))
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = start_service(data_dir, port, env={"SEAMSIM_HEALTH_THREADS": "1"})
    browser = None
    opts = {"body": args.body, "sew_time_max": 30, "drape_time_max": 120, "name": "viewcost"}
    if args.cell_cm:
        opts["cell_cm"] = args.cell_cm
    job = {"id": None}

    def ensure_job() -> str:
        """The id of a running job (a new one when the last has ended, e.g. at equilibrium)."""
        jid = job["id"]
        if jid is not None and steps_of(base, jid)[2]["state"] == "running":
            return jid
        r = httpx.post(base + "/api/jobs", json={"pattern_name": args.pattern, "options": opts}, timeout=60)
        r.raise_for_status()
        jid = job["id"] = r.json()["id"]
        while True:
            n, _, j = steps_of(base, jid)
            if j["state"] not in ("running", "queued"):
                raise RuntimeError(f"job ended early: {j['state']} {j['error']}")
            if n > 0:
                break
            time.sleep(0.2)
        if job.get("view") is not None:
            job["view"](jid, 2.0)  # the viewer of a new job builds its display model once: not measured
        return jid

    try:
        if args.browser:
            from playwright.sync_api import sync_playwright
            pw = sync_playwright().start()
            browser = pw.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=BROWSER_ARGS)

            class Session:  # playwright's sync API stays in this thread; the browser renders on its own
                def __init__(self, jid: str, seconds: float):
                    self.jid = jid

                def start(self):
                    self.page = browser.new_page(viewport={"width": 1000, "height": 700})
                    self.page.goto(f"{base}/view/{self.jid}/")

                def join(self):
                    self.page.close()
        else:
            class Session:
                def __init__(self, jid: str, seconds: float):
                    self.t = threading.Thread(target=watch_sync, args=(f"ws://127.0.0.1:{port}/view/{jid}", seconds))

                def start(self):
                    self.t.start()

                def join(self):
                    self.t.join()

        def view(jid: str, seconds: float) -> None:
            s = Session(jid, seconds)
            s.start()
            time.sleep(seconds)
            s.join()
        job["view"] = view
        ensure_job()
        rows = []
        c = 0
        while c < args.cycles:
            pair = []
            for mode in ("off", "on"):
                jid = ensure_job()
                th = None
                if mode == "on":
                    th = Session(jid, args.window + 1.0)
                    th.start()
                    time.sleep(1.0)  # connected and streaming
                n0, t0, _ = steps_of(base, jid)
                cc0, th0 = time.process_time(), thread_cpu(proc.pid)
                time.sleep(args.window)
                n1, t1, j = steps_of(base, jid)
                cc1, th1 = time.process_time(), thread_cpu(proc.pid)
                names = {tid: name for name, tid in httpx.get(base + "/healthz").json()["threads"].items()}
                if th is not None:
                    th.join()
                    time.sleep(0.5)
                if j["state"] != "running":
                    break  # the job ended inside the window: measure this pair again on a new job
                dt = t1 - t0
                by_name: dict[str, float] = {}
                for tid, sec in th1.items():
                    name = names.get(tid, "other threads (viser loops, numba)")
                    if name.startswith("seamsim-view-"):
                        name = "viewer pump"
                    by_name[name] = by_name.get(name, 0.0) + (sec - th0.get(tid, 0.0)) / dt
                sim_cpu = sum(v for k, v in by_name.items() if k.startswith("seamsim-worker"))
                rest_cpu = sum(by_name.values()) - sim_cpu
                pair.append({"cycle": c, "viewer": mode, "steps_per_s": (n1 - n0) / dt, "stage": j["stage"],
                             "sim_thread_cpu": sim_cpu, "steps_per_sim_cpu_s": (n1 - n0) / dt / max(sim_cpu, 1e-6),
                             "other_service_cpu": rest_cpu, "client_cpu": (cc1 - cc0) / dt,
                             "threads": {k: round(v, 4) for k, v in sorted(by_name.items()) if v > 0.0005},
                             "loadavg": os.getloadavg()[0]})
                r = pair[-1]
                print(f"cycle {c} viewer {mode:3s}: {r['steps_per_s']:8.0f} steps/s ({r['stage']}), simulation thread "
                      f"{sim_cpu:.2f} cores, rest of the service {rest_cpu:.3f} cores, client {r['client_cpu']:.3f}, "
                      f"load {r['loadavg']:.1f}", flush=True)
            if len(pair) == 2:
                rows += pair
                c += 1
        off = [r for r in rows if r["viewer"] == "off"]
        on = [r for r in rows if r["viewer"] == "on"]
        mean = lambda rs, k: sum(r[k] for r in rs) / len(rs)  # noqa: E731
        cost = 1.0 - mean(on, "steps_per_s") / mean(off, "steps_per_s")
        pair_costs = sorted(1.0 - b["steps_per_s"] / a["steps_per_s"] for a, b in zip(off, on))
        viewer_cpu = (mean(on, "other_service_cpu") - mean(off, "other_service_cpu")
                      + mean(on, "client_cpu") - mean(off, "client_cpu"))
        share = viewer_cpu / mean(off, "sim_thread_cpu")
        eff = 1.0 - mean(on, "steps_per_sim_cpu_s") / mean(off, "steps_per_sim_cpu_s")
        v = httpx.get(base + "/healthz").json()["viewers"]
        out = {"pattern": args.pattern, "body": args.body, "client": "chromium" if args.browser else "protocol",
               "cores": os.cpu_count(), "steps_per_s_off": mean(off, "steps_per_s"),
               "steps_per_s_on": mean(on, "steps_per_s"), "cost_fraction": cost,
               "cost_fraction_median_pair": pair_costs[len(pair_costs) // 2], "viewer_cpu_cores": viewer_cpu,
               "viewer_cpu_share_of_simulation": share, "steps_per_sim_cpu_second_loss": eff,
               "viewers": v, "windows": rows}
        print(f"\nsteps/s without a viewer {out['steps_per_s_off']:.0f}, with one {out['steps_per_s_on']:.0f}: "
              f"{cost * 100:+.1f} % (median of pairs {out['cost_fraction_median_pair'] * 100:+.1f} %)")
        print(f"viewer CPU (pump, viser, proxy, client) {viewer_cpu:.3f} cores = {share * 100:.1f} % of the "
              f"simulation thread's CPU; steps per simulation-CPU-second {eff * 100:+.1f} % with the viewer")
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=2))
    finally:
        if browser is not None:
            browser.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(data_dir, ignore_errors=True)
    return 0


BROWSER_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]

if __name__ == "__main__":
    sys.exit(main())
