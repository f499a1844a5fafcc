"""`seamsim batch --ray`: the same jobs as Ray tasks (one CPU each) on a Ray cluster.

- Connect: `ray.init(address=...)` (host:port, ray://..., auto = the cluster `ray start` made on
  this machine, local = a private one here). Every worker process gets NUMBA_NUM_THREADS=1
  (runtime_env) and loads the numba kernels once (Ray reuses its worker processes between tasks).
- Inputs travel with the task: the pattern's bytes (read when the task is submitted: at most
  a few per CPU are in flight, so a 100,000-job batch does not sit in memory) and each custom body
  mesh once (ray.put). Nodes need seamsim installed, the same build as the driver (a worker with
  another build refuses the job, naming both).
- Results: when the output folder is shared (the driver leaves a marker file in it and a task
  that can read it is on the same disk) the worker writes `<id>.glb` / `<id>.json` itself; else
  it returns the bytes and the driver writes them. Either way each file is written to a
  temporary name and renamed, so a task retried after its node died (max_retries) rewrites the
  same bytes under the same name: no half-written result, no duplicate.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import tempfile
from pathlib import Path
from typing import Any, Callable, Optional

from .jobs import BatchError, Job, spec_of
from .report import BatchProgress
from .worker import execute, failed_record, warm_worker, write_result

CLUSTER_MISSING = ("--ray needs Ray, which is not installed: pip install 'seamsim[cluster]' "
                   "(or pip install 'ray[default]>=2.9')")
MAX_RETRIES = 3  # a task whose worker or node dies runs again, up to this many times
WORKER_ENV = {"NUMBA_NUM_THREADS": "1"}


def import_ray():
    """The ray module, or BatchError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise BatchError(CLUSTER_MISSING) from None
    return ray


def connect(address: str) -> bool:
    """ray.init for the batch (True: this call connected, so the batch disconnects at its end)."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"runtime_env": {"env_vars": dict(WORKER_ENV)}, "log_to_driver": False}
    if address == "local":  # a private cluster on this machine: on loopback, no dashboard
        kw.update(include_dashboard=False, _node_ip_address="127.0.0.1")
    try:
        ray.init(address=None if address == "local" else address, **kw)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise BatchError(f"--ray {address}: cannot connect to a Ray cluster ({e}). Start one with `ray start "
                         "--head` (and `ray start --address=HEAD:6379` on each node), or use --ray local") from None
    return True


def _ray_job(spec: dict[str, Any], marker: str, token: str, pattern_bytes: bytes, body: Optional[tuple[str, bytes]]
             ) -> dict[str, Any]:
    """One job in a Ray worker process (seamsim.batch.worker.execute: never raises)."""
    warm_worker()  # once per worker process (Ray reuses them), outside the job's wall time
    shared = None
    try:
        if Path(marker).read_text() == token:
            shared = Path(marker).parent
    except OSError:
        pass
    with tempfile.TemporaryDirectory(prefix="seamsim-job-") as d:
        pattern = Path(d) / Path(spec["pattern"]).name  # the same file name: GarmentCode names come from it
        pattern.write_bytes(pattern_bytes)
        body_path = _local_body(*body) if body is not None else None
        return execute(spec, shared, pattern_path=pattern, body_path=body_path)


def _local_body(name: str, data: bytes) -> str:
    """A body mesh sent by the driver, as a file on this node (once per content)."""
    sha = hashlib.sha256(data).hexdigest()[:20]
    d = Path(tempfile.gettempdir()) / "seamsim-bodies"
    d.mkdir(exist_ok=True)
    path = d / f"{sha}{Path(name).suffix.lower()}"
    if not path.is_file():
        tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return str(path)


def run_on_ray(jobs: list[Job], out: Path, address: str, finished: Callable[[dict], None], bar: BatchProgress,
               shared: Optional[bool] = None) -> None:
    """Run the jobs as Ray tasks; finished(record) for each as it ends. shared: False makes the
    workers return their results even when they could write them (None: find out)."""
    started_here = connect(address)
    ray = import_ray()
    token = secrets.token_hex(8)
    marker = out / f".seamsim-batch-{token}"
    marker.write_text(token if shared is not False else "not shared")
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_ray_job)
    bodies: dict[str, Any] = {}
    inflight: dict[Any, Job] = {}
    pending = list(reversed(jobs))
    try:
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        while pending or inflight:
            while pending and len(inflight) < 2 * cpus + 2:
                job = pending.pop()
                try:
                    data = job.pattern.read_bytes()
                    body = None
                    if job.body not in ("default", "none"):
                        if job.body not in bodies:
                            bodies[job.body] = ray.put((Path(job.body).name, Path(job.body).read_bytes()))
                        body = bodies[job.body]
                except OSError as e:
                    finished(failed_record(job, f"cannot read its files: {e}", "unreadable"))
                    continue
                inflight[task.remote(spec_of(job), str(marker), token, data, body)] = job
            bar.running = min(len(inflight), cpus)
            bar.update()
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
            for ref in ready:
                job = inflight.pop(ref)
                try:
                    rec = ray.get(ref)
                except ray.exceptions.RayError as e:  # retries spent: the row says why
                    rec = failed_record(job, f"the Ray task failed: {type(e).__name__}: {str(e).splitlines()[0][:300]}",
                                        "worker_died")
                if "glb" in rec:  # the worker could not write to the output folder: the driver does
                    write_result(out, rec, rec.pop("glb"))
                finished(rec)
    except KeyboardInterrupt:
        for ref in inflight:
            ray.cancel(ref, force=True)
        raise
    finally:
        marker.unlink(missing_ok=True)
        if started_here:
            ray.shutdown()
