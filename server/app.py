"""The HTTP service: REST API (OpenAPI docs at /docs), the browser page, the live-view proxy.

`create_app(settings)` builds a FastAPI app around a JobQueue (the embedded SQLite + worker
thread queue unless another one is passed in). Everything the API does with jobs goes through
the JobQueue interface (server/queue.py).
"""

from __future__ import annotations

import asyncio
import datetime as _dt
import gzip
import json
import logging
import sqlite3
import uuid
from contextlib import asynccontextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal, Optional

from fastapi import FastAPI, HTTPException, Query, Request, WebSocket
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from engine.catalogue import bundled_patterns
from engine.pattern import MAX_JSON_DEPTH, Pattern, PatternError, check_json_depth

from . import sandbox
from .guard import BodyTooLarge, Guard
from .options import NONE, UPLOAD, JobOptions, bounds_of, bundled_bodies, option_records, stored_options
from .queue import EmbeddedQueue, JobConflict, JobNotFound, JobQueue, QueueFull
from .resources import STATIC_DIR
from .runner import RESULT_FORMATS
from .settings import Settings
from .store import STATES, JobRecord, StoreUnavailable
from .validation import Verdict, check_light, pattern_name, problem
from .viewer import PROXY_HEADER, PROXY_KEY, ViewerManager

log = logging.getLogger("seamsim.server")

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
MEDIA = {"glb": "model/gltf-binary", "obj": "model/obj", "ply": "application/octet-stream"}
VERSION = "0.1.0"


# ---------------------------------------------------------------------------------------- schemas
# what the document says about a request's pattern: one of the two fields, nothing else
PATTERN_REQUIRED = [{"required": ["pattern"], "properties": {"pattern": {"type": "object"}}},
                    {"required": ["pattern_name"], "properties": {"pattern_name": {"type": "string"}}}]
GEOMETRY_422 = ("invalid pattern or options: every problem found. A pattern can match this document's schema and "
                "still be refused here: the geometry checks (outlines that cross themselves, seams that overlap "
                "or run off their piece, sides of very different lengths, pieces too thin for their cell, too "
                "many particles, limits on vertices and points) need the whole pattern, which no JSON schema "
                "expresses. Nor can it say what a body mesh file must hold (a mesh in metres, named with a "
                "mesh suffix). The problems say what and where, as `seamsim validate` prints them")


def _options_schema() -> dict:
    """JobOptions' JSON schema with what the service accepts spelled out: the body and fabric
    names it knows (the model takes any string and the checks name the choices)."""
    from engine.fabrics import presets
    sch = JobOptions.model_json_schema(ref_template="#/components/schemas/{model}")
    props = sch.get("properties", {})
    if "body" in props:
        props["body"]["enum"] = [*bundled_bodies(), NONE, UPLOAD]
    if "fabric" in props:
        props["fabric"]["enum"] = [*presets(), None]
    return sch


def _form_field(prop: dict) -> dict:
    """An option as a multipart field: its schema without null (an absent or empty field is the default)."""
    out = {k: v for k, v in prop.items() if k not in ("anyOf", "default", "title")}
    alts = [a for a in prop.get("anyOf", []) if a.get("type") != "null"]
    if len(alts) == 1:
        out.update(alts[0])
    elif alts:
        out["anyOf"] = alts
    if "enum" in out:
        out["enum"] = [e for e in out["enum"] if e is not None]
    return out


PAUSE_DOC = ("The job keeps its simulation state in memory and gives its worker to the next queued job; resume "
             "continues where it stopped (it waits for a free worker first). Pauses do not count toward the "
             "wall-time cap; a pause longer than the service's max_pause_s (1 h by default) cancels the job, and "
             "at most max_paused (4) jobs are paused at once (409 beyond). The paused state lives in memory only: "
             "if the service restarts (a stop or a crash), the job's progress is lost, never the job: it goes back "
             "to the queue and runs again from the start, not paused.")


