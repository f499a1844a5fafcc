"""Live view: one viser server per viewed job (bound to 127.0.0.1, port chosen by the OS), reached
through the service's own port by the websocket proxy in server/app.py (/view/{job_id}).

Each JobViewer has a pump thread that takes the job's latest frame (server/live.py) at most
`viewer_hz` times a second and turns it into scene updates. Frames are dropped, never queued:
the simulation never waits for the viewer, and viser merges pending updates of the same
property, so a slow browser only gets the newest frame. The pump's own CPU time is held to
`viewer_cpu_budget` of one core by a token bucket (timed with perf_counter): positions
are cheap, tension colours (engine.tension) cost more and are refreshed less often when needed.

Scene: the mannequin (plain grey mesh, sent once), the garment twice: a GLB with per-vertex
tension colours (server/glb.py) and a single-colour mesh ("plain fabric"); the GUI toggle shows
one of them and only the visible one is updated. A finished job shows its result.glb.
"""

from __future__ import annotations

import contextlib
import hmac
import html
import http
import io
import logging
import os
import secrets
import threading
import time
from functools import lru_cache
from typing import Optional

import numpy as np

from .glb import GlbWriter
from .live import Frame, LiveJob
from .runner import body_spec, display_model
from .settings import Settings

log = logging.getLogger("seamsim.server")

FABRIC_COLOR = (222, 208, 182)  # plain fabric (unbleached cotton)
BODY_COLOR = (185, 188, 196)
COLOR_REFRESH_S = 0.5  # tension colours at least this old are recomputed when the budget allows
GUI_REFRESH_S = 0.25
SWAP_DELAY_S = 0.028  # a GLB frame is shown this long after it was sent (the browser parses it meanwhile)


PROXY_HEADER = "X-Seamsim-Proxy"
PROXY_KEY = secrets.token_urlsafe(24)  # per process: only the service's own proxy knows it


class _Shim:
    """Stands in for a module inside viser's infra: every attribute is the real one except those given."""

    def __init__(self, real, **override):
        self._real, self._override = real, override

    def __getattr__(self, name):
        if name in self._override:
            return self._override[name]
        return getattr(self._real, name)


def guard_viser() -> bool:
    """Make the viser servers of this process answer 403 to every connection but the service's own
    proxy (which sends PROXY_HEADER): the live-view ports are on loopback, and a page in a local
    browser or another local program must not reach them around the service's checks. True when
    the guard is in place (viser's infra module as expected)."""
    try:
        from viser.infra import _infra
        real = _infra.websockets
        if isinstance(real, _Shim):
            return True
        serve = real.asyncio.server.serve
    except (ImportError, AttributeError) as e:  # pragma: no cover - another viser version
        log.warning("live view: cannot guard viser's ports (%s); they stay on loopback only", e)
        return False

    def guarded_serve(handler, *a, process_request=None, **kw):
        def check(connection, request):
            if not hmac.compare_digest(request.headers.get(PROXY_HEADER, ""), PROXY_KEY):
                return connection.respond(http.HTTPStatus.FORBIDDEN, "reach the live view through the seamsim service\n")
            return process_request(connection, request) if process_request is not None else None
        return serve(handler, *a, process_request=check, **kw)

    server_mod = _Shim(real.asyncio.server, serve=guarded_serve)
    _infra.websockets = _Shim(real, asyncio=_Shim(real.asyncio, server=server_mod))
    return True


def md_text(text: str) -> str:
    """User text (job names, error messages) safe inside viser's markdown, which renders raw HTML."""
    out = html.escape(str(text), quote=True)
    for ch in "\\`*_[]#|~":
        out = out.replace(ch, "\\" + ch)
    return out.replace("\n", " ")


