"""Job options (the API's schema) and their translation into engine options."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field

from engine.body import DEFAULT_BODY
from engine.pattern import MAX_CELL_M, MIN_CELL_M

BODIES_DIR = DEFAULT_BODY.parent
UPLOAD = "upload"
NONE = "none"


def bundled_bodies() -> dict[str, Path]:
    """Bundled body meshes by name: "default" is the MakeHuman CC0 mannequin."""
    out = {"default": DEFAULT_BODY}
    for p in sorted(BODIES_DIR.glob("*.obj")):
        if p != DEFAULT_BODY:
            out[p.stem] = p
    return out


class JobOptions(BaseModel):
    """How to assemble a pattern. Every field is optional."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)  # 1e309, "inf", NaN: 422, not a job

    body: str = Field("default", max_length=200, description='a bundled body name (GET /api/bodies), "none" (free space), or '
                                             '"upload" (the mesh sent in the multipart field `body_mesh`)')
    fabric: Optional[str] = Field(None, max_length=200, description="override every piece's fabric with this preset "
                                                    "(GET /api/fabrics); default: the pattern's own")
    cell_cm: Optional[float] = Field(None, ge=MIN_CELL_M * 100, le=MAX_CELL_M * 100,
                                     description="override every piece's grid cell size, cm")
    join: Literal["bonding", "naive"] = Field("bonding", description="seam join: bonding particles (the method) "
                                                                     "or naive (nearest grid particles)")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seeded jitter of the start positions (0: none)")
    sew_time_max: Optional[float] = Field(None, gt=0, le=60, description="cap on simulated sewing time, s")
    drape_time_max: Optional[float] = Field(None, gt=0, le=120, description="cap on simulated draping time, s")
    wall_time_cap_s: Optional[float] = Field(None, gt=0, le=7 * 24 * 3600.0,
                                             description="wall-time cap of this job, s (at most the server's cap)")
    name: Optional[str] = Field(None, max_length=120, description="display name (default: the pattern's name)")


def option_fields() -> list[str]:
    return list(JobOptions.model_fields)
