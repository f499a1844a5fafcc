"""Job options (the API's schema), generated from the engine's option declarations (engine.options),
and their translation into engine options.

JobOptions = the service's own fields (which body, the job's wall-time cap, a display name) plus
every engine option except those the service sets itself (SERVER_SET), with the caps a public
service imposes (CAPS). GET /api/options serves option_records(): the same fields, one record each,
from which the page builds its "More options" form. Adding an engine option adds it to the CLI, to
this schema, to its 422 messages and to the page, with the same bounds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

from pydantic import BaseModel, ConfigDict, Field

from engine.body import DEFAULT_BODY
from engine.assemble import AssembleOptions
from engine.options import describe, options_from_flat, rest_model

BODIES_DIR = DEFAULT_BODY.parent
UPLOAD = "upload"
NONE = "none"
# engine options the service sets itself: the body (a bundled name or an upload, not a path), the
# particle cap and the wall-time cap (Settings; a job may ask for a lower cap: wall_time_cap_s), the
# numba threads (one per job slot)
SERVER_SET = frozenset({"body", "max_particles", "threads", "wall_cap_s"})
# tighter bounds of one job on this service: simulated time (the engine allows up to an hour), and the
# steps between checks (a cancel, a pause or the wall-time cap waits for the chunk's end)
CAPS = {"sew_time_max": 60.0, "drape_time_max": 120.0, "chunk": 1024}
MAX_WALL_S = 7 * 24 * 3600.0


def bundled_bodies() -> dict[str, Path]:
    """Bundled body meshes by name: "default" is the MakeHuman CC0 mannequin."""
    out = {"default": DEFAULT_BODY}
    for p in sorted(BODIES_DIR.glob("*.obj")):
        if p != DEFAULT_BODY:
            out[p.stem] = p
    return out


class ServiceFields(BaseModel):
    """The job's fields that are the service's, not the engine's (they come first in JobOptions)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # 1e309, "inf", NaN: 422, not a job

    body: str = Field("default", max_length=200, description='a bundled body name (GET /api/bodies), "none" (free '
                                                             'space), or "upload" (the mesh sent in the multipart '
                                                             'field `body_mesh`)',
                      json_schema_extra={"group": "job", "unit": ""})
    wall_time_cap_s: Optional[float] = Field(None, gt=0, le=MAX_WALL_S,
                                             description="wall-time cap of this job (at most the server's cap)",
                                             json_schema_extra={"group": "job", "unit": "s", "none": "the server's cap"})
    name: Optional[str] = Field(None, max_length=120, description="display name",
                                json_schema_extra={"group": "job", "unit": "", "none": "the pattern's name"})


JobOptions = rest_model("JobOptions", exclude=SERVER_SET, caps=CAPS, base=ServiceFields, module=__name__)
JobOptions.__doc__ = "How to assemble a pattern. Every field is optional (left out: the engine's default)."
SERVICE_FIELDS = tuple(ServiceFields.model_fields)
ENGINE_FIELDS = tuple(k for k in JobOptions.model_fields if k not in ServiceFields.model_fields)


def option_fields() -> list[str]:
    return list(JobOptions.model_fields)


def _service_record(name: str) -> dict:
    """The record of one of the service's own fields, in engine.options.describe()'s form."""
    f = ServiceFields.model_fields[name]
    lo = hi = None
    lo_open = hi_open = False
    for c in f.metadata:
        for attr, is_lo, open_ in (("gt", True, True), ("ge", True, False), ("lt", False, True), ("le", False, False)):
            v = getattr(c, attr, None)
            if v is not None:
                if is_lo:
                    lo, lo_open = v, open_
                else:
                    hi, hi_open = v, open_
    extra = f.json_schema_extra or {}
    typ = "float" if name == "wall_time_cap_s" else "str"
    bounds = ""
    if hi is not None:
        bounds = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}" + (
            f" {extra['unit']}" if extra.get("unit") else "")
    return {"name": name, "group": extra.get("group", "job"), "type": typ, "optional": f.default is None,
            "default": f.default, "unit": extra.get("unit", ""), "lo": lo, "hi": hi, "lo_open": lo_open,
            "hi_open": hi_open, "choices": [], "none": extra.get("none", ""), "help": f.description or "",
            "bounds": bounds}


def option_records() -> list[dict]:
    """One record per JobOptions field, in schema order (engine.options.describe() with this service's
    caps for the engine's options): what GET /api/options serves and the page builds its form from."""
    engine = {d["name"]: d for d in describe(CAPS)}
    return [_service_record(k) if k in ServiceFields.model_fields else engine[k] for k in JobOptions.model_fields]


def bounds_of(name: str) -> str:
    """The bounds of a JobOptions field with its unit ('(0, 60] s'), '' if it has none."""
    rec = next((r for r in option_records() if r["name"] == name), None)
    return rec["bounds"] if rec else ""


def stored_options(opts: Any) -> dict:
    """What a job keeps of its JobOptions: the fields the request gave, and the body it runs on (left
    out, an engine option keeps the engine's default, a cap the server's)."""
    return {"body": opts.body, **opts.model_dump(exclude_unset=True)}


def engine_options(options: dict, *, body: str, max_particles: int, sew_time_max: Optional[float] = None,
                   drape_time_max: Optional[float] = None) -> AssembleOptions:
    """AssembleOptions of a job: its engine options (engine.options.options_from_flat), the body and
    particle cap the service sets, and the service's default simulated-time caps where the job gave
    none (a drape cap below the engine's minimum draping time lowers that minimum too)."""
    flat = {k: v for k, v in JobOptions(**options).model_dump(exclude_unset=True).items() if k in ENGINE_FIELDS}
    if sew_time_max is not None:
        flat.setdefault("sew_time_max", sew_time_max)
    if drape_time_max is not None:
        flat.setdefault("drape_time_max", drape_time_max)
    if "drape_time_max" in flat and "drape_time_min" not in flat:
        flat["drape_time_min"] = min(AssembleOptions().sim.drape_time_min, flat["drape_time_max"])
    return options_from_flat({**flat, "body": body, "max_particles": max_particles})