def colour_scale_html() -> str:
    """The strain colour scale of engine.tension as an HTML legend (units: % strain)."""
    from engine.tension import COMPRESSION_COLOR, COMPRESSION_SCALE, STRAIN_SCALE, STRETCH_STOPS
    lo, hi = -COMPRESSION_SCALE * 100, STRAIN_SCALE * 100
    span = hi - lo

    def at(v: float) -> float:
        return (v - lo) / span * 100

    stops = [f"rgb{tuple(COMPRESSION_COLOR)} 0%"]
    for f, c in STRETCH_STOPS:
        stops.append(f"rgb{tuple(c)} {at(f * hi):.1f}%")
    ticks = np.linspace(lo, hi, 7)
    labels = "".join(f"<span>{t:+.1f}</span>".replace("+0.0", "0").replace("-0.0", "0") for t in ticks)
    return (
        '<div style="font-size:0.8em;line-height:1.3">'
        f'<div style="height:14px;border-radius:3px;border:1px solid #8884;'
        f'background:linear-gradient(to right,{",".join(stops)})"></div>'
        f'<div style="display:flex;justify-content:space-between;margin-top:2px">{labels}</div>'
        '<div style="margin-top:3px;opacity:0.8">tension = largest principal strain, in % '
        f"(&minus; compression, violet at &le;{lo:.0f} %; + stretch, red at &ge;{hi:.0f} %)</div></div>")


@lru_cache(maxsize=8)
def _body_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh
    m = trimesh.load(path, force="mesh", process=False)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


def _body_arrays(spec: str, live: Optional[LiveJob]):
    if live is not None and live.body is not None:
        return np.asarray(live.body.vertices, np.float32), np.asarray(live.body.faces, np.uint32)
    if spec in ("none", ""):
        return None
    from engine.body import DEFAULT_BODY
    path = str(DEFAULT_BODY) if spec == "default" else spec
    try:
        return _body_mesh(path)
    except Exception as e:
        log.warning("viewer: cannot load body mesh %s: %s", path, e)
        return None


def _lower_priority(nice: int) -> None:
    """Raise the calling thread's nice value (Linux: per thread); the simulation thread keeps its own."""
    if nice <= 0 or not hasattr(os, "setpriority"):
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
    except OSError:
        pass


class Budget:
    """Token bucket of CPU seconds: refills at `rate` per wall second, holds at most `burst`."""

    def __init__(self, rate: float, burst: float = 0.05):
        self.rate, self.burst = rate, burst
        self.tokens = burst
        self.t = time.perf_counter()
        self.spent = 0.0

    def refill(self, need: float = 0.0) -> None:
        """Add the tokens earned since the last call; the bucket holds enough for two of the `need`
        (an operation dearer than the burst must still get its turn, just less often)."""
        now = time.perf_counter()
        self.tokens = min(max(self.burst, 2.0 * need), self.tokens + (now - self.t) * self.rate)
        self.t = now

    def spend(self, s: float) -> None:
        self.tokens -= s
        self.spent += s


