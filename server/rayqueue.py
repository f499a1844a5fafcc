"""`seamsim serve --queue ray`: the service's jobs run as Ray tasks on a cluster.

RayQueue is the embedded queue (SQLite stays the record of every job; the same dispatcher, slots,
cancel, pause and restart rules) with one difference: a claimed job runs as a Ray task (one CPU)
instead of in this process. A thread of this process stands in for it (`_execute`):

- the task runs server.runner.run_job on its node, in a scratch data folder, with a LiveJob whose
  progress (numbers at 10 Hz, positions at the viewer's 30 Hz while someone watches, else 1 Hz)
  goes to one hub actor of the service (`_Hub`, no CPU), and whose stop / pause switches come
  from it (polled every 0.2 s);
- the thread exchanges with the hub at 30 Hz: it hands over this side's stop reason (cancel,
  shutdown), pause and whether a viewer watches, and copies the numbers and frames into the job's
  local LiveJob, so the API, the page and the live view work as with local jobs (the view builds
  the job's Model here once the remote one is built: the same code makes the same model);
- the task returns the result files (GLB, OBJ, PLY, metrics, final positions) and the thread
  writes them into the job's folder, each to a temporary name and renamed, then records the
  outcome in SQLite. A stop that the task does not honour within STOP_GRACE_S is forced with
  ray.cancel. A task whose worker dies is retried by Ray (max_retries); its files are written once,
  by this thread, from the one result it gets.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np

from .live import Frame, LiveJob
from .queue import EmbeddedQueue, Slots
from .runner import Outcome, body_spec, display_model, job_dir, run_job, wall_cap
from .settings import Settings
from .store import JobRecord

log = logging.getLogger("seamsim.server")

CLUSTER_MISSING = "--queue ray needs Ray, which is not installed: pip install 'seamsim[cluster]'"
EXCHANGE_HZ = 30.0  # the viewer's rate
POLL_S = 0.2  # how often a remote job reads its switches
STOP_GRACE_S = 10.0  # a stop not honoured by then is forced (ray.cancel)
MAX_RETRIES = 2
HUB_NAME = "seamsim-hub"


def import_ray():
    try:
        import ray
    except ImportError:
        raise RuntimeError(CLUSTER_MISSING) from None
    return ray


class _Hub:
    """The service's one actor: per job, the remote side's latest numbers and frame, and this side's
    switches (stop reason, paused, watched). Small methods, called often."""

    def __init__(self) -> None:
        self.numbers: dict[str, dict] = {}
        self.frames: dict[str, tuple[int, Any]] = {}
        self.control: dict[str, dict] = {}

    def publish(self, job_id: str, numbers: dict, x: Any = None) -> dict:
        self.numbers[job_id] = numbers
        if x is not None:
            seq = self.frames.get(job_id, (0, None))[0] + 1
            self.frames[job_id] = (seq, x)
        return self.control.get(job_id, {})

    def switches(self, job_id: str) -> dict:
        return self.control.get(job_id, {})

    def exchange(self, job_id: str, control: dict, have_seq: int) -> tuple[Optional[dict], Optional[tuple]]:
        self.control[job_id] = control
        fr = self.frames.get(job_id)
        return self.numbers.get(job_id), (fr if fr is not None and fr[0] > have_seq else None)

    def forget(self, job_id: str) -> None:
        for d in (self.numbers, self.frames, self.control):
            d.pop(job_id, None)


class RemoteLive(LiveJob):
    """The LiveJob of a job running in a Ray worker: it publishes to the hub and takes its switches
    from there."""

    def __init__(self, job_id: str, name: str, wall_cap_s: float, hub, max_pause_s: Optional[float] = None):
        super().__init__(job_id, name, wall_cap_s, max_pause_s=max_pause_s)
        self.hub = hub
        self._polled = 0.0
        self._published = -1e9
        self._sent_x = -1e9
        self.final_x = self.final_xe = None

    def _apply(self, ctl: dict) -> None:
        if ctl.get("stop"):
            self.request_stop(ctl["stop"])
        elif ctl.get("paused"):
            self.pause()
        else:
            self.resume()
        if ctl.get("watched"):
            self.watch(1.0)

    def _poll(self, force: bool = False) -> None:
        now = time.perf_counter()
        if force or now - self._polled >= POLL_S:
            self._polled = now
            import ray
            self._apply(ray.get(self.hub.switches.remote(self.job_id)))

    def should_stop(self) -> bool:
        self._poll()
        return super().should_stop()

    def on_prepared(self, model, body) -> None:
        super().on_prepared(model, body)
        self._publish(force=True)

    def on_progress(self, p) -> None:
        super().on_progress(p)
        self._publish()

    def _publish(self, force: bool = False) -> None:
        now = time.perf_counter()
        watched = now < self.watched_until
        if not force and now - self._published < (1 / EXCHANGE_HZ if watched else 0.1):
            return
        self._published = now
        x = None
        if self.frame is not None and (watched or now - self._sent_x >= 1.0):
            x, self._sent_x = self.frame.x, now
        self.hub.publish.remote(self.job_id, self.numbers() | {"max_speed": self.max_speed}, x)

    def _wait_while_paused(self) -> None:
        """Paused from the service: wait, reading the switches, until resumed or stopped."""
        t0 = time.perf_counter()
        while self.paused and not self._stop.is_set():
            time.sleep(POLL_S)
            self._poll(force=True)
            if self.max_pause_s and time.perf_counter() - t0 > self.max_pause_s:
                self.request_stop("pause_timeout")

    def finish(self, state: str, *, error=None, metrics=None, x=None, xe=None) -> None:
        self.final_x, self.final_xe = x, xe
        super().finish(state, error=error, metrics=metrics, x=x, xe=xe)


def _remote_job(rec_fields: dict, caps: dict, hub, body_mesh: Optional[bytes]) -> dict:
    """One service job in a Ray worker: run_job in a scratch data folder; the files come back."""
    scratch = Path(tempfile.mkdtemp(prefix="seamsim-remote-"))
    try:
        settings = Settings(data_dir=scratch, **caps)
        rec = JobRecord(**rec_fields)
        if body_mesh is not None and rec.body_mesh:
            mesh = scratch / rec.body_mesh
            mesh.parent.mkdir(parents=True, exist_ok=True)
            mesh.write_bytes(body_mesh)
        live = RemoteLive(rec.id, rec.name, wall_cap(rec, settings), hub, max_pause_s=caps.get("max_pause_s"))
        out = run_job(rec, live, settings)
        d = job_dir(settings, rec.id)
        files = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file() and not p.name.startswith("body")}
        return {"state": out.state, "error": out.error, "metrics": out.metrics, "results": out.results,
                "files": files, "x": live.final_x, "xe": live.final_xe, "numbers": live.numbers()}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


class RayQueue(EmbeddedQueue):
    """The embedded queue whose jobs run as Ray tasks (see the module docstring)."""

    def __init__(self, settings: Settings, address: Optional[str] = None, concurrency: Optional[int] = None):
        """concurrency: jobs run at once (default: the cluster's CPUs, counted at open())."""
        super().__init__(settings)
        self.address = address
        self._fixed_concurrency = concurrency
        self._ray = None
        self._hub = None
        self._task = None
        self._connected_here = False

    def open(self) -> None:
        ray = import_ray()  # before the data folder is locked: a missing extra leaves nothing behind
        super().open()
        if self._ray is not None:
            return
        if not ray.is_initialized():
            kw: dict[str, Any] = {"runtime_env": {"env_vars": {"NUMBA_NUM_THREADS": "1"}}, "log_to_driver": False}
            if self.address in (None, "local"):
                kw.update(include_dashboard=False, _node_ip_address="127.0.0.1")
            ray.init(address=None if self.address in (None, "local") else self.address, **kw)
            self._connected_here = True
        self._ray = ray
        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = self._fixed_concurrency or max(1, cpus)
        self.settings.concurrency = n
        self._slots = Slots(n)
        self._hub = ray.remote(num_cpus=0)(_Hub).remote()
        self._task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_remote_job)

    def stop(self, timeout: float = 30.0) -> None:
        super().stop(timeout)
        if self._ray is not None:
            try:
                self._ray.kill(self._hub)
            except Exception:  # the cluster is gone already
                pass
            if self._connected_here:
                self._ray.shutdown()
            self._ray = None

    def stats(self) -> dict:
        out = super().stats()
        out["backend"] = "ray"
        try:
            out["cluster_cpus"] = int(self._ray.cluster_resources().get("CPU", 0)) if self._ray else None
        except Exception:
            out["cluster_cpus"] = None
        return out

    # ---------------------------------------------------------------- one job
    def _execute(self, rec: JobRecord, live: LiveJob) -> Outcome:
        """Run the job as a Ray task and relay it into `live` until it ends."""
        s = self.settings
        caps = {"wall_cap_s": s.wall_cap_s, "max_particles": s.max_particles, "sew_time_max": s.sew_time_max,
                "drape_time_max": s.drape_time_max, "max_pause_s": s.max_pause_s}
        mesh = (s.data_dir / rec.body_mesh).read_bytes() if rec.body_mesh else None
        fields = {k: getattr(rec, k) for k in JobRecord.__dataclass_fields__}
        ref = self._task.remote(fields, caps, self._hub, mesh)
        live.body_spec = body_spec(rec, s)
        try:
            res = self._relay(rec, live, ref)
        finally:
            self._hub.forget.remote(rec.id)
        if res is None:
            return Outcome("requeue") if live.stop_reason == "shutdown" else Outcome(
                "cancelled", error=f"cancelled at t = {live.t:.3f} s simulated ({live.stage} stage)")
        return self._store_result(rec, live, res)

    def _relay(self, rec: JobRecord, live: LiveJob, ref) -> Optional[dict]:
        """Exchange with the hub until the task ends; None if it had to be cancelled by force."""
        ray = self._ray
        seq, stop_asked = 0, None
        while True:
            done, _ = ray.wait([ref], timeout=1 / EXCHANGE_HZ)
            if done:
                try:
                    return ray.get(ref)
                except ray.exceptions.TaskCancelledError:
                    return None
                except ray.exceptions.RayError as e:
                    return {"state": "failed", "error": f"the Ray task failed: {type(e).__name__}: "
                                                         f"{str(e).splitlines()[0][:300]}", "files": {}}
            control = {"stop": live.stop_reason if live._stop.is_set() else None, "paused": live.paused,
                       "watched": time.perf_counter() < live.watched_until}
            try:
                numbers, frame = ray.get(self._hub.exchange.remote(rec.id, control, seq), timeout=5)
            except ray.exceptions.GetTimeoutError:
                continue
            if control["stop"] and stop_asked is None:
                stop_asked = time.monotonic()
            if stop_asked is not None and time.monotonic() - stop_asked > STOP_GRACE_S:
                log.warning("job %s: the remote task did not stop within %.0f s: cancelling it", rec.id, STOP_GRACE_S)
                ray.cancel(ref, force=True)
                return None
            if numbers:
                self._mirror(rec, live, numbers, frame)

    def _mirror(self, rec: JobRecord, live: LiveJob, n: dict, frame: Optional[tuple]) -> None:
        """The remote numbers and frame into this side's LiveJob (what the API and the view read)."""
        if live.model is None and n.get("stage") not in (None, "prepare"):
            try:
                from engine import load_body
                live.on_prepared(display_model(rec, self.settings), load_body(live.body_spec))
            except Exception as e:  # the view is a bonus: the job runs on without it
                log.warning("job %s: no live view (%s)", rec.id, e)
                live.model = False
        if live.t_sim0 is None and n.get("stage") in ("sew", "drape"):
            live.t_sim0 = time.perf_counter()
        live.stage, live.t, live.steps = n["stage"], n["sim_time"], n["steps"]
        live.steps_per_s, live.seam_gap_mm, live.progress = n["steps_per_s"], n["seam_gap_mm"], n["progress"]
        live.max_speed = n.get("max_speed", 0.0)
        if frame is not None:
            seq = live.frame.seq + 1 if live.frame else 1
            live.frame = Frame(seq=seq, x=np.asarray(frame[1], np.float64), xe=None, t=live.t)
        live._poke()
        if live.paused and n.get("paused"):
            live._wait_while_paused()  # gives the slot back while the remote job waits too

    def _store_result(self, rec: JobRecord, live: LiveJob, res: dict) -> Outcome:
        """Write the files the task returned into the job's folder (atomically), then finish `live`."""
        d = job_dir(self.settings, rec.id)
        d.mkdir(parents=True, exist_ok=True)
        for name, data in (res.get("files") or {}).items():
            tmp = d / f".{name}.part"
            tmp.write_bytes(data)
            os.replace(tmp, d / name)
        results = {k: str((d / Path(v).name).relative_to(self.settings.data_dir))
                   for k, v in (res.get("results") or {}).items()}
        if res["state"] == "done":
            live.finish("done", metrics=res["metrics"], x=res.get("x"), xe=res.get("xe"))
        return Outcome(res["state"], error=res.get("error"), metrics=res.get("metrics"),
                       results=results or None)