class JobRequest(BaseModel):
    """JSON form of POST /api/jobs and POST /api/validate: a pattern (or a bundled pattern's
    name) and the options. A body mesh can only be sent with the multipart form."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"anyOf": PATTERN_REQUIRED})

    pattern: Optional[Pattern] = Field(None, description="the pattern (patterns/FORMAT.md)")
    pattern_name: Optional[str] = Field(None, description="or the name of a bundled pattern (GET /api/patterns)",
                                        json_schema_extra={"enum": [*bundled_patterns(), None]})
    options: JobOptions = JobOptions()


class ProblemOut(BaseModel):
    level: str = Field(description='"error" or "warning"')
    where: str
    message: str
    text: str = Field(description="the line `seamsim validate` prints")
    field: str = Field(description="the request field at fault: pattern, body, body_mesh, fabric, cell_cm, ...")


class ProblemsOut(BaseModel):
    detail: str
    valid: bool = False
    problems: list[ProblemOut]


class OptionOut(BaseModel):
    """One job option (a field of JobOptions): what the page builds its form from."""

    name: str = Field(description="the field's name in JobOptions (and in the multipart form)")
    group: str = Field(description="job (the service's own), assembly, integration, staging, seams, contact, "
                                   "equilibrium or run")
    type: str = Field(description="bool, int, float or str")
    optional: bool = Field(description="null is a value (it means `none`)")
    default: Any = Field(description="the value a job gets when the field is left out")
    unit: str
    lo: Optional[float] = None
    hi: Optional[float] = None
    lo_open: bool = False
    hi_open: bool = False
    choices: list[str] = Field(description="the allowed values (empty: any of its type within the bounds)")
    none: str = Field(description="what null means")
    help: str
    bounds: str = Field(description="the bounds with their unit, as the 422 messages give them")


class ErrorOut(BaseModel):
    detail: str = Field(description="what went wrong, in words")


def _json_error(description: str) -> dict:
    """An error answer documented as JSON on a route whose own answers are not (HTML, files)."""
    return {"description": description, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorOut"}}}}


MAX_LISTED_PROBLEMS = 100
# every route can answer these (server/guard.py, the store); FastAPI's own 422 format is replaced by ProblemsOut
COMMON_RESPONSES: dict = {
    400: {"model": ErrorOut, "description": "malformed request"},
    401: {"model": ErrorOut, "description": "the service has a token and it was not sent"},
    403: {"model": ErrorOut, "description": "cross-origin request"},
    413: {"model": ErrorOut, "description": "request body over the limit"},
    421: {"model": ErrorOut, "description": "the Host header does not name this service"},
    422: {"model": ProblemsOut, "description": "invalid request: every problem found"},
    503: {"model": ErrorOut, "description": "the job database is busy or unavailable (see Retry-After)"},
}


class ValidateOut(BaseModel):
    valid: bool
    problems: list[ProblemOut]
    summary: Optional[str] = None
    particles_estimate: Optional[int] = None


class JobUrls(BaseModel):
    self: str
    view: str
    result_glb: str
    result_obj: str
    result_ply: str
    metrics: str


class JobOut(BaseModel):
    id: str
    name: str
    state: str = Field(description="queued, running, done, failed or cancelled")
    paused: bool = False
    progress: float = Field(description="0..1")
    stage: Optional[str] = None
    sim_time_s: float = Field(description="simulated time so far, s")
    steps: int
    steps_per_s: float
    seam_gap_mm: Optional[float] = Field(None, description="current largest seam gap, mm")
    created_at: str
    started_at: Optional[str] = None
    finished_at: Optional[str] = None
    wall_s: float = Field(description="wall time the job has run (pauses excluded), s")
    attempts: int = Field(description="how often the job was started (a restart re-runs a running job)")
    queue_position: Optional[int] = Field(None, description="0 = next to run (queued jobs only)")
    options: dict
    body_mesh: Optional[str] = None
    metrics: Optional[dict] = Field(None, description="when done")
    error: Optional[str] = Field(None, description="when failed or cancelled")
    urls: JobUrls


class HealthOut(BaseModel):
    status: str = Field(description='"ok", or "unhealthy" (503) while jobs cannot run: no live worker, database down')
    problems: list[str] = Field(description="why not ok")
    version: str
    queue: dict
    viewers: dict


class JobList(BaseModel):
    items: list[JobOut]
    total: int
    offset: int
    limit: int
    next: Optional[str] = None


def _iso(t: Optional[float]) -> Optional[str]:
    if t is None:
        return None
    return _dt.datetime.fromtimestamp(t, _dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def job_out(rec: JobRecord, queue: JobQueue) -> dict:
    base = f"/api/jobs/{rec.id}"
    return {
        "id": rec.id, "name": rec.name, "state": rec.state,
        "paused": rec.state == "running" and queue.is_paused(rec.id),
        "progress": 1.0 if rec.state == "done" else float(rec.progress), "stage": rec.stage,
        "sim_time_s": float(rec.sim_time), "steps": int(rec.steps), "steps_per_s": float(rec.steps_per_s),
        "seam_gap_mm": rec.seam_gap_mm, "created_at": _iso(rec.created_at), "started_at": _iso(rec.started_at),
        "finished_at": _iso(rec.finished_at), "wall_s": float(rec.wall_s), "attempts": rec.attempts,
        "queue_position": queue.queue_position(rec.id) if rec.state == "queued" else None,
        "options": rec.options, "body_mesh": Path(rec.body_mesh).name if rec.body_mesh else None,
        "metrics": rec.metrics if rec.state == "done" else None, "error": rec.error,
        "urls": {"self": base, "view": f"/view/{rec.id}/", "result_glb": f"{base}/result.glb",
                 "result_obj": f"{base}/result.obj", "result_ply": f"{base}/result.ply",
                 "metrics": f"{base}/metrics.json"},
    }


def problems_response(checked_problems: list[dict], detail: str, status: int = 422) -> JSONResponse:
    probs = checked_problems
    if len(probs) > MAX_LISTED_PROBLEMS:
        more = len(probs) - MAX_LISTED_PROBLEMS
        probs = probs[:MAX_LISTED_PROBLEMS] + [problem("error", "request", f"{more:,} more problems not listed",
                                                       probs[MAX_LISTED_PROBLEMS]["field"])]
    return JSONResponse(status_code=status, content={"detail": detail, "valid": False, "problems": probs})


def _options_problems(e: ValidationError) -> list[dict]:
    """One problem per invalid option, naming the option and, for a value out of range, its bounds and
    unit: 'options sew_time_max: Input should be less than or equal to 60 (sew_time_max: (0, 60] s)'."""
    out = []
    for err in e.errors():
        loc = [str(x) for x in err["loc"]]
        name = loc[0] if loc else "options"
        bounds = bounds_of(name)
        msg = err["msg"] + (f" ({name}: {bounds})" if bounds and err.get("type") != "extra_forbidden" else "")
        out.append(problem("error", "options " + " ".join(loc), msg, name))
    return out


class BadRequest(Exception):
    def __init__(self, status: int, detail: str, problems: Optional[list[dict]] = None):
        self.status, self.detail, self.problems = status, detail, problems or []


# ---------------------------------------------------------------------------------------- parsing
class Submission:
    def __init__(self):
        self.pattern_source: Any = None
        self.options: Optional[JobOptions] = None
        self.body_mesh: Optional[Path] = None  # staged upload
        self.body_mesh_label = "body mesh"
        self.fallback_name = "pattern"
        self.problems: list[dict] = []

    def discard(self) -> None:
        if self.body_mesh is not None:
            self.body_mesh.unlink(missing_ok=True)
            self.body_mesh = None


async def parse_submission(request: Request, settings: Settings) -> Submission:
    """JSON {"pattern", "options"} or multipart (pattern file, body_mesh file, options as fields)."""
    sub = Submission()
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    opts_raw: dict[str, Any] = {}
    if ctype == "application/json":
        raw = await request.body()  # bounded while it streams (server/guard.py)
        doc = await run_in_threadpool(_parse_json, raw, "request body")
        if not isinstance(doc, dict):
            raise BadRequest(422, "the request body must be an object",
                             [problem("error", "request", 'expected {"pattern": {...}, "options": {...}}', "pattern")])
        unknown = set(doc) - {"pattern", "pattern_name", "options"}
        if unknown:
            sub.problems.append(problem("error", "request", f"unknown field(s) {', '.join(sorted(unknown))}; "
                                        "expected pattern, pattern_name, options", "pattern"))
        opts_raw = doc.get("options") or {}
        if not isinstance(opts_raw, dict):
            sub.problems.append(problem("error", "options", "options must be an object", "options"))
            opts_raw = {}
        sub.pattern_source = doc.get("pattern")
        if sub.pattern_source is not None and not isinstance(sub.pattern_source, dict):
            sub.problems.append(problem("error", "pattern", "the pattern must be a JSON object (patterns/FORMAT.md), "
                                        f"got {_json_kind(sub.pattern_source)}", "pattern"))
            sub.pattern_source = None
        name = doc.get("pattern_name")
        if name is not None and not isinstance(name, str):
            sub.problems.append(problem("error", "pattern_name", "pattern_name must be a string", "pattern"))
        elif sub.pattern_source is None and name is not None:
            sub.pattern_source = _bundled_pattern(name, sub)
            sub.fallback_name = name
    elif ctype == "multipart/form-data":
        form = await request.form(max_files=4, max_fields=100)
        try:
            for key, value in form.multi_items():
                if key == "pattern":
                    if isinstance(value, str):
                        sub.pattern_source = value
                        continue
                    data = await value.read()
                    if len(data) > settings.max_pattern_bytes:
                        raise BadRequest(413, f"pattern file of {len(data):,} bytes is over the limit of "
                                              f"{settings.max_pattern_bytes:,} bytes")
                    sub.pattern_source = data
                    if value.filename:
                        sub.fallback_name = Path(value.filename).stem or "pattern"
                elif key == "body_mesh":
                    if isinstance(value, str) or not value.filename:
                        continue  # an empty file input
                    sub.body_mesh_label = Path(value.filename).name
                    suffix = Path(value.filename).suffix.lower()
                    if suffix not in MESH_SUFFIXES:
                        sub.problems.append(problem("error", "body_mesh", f"{sub.body_mesh_label}: unsupported mesh "
                                                    f"format {suffix or '(none)'}; use {', '.join(MESH_SUFFIXES)}",
                                                    "body_mesh"))
                        continue
                    staged = settings.data_dir / "uploads" / f"{uuid.uuid4().hex}{suffix}"
                    staged.parent.mkdir(parents=True, exist_ok=True)
                    size = 0
                    with staged.open("wb") as fh:
                        while chunk := await value.read(1 << 20):
                            size += len(chunk)
                            if size > settings.max_mesh_bytes:
                                fh.close()
                                staged.unlink(missing_ok=True)
                                raise BadRequest(413, f"body mesh over the limit of {settings.max_mesh_bytes:,} bytes")
                            fh.write(chunk)
                    sub.body_mesh = staged
                elif key == "pattern_name":
                    if value and sub.pattern_source is None:
                        sub.pattern_source = _bundled_pattern(str(value), sub)
                        sub.fallback_name = str(value)
                elif key == "options":
                    if isinstance(value, str):
                        text = value
                    else:
                        text = (await value.read(SMALL_FIELD + 1)).decode("utf-8", errors="replace")
                    try:
                        extra = _parse_json(text, "options field") if text.strip() else {}
                        if not isinstance(extra, dict):
                            raise ValueError("not an object")
                        opts_raw.update(extra)
                    except (ValueError, BadRequest) as e:
                        msg = e.problems[0]["message"] if isinstance(e, BadRequest) and e.problems else str(e)
                        sub.problems.append(problem("error", "options", f"options field is not a JSON object ({msg})",
                                                    "options"))
                else:
                    if isinstance(value, str) and value.strip() != "":
                        opts_raw[key] = value.strip()
        finally:
            await form.close()
        if sub.body_mesh is not None and "body" not in opts_raw:
            opts_raw["body"] = UPLOAD
    else:
        raise BadRequest(415, f"unsupported content type {ctype or '(none)'!r}: send application/json or "
                              "multipart/form-data")
    if sub.pattern_source is None and not any(p["field"] == "pattern" for p in sub.problems):
        sub.problems.append(problem("error", "pattern", "no pattern: send a pattern (JSON object or file in the "
                                    "field `pattern`) or the name of a bundled one in `pattern_name`", "pattern"))
    try:
        sub.options = JobOptions.model_validate(opts_raw)
    except ValidationError as e:
        sub.problems += _options_problems(e)
        # check the rest with the options that are fine, so one bad field does not hide other problems
        bad = {str(err["loc"][0]) for err in e.errors() if err["loc"]}
        try:
            sub.options = JobOptions.model_validate({k: v for k, v in opts_raw.items() if k not in bad})
        except ValidationError:
            sub.options = None
    return sub


SMALL_FIELD = 64 * 1024


def _json_kind(o: Any) -> str:
    return {list: "an array", str: "a string", bool: "a boolean", int: "a number", float: "a number"}.get(
        type(o), type(o).__name__)


def _parse_json(raw: Any, what: str) -> Any:
    """json.loads with the nesting depth checked first (a parser recurses that deep)."""
    try:
        check_json_depth(raw, MAX_JSON_DEPTH)
        return json.loads(raw)
    except PatternError as e:
        raise BadRequest(422, f"the {what} is nested too deeply",
                         [problem("error", "request", e.problems[0].message, "pattern")])
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BadRequest(422, f"the {what} is not valid JSON",
                         [problem("error", "request", f"not valid JSON: {e}", "pattern")])
    except RecursionError:
        raise BadRequest(422, f"the {what} is nested too deeply",
                         [problem("error", "request", "nested too deeply", "pattern")])


def _bundled_pattern(name: str, sub: Submission) -> Optional[bytes]:
    path = bundled_patterns().get(name)
    if path is None:
        sub.problems.append(problem("error", "pattern_name", f"no bundled pattern {name!r}; choose one of "
                                    f"{', '.join(bundled_patterns())}", "pattern"))
        return None
    return path.read_bytes()


async def check(sub: Submission, settings: Settings, request: Request) -> Verdict:
    """The checks of server/validation.py in a child process with a CPU, wall-time and memory budget,
    stopped as soon as the client disconnects (server/sandbox.py)."""
    if sub.pattern_source is None:
        return Verdict(problems=list(sub.problems))
    try:
        out = await sandbox.run_bounded(check_light, sub.pattern_source, sub.options, settings.max_particles,
                                        sub.body_mesh, sub.body_mesh_label, cpu_s=settings.validate_cpu_s,
                                        wall_s=settings.validate_wall_s, mem_mb=settings.validate_mem_mb,
                                        disconnected=request.is_disconnected)
    except sandbox.BudgetExceeded as e:
        field = "body_mesh" if sub.body_mesh is not None else "pattern"
        return Verdict(problems=sub.problems + [problem("error", "request", f"validation stopped: {e} (make the "
                                                        "pattern or mesh smaller)", field)])
    except sandbox.ChildFailed as e:
        log.error("validation failed: %s", e)
        raise HTTPException(500, f"validation failed: {e}")
    return Verdict(pattern=out["pattern"], problems=sub.problems + out["problems"], summary=out["summary"],
                   particles_estimate=out["particles_estimate"])


# ---------------------------------------------------------------------------------------- viewer page
@lru_cache(maxsize=1)
def _viser_index() -> tuple[bytes, bytes]:
    import viser
    path = Path(viser.__file__).parent / "client" / "build" / "index.html"
    data = path.read_bytes()
    return data, gzip.compress(data, 6)


# ---------------------------------------------------------------------------------------- app
def create_app(settings: Optional[Settings] = None, queue: Optional[JobQueue] = None) -> FastAPI:
    settings = settings or Settings()
    queue = queue or EmbeddedQueue(settings)
    viewers = ViewerManager(queue, settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        queue.start()
        asyncio.get_running_loop().run_in_executor(None, sandbox.warm)
        # compile (or load from numba's cache) the engine's kernels now, not in the first job
        from engine.simulate import warm_up_in_background
        warm_up_in_background()
        if settings.demo:
            _queue_demo(queue, settings)
        log.info("seamsim service ready on http://%s:%s (data in %s)", settings.host, settings.port,
                 settings.data_dir.resolve())
        try:
            yield
        finally:
            await run_in_threadpool(viewers.close_all)
            await run_in_threadpool(queue.stop)

    docs_static = _offline_docs_dir()
    app = FastAPI(title="seamsim", version=VERSION, lifespan=lifespan, responses=COMMON_RESPONSES,
                  docs_url=None if docs_static else "/docs", redoc_url=None if docs_static else "/redoc",
                  description="Garment assembly as a service: submit a sewing pattern, watch it being sewn "
                              "live, download the result. The browser page is at `/`, the live view of a "
                              "job at `/view/{job_id}/`.")
    if docs_static is not None:
        _offline_docs(app, docs_static)
    app.state.settings, app.state.queue, app.state.viewers = settings, queue, viewers
    app.add_middleware(Guard, settings=settings)

    @app.exception_handler(BadRequest)
    async def _bad_request(request: Request, exc: BadRequest):
        if exc.problems or exc.status == 422:
            return problems_response(exc.problems, exc.detail, exc.status)
        return JSONResponse(status_code=exc.status, content={"detail": exc.detail})

    @app.exception_handler(BodyTooLarge)
    async def _too_large(request: Request, exc: BodyTooLarge):
        return JSONResponse(status_code=413, content={"detail": str(exc)}, headers={"Connection": "close"})

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        probs = []
        for err in exc.errors()[:MAX_LISTED_PROBLEMS]:
            loc = [str(x) for x in err.get("loc", ())]
            name = loc[-1] if loc else "request"
            probs.append(problem("error", " ".join(loc) or "request", str(err.get("msg", "invalid")), name))
        return problems_response(probs, "invalid request")

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 405:  # Starlette names the methods of one route only: name them all
            allowed = sorted({m for r in app.routes if getattr(r, "methods", None) and r.path_regex.match(request.url.path)
                              for m in r.methods} - {"HEAD"})
            return JSONResponse(status_code=405, content={"detail": "method not allowed"},
                                headers={"Allow": ", ".join(allowed)})
        if exc.status_code == 422:
            return problems_response([problem("error", "request", str(exc.detail), "request")], str(exc.detail))
        return JSONResponse(status_code=exc.status_code, content={"detail": str(exc.detail)},
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(StoreUnavailable)
    async def _store_down(request: Request, exc: StoreUnavailable):
        return JSONResponse(status_code=503, content={"detail": str(exc)}, headers={"Retry-After": "5"})

    @app.exception_handler(sqlite3.Error)
    async def _db_error(request: Request, exc: sqlite3.Error):
        log.error("database error on %s %s: %s", request.method, request.url.path, exc)
        return JSONResponse(status_code=503, content={"detail": f"the job database failed: {exc}"},
                            headers={"Retry-After": "5"})

    @app.exception_handler(sandbox.ClientGone)
    async def _gone(request: Request, exc: sandbox.ClientGone):
        return Response(status_code=400)  # nobody is listening any more

    @app.exception_handler(QueueFull)
    async def _full(request: Request, exc: QueueFull):
        return JSONResponse(status_code=429, headers={"Retry-After": str(exc.retry_after)},
                            content={"detail": str(exc), "retry_after_s": exc.retry_after,
                                     "queued": exc.queued, "max_queued": exc.limit})

    def get_job(job_id: str) -> JobRecord:
        rec = queue.get(job_id)
        if rec is None:
            raise HTTPException(404, f"no job {job_id!r}")
        return rec

    body_doc = {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": "#/components/schemas/JobRequest"}},
                "multipart/form-data": {"schema": {
                    "type": "object",
                    "properties": {
                        "pattern": {"$ref": "#/components/schemas/Pattern", "description": "the pattern file (JSON)"},
                        "pattern_name": {"type": "string", "description": "or a bundled pattern's name",
                                         "enum": list(bundled_patterns())},
                        "body_mesh": {"type": "string", "format": "binary",
                                      "description": f"a body mesh in metres ({', '.join(MESH_SUFFIXES)}); "
                                                     'implies body="upload"'},
                        **{k: _form_field(v) for k, v in _options_schema()["properties"].items()},
                        "options": {"allOf": [{"$ref": "#/components/schemas/JobOptions"},
                                              {"properties": {"body": {"not": {"const": UPLOAD}}}}],
                                    "description": "the options as one JSON object (alternative to the separate "
                                                   "fields; an uploaded mesh is named by the field body_mesh)"},
                    },
                    "additionalProperties": False,
                    "allOf": [{"anyOf": [{"required": ["pattern"]}, {"required": ["pattern_name"]}]},
                              {"anyOf": [{"required": ["body_mesh"], "properties": {"body": {"const": UPLOAD}}},
                                         {"not": {"required": ["body_mesh"]},
                                          "properties": {"body": {"not": {"const": UPLOAD}}}}]}]}},
            }}}

    # ------------------------------------------------------------------ meta
    @app.get("/healthz", tags=["meta"], summary="liveness and queue figures (503 while jobs cannot run)",
             response_model=HealthOut)
    def healthz():
        problems = queue.health_problems()
        out = {"status": "unhealthy" if problems else "ok", "problems": problems, "version": VERSION,
               "queue": queue.stats(), "viewers": viewers.stats()}
        if settings.health_threads:
            import threading
            out["threads"] = {t.name: t.native_id for t in threading.enumerate()}
        return JSONResponse(status_code=503 if problems else 200, content=out)

    # ------------------------------------------------------------------ catalogue
    @app.get("/api/patterns", tags=["catalogue"], summary="the bundled patterns")
    def list_patterns() -> list[dict]:
        return [_pattern_info(name, path) for name, path in bundled_patterns().items()]

    @app.get("/api/patterns/{name}", tags=["catalogue"], summary="a bundled pattern's JSON",
             responses={200: {"content": {"application/json": {"schema": {"type": "object"}}},
                              "description": "the pattern (patterns/FORMAT.md)"},
                        404: {"model": ErrorOut, "description": "no such bundled pattern"}})
    def get_pattern(name: str) -> Response:
        path = bundled_patterns().get(name)
        if path is None:
            raise HTTPException(404, f"no bundled pattern {name!r}; choose one of {', '.join(bundled_patterns())}")
        return Response(path.read_bytes(), media_type="application/json")

    @app.get("/api/bodies", tags=["catalogue"], summary="the bodies a job can use")
    def list_bodies() -> list[dict]:
        out = [_body_info(name, path) for name, path in bundled_bodies().items()]
        out.append({"name": NONE, "description": "no body: the garment is sewn in free space, without gravity",
                    "kind": "none"})
        out.append({"name": UPLOAD, "description": "your own mesh, in metres, +y up, sent in the field body_mesh "
                    f"({', '.join(MESH_SUFFIXES)})", "kind": "upload"})
        return out

    @app.get("/api/options", tags=["catalogue"], response_model=list[OptionOut],
             summary="every job option with its type, default, bounds, unit and help (the page's form)")
    def list_options() -> list[dict]:
        return option_records()

    @app.get("/api/fabrics", tags=["catalogue"], summary="the fabric presets, SI units")
    def list_fabrics() -> list[dict]:
        from engine.fabrics import presets
        return [{"name": f.name, "description": f.description, "areal_density_kg_m2": f.areal_density,
                 "stretch_warp_n_m": f.stretch_warp, "stretch_weft_n_m": f.stretch_weft, "shear_n_m": f.shear,
                 "bending_warp_nm": f.bending_warp, "bending_weft_nm": f.bending_weft, "friction": f.friction,
                 "source": f.source} for f in presets().values()]

    # ------------------------------------------------------------------ validation and jobs
    @app.post("/api/validate", tags=["jobs"], summary="validate a pattern and options without queueing",
              openapi_extra=body_doc, response_model=ValidateOut,
              responses={422: {"model": ProblemsOut, "description": GEOMETRY_422},
                         413: {"model": ErrorOut, "description": "too large"},
                         415: {"model": ErrorOut, "description": "unsupported content type"}})
    async def validate(request: Request):
        sub = await parse_submission(request, settings)
        try:
            c = await check(sub, settings, request)
        finally:
            sub.discard()
        if not c.ok:
            return problems_response(c.problems, "invalid")
        return {"valid": True, "problems": c.problems, "summary": c.summary, "particles_estimate": c.particles_estimate}

    @app.post("/api/jobs", tags=["jobs"], status_code=202, summary="submit a job (validated first)",
              openapi_extra=body_doc, response_model=JobOut,
              responses={422: {"model": ProblemsOut, "description": GEOMETRY_422},
                         429: {"model": ErrorOut, "description": "the queue is full (see Retry-After)"},
                         413: {"model": ErrorOut, "description": "too large"},
                         415: {"model": ErrorOut, "description": "unsupported content type"}})
    async def submit(request: Request):
        sub = await parse_submission(request, settings)
        try:
            c = await check(sub, settings, request)
            if not c.ok:
                return problems_response(c.problems, "invalid")
            opts = stored_options(sub.options)
            name = sub.options.name or pattern_name(c.pattern, sub.fallback_name)
            rec = await run_in_threadpool(queue.submit, name, c.pattern, opts, sub.body_mesh)
            sub.body_mesh = None  # the queue owns it now
        finally:
            sub.discard()
        out = job_out(rec, queue)
        out["warnings"] = [p for p in c.problems if p["level"] == "warning"]
        return JSONResponse(status_code=202, content=out, headers={"Location": out["urls"]["self"]})

    @app.get("/api/jobs", tags=["jobs"], response_model=JobList, summary="jobs, newest first (paged)")
    def list_jobs(offset: int = Query(0, ge=0, le=10**9), limit: int = Query(20, ge=1, le=200),
                  state: Optional[Literal[STATES]] = Query(None, description="only jobs in this state")):
        if state is not None and state not in STATES:
            raise HTTPException(422, f"unknown state {state!r}; one of {', '.join(STATES)}")
        recs, total = queue.list(offset, limit, state)
        nxt = None
        if offset + len(recs) < total:
            nxt = f"/api/jobs?offset={offset + limit}&limit={limit}" + (f"&state={state}" if state else "")
        return {"items": [job_out(r, queue) for r in recs], "total": total, "offset": offset, "limit": limit,
                "next": nxt}

    @app.get("/api/jobs/{job_id}", tags=["jobs"], response_model=JobOut, summary="one job",
             responses={404: {"model": ErrorOut, "description": "no such job"}})
    def get_one(job_id: str):
        return job_out(get_job(job_id), queue)

    @app.delete("/api/jobs/{job_id}", tags=["jobs"], response_model=JobOut,
                summary="cancel a queued or running job (the simulation stops)",
                responses={404: {"model": ErrorOut, "description": "no such job"}, 409: {"model": ErrorOut, "description": "already finished"}})
    async def cancel(job_id: str):
        try:
            rec = await run_in_threadpool(queue.cancel, job_id)
        except JobNotFound:
            raise HTTPException(404, f"no job {job_id!r}")
        except JobConflict as e:
            raise HTTPException(409, str(e))
        return job_out(rec, queue)

    @app.post("/api/jobs/{job_id}/pause", tags=["jobs"], response_model=JobOut, summary="pause a running job",
              description=PAUSE_DOC,
              responses={404: {"model": ErrorOut, "description": "no such job"},
                         409: {"model": ErrorOut, "description": "not running, or the most paused jobs already"}})
    def pause(job_id: str):
        return _set_paused(job_id, True)

    @app.post("/api/jobs/{job_id}/resume", tags=["jobs"], response_model=JobOut, summary="resume a paused job",
              responses={404: {"model": ErrorOut, "description": "no such job"}, 409: {"model": ErrorOut, "description": "not running"}})
    def resume(job_id: str):
        return _set_paused(job_id, False)

    def _set_paused(job_id: str, paused: bool):
        try:
            return job_out(queue.set_paused(job_id, paused), queue)
        except JobNotFound:
            raise HTTPException(404, f"no job {job_id!r}")
        except JobConflict as e:
            raise HTTPException(409, str(e))

    def _finished_file(job_id: str, name: str, media: str, filename: str) -> FileResponse:
        rec = get_job(job_id)
        if rec.state != "done":
            detail = f"job {job_id} is {rec.state}: no result" + (f" ({rec.error})" if rec.error else "")
            raise HTTPException(409, detail)
        path = queue.file(job_id, name)
        if path is None:
            raise HTTPException(404, f"job {job_id}: {name} is missing from the data directory")
        return FileResponse(path, media_type=media, filename=filename)

    @app.get("/api/jobs/{job_id}/result.{fmt}", tags=["results"], summary="the assembled garment (glb, obj, ply)",
             response_class=FileResponse,
             responses={200: {"content": {m: {} for m in MEDIA.values()}, "description": "the mesh file"},
                        404: _json_error("no such job or format"), 409: _json_error("not done")})
    def result(job_id: str, fmt: str):
        if fmt not in RESULT_FORMATS:
            raise HTTPException(404, f"no result format {fmt!r}; use {', '.join(RESULT_FORMATS)}")
        rec = get_job(job_id)
        return _finished_file(job_id, f"result.{fmt}", MEDIA[fmt], f"{_safe(rec.name)}-{job_id}.{fmt}")

    @app.get("/api/jobs/{job_id}/metrics.json", tags=["results"], summary="the job's metrics",
             response_class=FileResponse,
             responses={200: {"content": {"application/json": {}}, "description": "the metrics"},
                        404: _json_error("no such job"), 409: _json_error("not done")})
    def metrics(job_id: str):
        rec = get_job(job_id)
        return _finished_file(job_id, "metrics.json", "application/json", f"{_safe(rec.name)}-{job_id}-metrics.json")

    # ------------------------------------------------------------------ live view
    @app.get("/view/{job_id}", include_in_schema=False)
    @app.get("/view/{job_id}/", tags=["view"], summary="the live view of a job (viser client page)",
             response_class=HTMLResponse, responses={404: _json_error("no such job")})
    def view_page(job_id: str, request: Request):
        get_job(job_id)
        raw, gz = _viser_index()
        if "gzip" in request.headers.get("accept-encoding", ""):
            return Response(gz, media_type="text/html; charset=utf-8", headers={"Content-Encoding": "gzip",
                                                                                 "Cache-Control": "no-cache"})
        return Response(raw, media_type="text/html; charset=utf-8", headers={"Cache-Control": "no-cache"})

    @app.websocket("/view/{job_id}")
    async def view_socket(ws: WebSocket, job_id: str):
        await proxy_viewer(ws, job_id, queue, viewers)

    # ------------------------------------------------------------------ page
    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    def custom_openapi():
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        js = JobRequest.model_json_schema(ref_template="#/components/schemas/{model}")
        for k, v in js.pop("$defs", {}).items():
            comps.setdefault(k, v)
        comps["JobRequest"] = js
        comps["JobOptions"] = _options_schema()
        # the JSON form carries no mesh: body "upload" needs the multipart form
        js["properties"]["options"] = {"allOf": [{"$ref": "#/components/schemas/JobOptions"},
                                                 {"properties": {"body": {"not": {"const": UPLOAD}}}}],
                                       "default": js["properties"]["options"].get("default")}
        app.openapi_schema = schema
        return schema

    app.openapi = custom_openapi
    return app


def _offline_docs_dir() -> Optional[Path]:
    """Swagger UI / ReDoc assets shipped by the fastapi-offline package (FastAPI's own /docs page
    loads them from a CDN, which an offline machine cannot reach)."""
    try:
        import fastapi_offline
    except ImportError:
        return None
    d = Path(fastapi_offline.__file__).parent / "static"
    return d if (d / "swagger-ui-bundle.js").is_file() else None


def _offline_docs(app: FastAPI, static: Path) -> None:
    from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
    app.mount("/docs-static", StaticFiles(directory=static), name="docs-static")

    @app.get("/docs", include_in_schema=False)
    def docs():
        return get_swagger_ui_html(openapi_url=app.openapi_url, title="seamsim API",
                                   oauth2_redirect_url=app.swagger_ui_oauth2_redirect_url,
                                   swagger_js_url="/docs-static/swagger-ui-bundle.js",
                                   swagger_css_url="/docs-static/swagger-ui.css",
                                   swagger_favicon_url="/docs-static/favicon.png")

    @app.get(app.swagger_ui_oauth2_redirect_url, include_in_schema=False)
    def docs_redirect():
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    def redoc():
        return get_redoc_html(openapi_url=app.openapi_url, title="seamsim API",
                              redoc_js_url="/docs-static/redoc.standalone.js", with_google_fonts=False,
                              redoc_favicon_url="/docs-static/favicon.png")


def _safe(name: str) -> str:
    keep = "".join(c if c.isalnum() or c in "-_." else "_" for c in name).strip("._")
    return keep[:60] or "garment"


def _pattern_info(name: str, path: Path) -> dict:
    from engine.pattern import check_pattern
    geom, probs = check_pattern(path)
    info = {"name": name, "url": f"/api/patterns/{name}", "valid": geom is not None}
    if geom is not None:
        info.update(title=geom.name, pieces=len(geom.pieces), seams=len(geom.seams),
                    area_cm2=round(sum(p.polygon.area for p in geom.pieces) * 1e4, 1))
    else:
        info["errors"] = [str(p) for p in probs if p.level == "error"]
    return info


@lru_cache(maxsize=8)
def _body_info(name: str, path: Path) -> dict:
    import trimesh
    info = {"name": name, "kind": "bundled", "file": path.name}
    try:
        m = trimesh.load(path, force="mesh", process=False)
        lo, hi = m.bounds
        info.update(vertices=int(len(m.vertices)), faces=int(len(m.faces)), height_m=round(float(hi[1] - lo[1]), 3))
    except Exception as e:  # pragma: no cover - bundled files are fine
        info["error"] = str(e)
    info["description"] = ("MakeHuman HM08 base mesh (CC0), the default mannequin" if name == "default"
                           else f"bundled mesh {path.name}")
    return info


def _queue_demo(queue: JobQueue, settings: Settings) -> None:
    name = settings.demo
    path = bundled_patterns().get(name)
    if path is None:
        log.error("--demo %s: no such bundled pattern", name)
        return
    store = getattr(queue, "store", None)
    pattern = json.loads(path.read_text())
    title = pattern_name(pattern, name)
    if store is not None and store.find_active(title) is not None:
        log.info("demo job %r already in the data directory", title)
        return
    try:
        rec = queue.submit(title, pattern, stored_options(JobOptions()))
        log.info("demo job %s queued: %s (view at /view/%s/)", rec.id, title, rec.id)
    except QueueFull:
        log.warning("demo job not queued: the queue is full")


# ---------------------------------------------------------------------------------------- proxy
async def proxy_viewer(ws: WebSocket, job_id: str, queue: JobQueue, viewers: ViewerManager) -> None:
    """Forward a browser's websocket to the job's viser server (same subprotocol, both ways)."""
    import websockets
    from websockets.asyncio.client import connect

    if queue.get(job_id) is None:
        await ws.close(code=4404, reason=f"no job {job_id}")
        return
    offered = ws.scope.get("subprotocols") or []
    proto = next((p for p in offered if p.startswith("viser-v")), None)
    viewer = await run_in_threadpool(viewers.open, job_id)
    try:
        upstream = await connect(f"ws://127.0.0.1:{viewer.port}", subprotocols=[proto] if proto else None,
                                 additional_headers={PROXY_HEADER: PROXY_KEY},
                                 max_size=None, compression=None, open_timeout=10, ping_interval=None,
                                 max_queue=4)
    except Exception as e:
        log.warning("viewer %s: cannot reach its viser server: %s", job_id, e)
        await ws.close(code=1011)
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def browser_to_viser():
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if msg.get("bytes") is not None:
                await upstream.send(msg["bytes"])
            elif msg.get("text") is not None:
                await upstream.send(msg["text"])

    async def viser_to_browser():
        async for m in upstream:
            if isinstance(m, bytes):
                await ws.send_bytes(m)
            else:
                await ws.send_text(m)

    tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
    try:
        done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in pending:
            t.cancel()
        for t in done:
            exc = t.exception()
            if exc is not None and not isinstance(exc, (websockets.ConnectionClosed, RuntimeError)):
                log.debug("viewer %s proxy: %r", job_id, exc)
    finally:
        await upstream.close()
        code = upstream.close_code or 1000
        try:
            await ws.close(code=code if code in (1000, 1001, 1002, 1011) else 1000)
        except Exception:
            pass