class JobViewer:
    def __init__(self, job_id: str, queue, settings: Settings, manager: "ViewerManager"):
        import viser
        guard_viser()
        self.job_id = job_id
        self.queue = queue
        self.settings = settings
        self.manager = manager
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner per server: keep the log clean
            self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False, label=f"seamsim job {job_id}")
        log.info("viewer %s: viser server on 127.0.0.1:%d", job_id, self.server.get_port())
        self.port = self.server.get_port()
        self.closed = False
        self.live: Optional[LiveJob] = None
        self.rec = queue.get(job_id)
        self.budget = Budget(settings.viewer_cpu_budget)
        self.cost_pos = 0.002  # EMA of CPU seconds per position update
        self.cost_col = 0.01  # ... per tension-colour computation
        self.frames_sent = 0
        self.frames_skipped = 0
        self._model = None
        self._model_failed = False
        self._topo = None
        self._xe = None
        self._writer: Optional[GlbWriter] = None
        self._colors = None
        self._colors_t = -1e9
        self._seq = -1
        self._drawn_mode = None
        self._glb_nodes: list = [None, None]
        self._front: Optional[int] = None  # the GLB node on show
        self._pending: Optional[tuple[int, float]] = None  # (node, when filled) waiting to be shown
        self._plain_node = None
        self._body_shown = False
        self._has_body = False
        self._result_shown = False
        self._camera = None  # (position, look_at)
        self._last_gui = 0.0
        self._gui_text = None
        self._no_client_since = time.monotonic()
        self._dirty = threading.Event()
        self._build_scene()
        self.thread = threading.Thread(target=self._pump, name=f"seamsim-view-{job_id}", daemon=True)
        self.thread.start()

    # ------------------------------------------------------------------ scene and GUI
    def _build_scene(self) -> None:
        s = self.server
        s.gui.configure_theme(show_share_button=False, brand_color=(176, 96, 48), control_width="medium")
        s.scene.set_up_direction("+y")
        s.scene.add_grid("/floor", width=4.0, height=4.0, plane="xz", cell_size=0.1, section_size=0.5,
                         position=(0.0, 0.0, 0.0))
        name = self.rec.name if self.rec else self.job_id
        s.gui.add_markdown(f"### {md_text(name)}\njob `{self.job_id}`", order=0)
        self.gui_status = s.gui.add_markdown("…", order=1)
        self.gui_progress = s.gui.add_progress_bar(0.0, animated=False, order=2)
        self.gui_play = s.gui.add_button("Pause", icon=None, order=3, hint="pause / resume the simulation")
        self.gui_tension = s.gui.add_checkbox("Tension colours", initial_value=True, order=4,
                                              hint="off: plain fabric colour")
        self.gui_scale = s.gui.add_html(colour_scale_html(), order=5)
        self.gui_links = s.gui.add_markdown("", order=6, visible=False)

        @self.gui_play.on_click
        def _(_event) -> None:
            try:
                paused = self.queue.is_paused(self.job_id)
                self.queue.set_paused(self.job_id, not paused)
            except Exception as e:  # not running any more
                log.info("viewer %s: play/pause ignored: %s", self.job_id, e)
            self._last_gui = 0.0
            self._dirty.set()

        @self.gui_tension.on_update
        def _(_event) -> None:
            self.gui_scale.visible = self.gui_tension.value
            self._dirty.set()

        @s.on_client_connect
        def _(client) -> None:
            if self._camera is not None:
                client.camera.position, client.camera.look_at = self._camera
            self._dirty.set()

    def _set_camera(self, lo: np.ndarray, hi: np.ndarray) -> None:
        if self._camera is not None:
            return
        centre = (lo + hi) / 2
        size = float(max(hi - lo))
        if self._has_body:  # frame the mannequin's upper body too
            centre = np.array([0.0, max(centre[1], 0.9), 0.0])
            size = max(size, 0.9)
        dist = max(0.5, 1.6 * size)
        pos = centre + np.array([0.25 * dist, 0.2 * dist, dist])
        self._camera = (tuple(map(float, pos)), tuple(map(float, centre)))
        self.server.initial_camera.position = self._camera[0]
        self.server.initial_camera.look_at = self._camera[1]
        for c in self.server.get_clients().values():
            c.camera.position, c.camera.look_at = self._camera

    def _show_body(self, spec: str) -> None:
        if self._body_shown:
            return
        arrs = _body_arrays(spec, self.live)
        self._body_shown = True
        if arrs is None:
            return
        self._has_body = True
        V, F = arrs
        self.server.scene.add_mesh_simple("/body", V, F, color=BODY_COLOR, side="front", cast_shadow=False)

    def _update_gui(self, rec) -> None:
        lv = self.live
        running = rec.state == "running" and lv is not None and lv.state == "running"
        paused = running and lv.paused
        state = "paused" if paused else rec.state
        pct = 100.0 * (1.0 if rec.state == "done" else (lv.progress if running else rec.progress))
        lines = [f"**{state}**" + (f" · {lv.stage} stage" if running else "") + f" · {pct:.0f} %"]
        t = lv.t if running else rec.sim_time
        sps = lv.steps_per_s if running else rec.steps_per_s
        gap = lv.seam_gap_mm if running else rec.seam_gap_mm
        lines.append(f"simulated time: **{t:.3f} s**")
        lines.append(f"speed: **{sps:,.0f} steps/s**")
        lines.append(f"seam gap (max): **{gap:.2f} mm**" if gap is not None else "seam gap (max): –")
        crossings = (getattr(rec, "metrics", None) or {}).get("self_crossings")
        if crossings is not None:
            lines.append(f"self-crossings: **{crossings}**")
        if rec.state == "queued":
            pos = self.queue.queue_position(self.job_id)
            lines.append(f"waiting in the queue (position {pos + 1 if pos is not None else '?'})")
        if rec.error:
            lines.append(f"error: {md_text(rec.error)}")
        text = "  \n".join(lines)
        if text != self._gui_text:
            self._gui_text = text
            self.gui_status.content = text
            self.gui_progress.value = float(max(0.0, min(100.0, pct)))
        label = "Play" if paused else "Pause"
        if self.gui_play.label != label:
            self.gui_play.label = label
        if self.gui_play.disabled == running:
            self.gui_play.disabled = not running
        if rec.state == "done" and not self.gui_links.visible:
            base = f"/api/jobs/{self.job_id}"
            self.gui_links.content = (f"download: [GLB]({base}/result.glb) · [OBJ]({base}/result.obj) · "
                                      f"[PLY]({base}/result.ply) · [metrics]({base}/metrics.json)")
            self.gui_links.visible = True

    # ------------------------------------------------------------------ garment
    def _ensure_model(self, rec):
        if self._model is not None or self._model_failed:
            return self._model
        lv = self.live
        if lv is not None and lv.model is not None:
            self._model = lv.model
        else:
            try:
                self._model = display_model(rec, self.settings)
            except Exception as e:
                log.warning("viewer %s: no display model: %s", self.job_id, e)
                self._model_failed = True
                return None
        from engine.export import mesh_topology
        from engine.kernels import embedded_positions
        from engine.tension import tension_colors
        self._topo = mesh_topology(self._model)
        self._xe = np.zeros((len(self._model.pts.uv), 3))
        self._writer = GlbWriter(self._topo.faces)
        # first calls load compiled kernels and warm caches: keep them out of the per-frame costs
        x0 = np.ascontiguousarray(self._model.x0.reshape(-1, 3), dtype=np.float64)
        embedded_positions(x0, self._model.emb.idx, self._model.emb.w, self._xe)
        t0 = time.perf_counter()
        tension_colors(self._model, x0, self._xe)
        self.cost_col = time.perf_counter() - t0
        return self._model

    def _draw_frame(self, frame: Frame, force: bool = False) -> bool:
        """Sends one frame if the CPU budget allows (force: the final frame). True if sent."""
        model = self._model
        tension = bool(self.gui_tension.value)
        colors_due = tension and (self._colors is None or time.perf_counter() - self._colors_t >= COLOR_REFRESH_S
                                  or frame.final)
        need = self.cost_pos + (self.cost_col if colors_due else 0.0)
        self.budget.refill(need)
        if not force and self.budget.tokens < need:
            if colors_due and self._colors is not None and self.budget.tokens >= self.cost_pos:
                colors_due = False  # positions now, colours when the budget has refilled
            else:
                self.frames_skipped += 1
                return False
        # costs are timed with perf_counter (wall clock, an upper bound of the CPU time): on a busy machine
        # the view then slows down before the simulation does
        c0 = time.perf_counter()
        from engine.kernels import embedded_positions
        if frame.xe is not None and len(frame.xe) == len(self._xe):
            xe = frame.xe
        else:
            embedded_positions(frame.x, model.emb.idx, model.emb.w, self._xe)
            xe = self._xe
        V = self._topo.positions(frame.x, xe)
        col_cost = 0.0
        if colors_due:
            from engine.tension import tension_colors
            c1 = time.perf_counter()
            cp, ce = tension_colors(model, frame.x, xe)
            self._colors = self._topo.values(cp, ce)
            self._colors_t = time.perf_counter()
            col_cost = self._colors_t - c1
            self.cost_col = 0.7 * self.cost_col + 0.3 * min(col_cost, 3.0 * self.cost_col + 0.005)
        if tension:
            self._push_glb(self._writer.encode(V, self._colors))
        else:
            V32 = V.astype(np.float32)
            if self._plain_node is None:
                self._plain_node = self.server.scene.add_mesh_simple(
                    "/garment/plain", V32, self._topo.faces.astype(np.uint32), color=FABRIC_COLOR, side="double")
            else:
                self._plain_node.vertices = V32
        self._set_visibility(tension)
        cost = time.perf_counter() - c0
        # one slow frame (the machine was busy) must not hold the view back for long: samples are capped
        self.cost_pos = 0.7 * self.cost_pos + 0.3 * min(max(1e-4, cost - col_cost), 3.0 * self.cost_pos + 0.005)
        self.budget.spend(cost)
        self.frames_sent += 1
        if self._camera is None:
            self._set_camera(V.min(axis=0), V.max(axis=0))
        return True

    # Two GLB nodes, double-buffered: a frame goes into the hidden one, which is shown (and the other
    # hidden) one tick later, once the browser has parsed it. viser's client drops a GLB node's old
    # scene as soon as its data changes, so updating the visible node would make the garment blink.
    def _push_glb(self, glb: bytes) -> None:
        back = 1 if self._front == 0 else 0
        node = self._glb_nodes[back]
        if node is None:
            self._glb_nodes[back] = self.server.scene.add_glb(f"/garment/tension{back}", glb, visible=False)
        else:
            node.glb_data = np.frombuffer(glb, dtype=np.uint8)  # numpy: sent raw, not zstd-compressed
        self._pending = (back, time.perf_counter())

    def _swap_ready(self) -> bool:
        return self._pending is None or time.perf_counter() - self._pending[1] >= SWAP_DELAY_S

    def _maybe_swap(self, force: bool = False) -> None:
        if self._pending is None or not (force or self._swap_ready()):
            return
        back = self._pending[0]
        self._pending = None
        tension = bool(self.gui_tension.value)
        self._glb_nodes[back].visible = tension
        if self._front is not None and self._front != back:
            self._glb_nodes[self._front].visible = False
        self._front = back

    def _set_visibility(self, tension: bool) -> None:
        if self._drawn_mode == tension:
            return
        self._drawn_mode = tension
        if self._front is not None:
            self._glb_nodes[self._front].visible = tension
        if self._plain_node is not None:
            self._plain_node.visible = not tension

    def _show_result(self) -> None:
        """A finished job opened afresh: its result.glb, as downloaded."""
        path = self.queue.file(self.job_id, "result.glb")
        if path is None:
            return
        import trimesh
        data = path.read_bytes()
        mesh = trimesh.load(path, force="mesh", process=False)
        V = np.asarray(mesh.vertices, np.float32)
        F = np.asarray(mesh.faces, np.uint32)
        self._glb_nodes[0] = self.server.scene.add_glb("/garment/tension0", data)
        self._front, self._pending = 0, None
        self._plain_node = self.server.scene.add_mesh_simple("/garment/plain", V, F, color=FABRIC_COLOR, side="double")
        self._drawn_mode = None
        self._set_visibility(bool(self.gui_tension.value))
        self._result_shown = True
        self._set_camera(V.min(axis=0), V.max(axis=0))

    # ------------------------------------------------------------------ pump
    def _pump(self) -> None:
        _lower_priority(self.settings.viewer_nice)
        try:  # viser's event-loop thread serialises and sends the frames: it yields to the simulation too
            loop = self.server._websock_server._background_event_loop
            loop.call_soon_threadsafe(_lower_priority, self.settings.viewer_nice)
        except Exception:
            pass
        period = 1.0 / max(1.0, self.settings.viewer_hz)
        last_rec = 0.0
        while not self.closed:
            tick = time.perf_counter()
            try:
                if tick - last_rec > 0.5 or self._dirty.is_set():
                    self.rec = self.queue.get(self.job_id)
                    last_rec = tick
                rec = self.rec
                if rec is None:
                    self.manager.discard(self)
                    break
                lv = self.queue.live(self.job_id)
                if lv is not None:
                    self.live = lv
                if not self.server.get_clients():
                    running = self.live is not None and self.live.state == "running"
                    if running or rec.state in ("queued", "running"):
                        self._no_client_since = time.monotonic()
                    elif time.monotonic() - self._no_client_since > self.settings.viewer_idle_s:
                        self.manager.discard(self)
                        break
                    self._dirty.wait(0.2)
                    self._dirty.clear()
                    continue
                self._no_client_since = time.monotonic()
                if self.live is not None:
                    self.live.watch()
                dirty = self._dirty.is_set()
                self._dirty.clear()
                if dirty or tick - self._last_gui >= GUI_REFRESH_S:
                    self._update_gui(rec)
                    self._last_gui = tick
                self._step(rec, redraw=dirty)
            except Exception:
                if self.closed:
                    break
                log.exception("viewer %s: pump error", self.job_id)
                time.sleep(0.5)
            left = period - (time.perf_counter() - tick)
            if left > 0:
                self._dirty.wait(left)

    def _step(self, rec, redraw: bool) -> None:
        lv = self.live
        # the frame is read before the body check: on_prepared (model, body) precedes every frame, so a
        # frame read here never reaches the scene before the mannequin
        frame = lv.frame if lv is not None else None
        spec = lv.body_spec if lv is not None and lv.body_spec else None
        if not self._body_shown:
            if spec is None:
                try:
                    spec = body_spec(rec, self.settings)
                except Exception:
                    spec = "none"
            if lv is None or lv.model is not None or rec.state != "running" or spec == "none":
                self._show_body(spec)
        if frame is None and rec.state == "done":
            if not self._result_shown:
                self._show_result()
            elif redraw:
                self._set_visibility(bool(self.gui_tension.value))
            return
        if frame is None and rec.state in ("failed", "cancelled"):
            p = self.queue.file(self.job_id, "final_x.npy")
            if p is not None and self._seq == -1:
                frame = Frame(seq=0, x=np.load(p), xe=None, t=rec.sim_time, final=True)
        if frame is None:
            return
        if self._ensure_model(rec) is None or len(frame.x) != self._model.H * self._model.W:
            return
        self._maybe_swap()
        mode_changed = self._drawn_mode is not None and self._drawn_mode != bool(self.gui_tension.value)
        if frame.seq != self._seq or mode_changed or (redraw and self._drawn_mode is None):
            if not self._swap_ready():
                return  # the previous frame is not on show yet: take the newest frame next tick
            if self._draw_frame(frame, force=frame.final or mode_changed):
                self._seq = frame.seq
                if self._front is None:
                    self._maybe_swap(force=True)  # nothing on show yet: show the first frame at once

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._dirty.set()
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
        except Exception:
            pass


class ViewerManager:
    """Creates viewers on demand (one per job), closes idle ones."""

    def __init__(self, queue, settings: Settings, max_open: int = 16):
        self.queue, self.settings, self.max_open = queue, settings, max_open
        self._viewers: dict[str, JobViewer] = {}
        self._lock = threading.Lock()

    def open(self, job_id: str) -> JobViewer:
        with self._lock:
            v = self._viewers.get(job_id)
            if v is not None and not v.closed:
                return v
            if len(self._viewers) >= self.max_open:  # close the one idle longest
                idle = sorted((x for x in self._viewers.values() if not x.server.get_clients()),
                              key=lambda x: x._no_client_since)
                if idle:
                    self._viewers.pop(idle[0].job_id, None)
                    idle[0].close()
            v = JobViewer(job_id, self.queue, self.settings, self)
            self._viewers[job_id] = v
            return v

    def get(self, job_id: str) -> Optional[JobViewer]:
        with self._lock:
            return self._viewers.get(job_id)

    def discard(self, viewer: JobViewer) -> None:
        with self._lock:
            if self._viewers.get(viewer.job_id) is viewer:
                self._viewers.pop(viewer.job_id)
        viewer.close()

    def close_all(self) -> None:
        with self._lock:
            vs = list(self._viewers.values())
            self._viewers.clear()
        for v in vs:
            v.close()

    def stats(self) -> dict:
        with self._lock:
            return {jid: {"clients": len(v.server.get_clients()), "frames_sent": v.frames_sent,
                          "frames_skipped": v.frames_skipped, "cpu_s": round(v.budget.spent, 3),
                          "ms_per_frame": round(v.cost_pos * 1e3, 2), "ms_per_colouring": round(v.cost_col * 1e3, 2)}
                    for jid, v in self._viewers.items()}
