"""Validation before a job is queued: the pattern (engine.pattern.check_pattern, the very list
`seamsim validate` prints), the options and an uploaded body mesh. Every problem names the form
field at fault, so the browser page can show it next to that field."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from engine.pattern import PatternError, PatternGeom, Problem, check_pattern, read_pattern_json

from .options import NONE, UPLOAD, JobOptions, bundled_bodies


def problem(level: str, where: str, message: str, field_name: str) -> dict:
    return {"level": level, "where": where, "message": message, "text": f"{level}: {where}: {message}",
            "field": field_name}


def _field_of(p: Problem, opts: Optional[JobOptions]) -> str:
    if p.where.startswith("options fabric"):
        return "fabric"
    if opts is not None and opts.cell_cm is not None and (
            p.where.endswith("cell_size") or (p.where == "pattern" and "particles" in p.message)):
        return "cell_cm"
    if opts is not None and opts.fabric is not None and p.where.endswith(" fabric"):
        return "fabric"
    return "pattern"


def from_problem(p: Problem, opts: Optional[JobOptions] = None) -> dict:
    return problem(p.level, p.where, p.message, _field_of(p, opts))


@dataclass
class Checked:
    pattern: Optional[dict] = None  # the parsed pattern (stored with the job)
    geom: Optional[PatternGeom] = None
    problems: list[dict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not any(p["level"] == "error" for p in self.problems)

    def summary(self) -> Optional[str]:
        return self.geom.summary() if self.geom is not None else None


@dataclass
class Verdict:
    """What the API needs from a validation (plain data: it comes back from the validation process)."""

    pattern: Optional[dict] = None
    problems: list[dict] = field(default_factory=list)
    summary: Optional[str] = None
    particles_estimate: Optional[int] = None

    @property
    def ok(self) -> bool:
        return not any(p["level"] == "error" for p in self.problems)


def check_body_mesh(path: Path, label: str) -> list[dict]:
    """The checks engine.body applies to a mesh, without building its distance field."""
    from engine.body import MAX_EXTENT, is_watertight, read_mesh

    try:
        V, F = read_mesh(path)
    except ValueError as e:
        return [problem("error", "body_mesh", str(e).replace(str(path), label), "body_mesh")]
    where = "body_mesh"
    if not np.all(np.isfinite(V)):
        return [problem("error", where, f"{label} has non-finite vertex coordinates", "body_mesh")]
    extent = float((V.max(0) - V.min(0)).max())
    if extent > MAX_EXTENT:
        return [problem("error", where, f"{label} is {extent:.3g} m across (> {MAX_EXTENT:g} m): it must be in "
                                        "metres", "body_mesh")]
    if extent <= 0:
        return [problem("error", where, f"{label} is degenerate (zero size)", "body_mesh")]
    if not is_watertight(F):
        return [problem("warning", where, f"{label} is not watertight: inside/outside signs come from the "
                                          "winding number and may be unreliable near holes", "body_mesh")]
    return []


def check_submission(pattern_source: Any, opts: Optional[JobOptions], *, max_particles: int,
                     body_mesh: Optional[Path] = None, body_mesh_label: str = "body mesh") -> Checked:
    """Everything that can be checked before a job runs. opts None: options already failed."""
    out = Checked()
    try:
        out.pattern = read_pattern_json(pattern_source)
    except PatternError as e:
        out.problems += [from_problem(p, opts) for p in e.problems]
        return out
    if opts is not None:
        bodies = bundled_bodies()
        if opts.body == UPLOAD:
            if body_mesh is None:
                out.problems.append(problem("error", "options body", 'body "upload" needs a mesh file in the '
                                            "field body_mesh", "body_mesh"))
            else:
                out.problems += check_body_mesh(body_mesh, body_mesh_label)
        elif opts.body != NONE and opts.body not in bodies:
            out.problems.append(problem("error", "options body", f"unknown body {opts.body!r}; choose one of "
                                        f"{', '.join([*bodies, NONE, UPLOAD])}", "body"))
        elif body_mesh is not None:
            out.problems.append(problem("error", "options body", f"a body mesh was uploaded but body is "
                                        f"{opts.body!r}: set body to \"upload\" to use it", "body"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        geom, probs = check_pattern(out.pattern, max_particles=max_particles,
                                    cell_override_m=opts.cell_cm / 100 if opts and opts.cell_cm else None,
                                    fabric_override=opts.fabric if opts else None)
    out.problems += [from_problem(p, opts) for p in probs]
    out.geom = geom
    return out


def check_light(pattern_source: Any, opts: Optional[JobOptions], max_particles: int,
                body_mesh: Optional[Path] = None, body_mesh_label: str = "body mesh") -> dict:
    """check_submission reduced to plain data (what crosses back from the validation process):
    the parsed pattern, the problems, the summary and the particle estimate."""
    from engine.pattern import estimate_particles
    c = check_submission(pattern_source, opts, max_particles=max_particles, body_mesh=body_mesh,
                         body_mesh_label=body_mesh_label)
    return {"pattern": c.pattern, "problems": c.problems, "summary": c.summary(),
            "particles_estimate": estimate_particles(c.geom.pieces) if c.geom is not None else None}


def pattern_name(pattern: Optional[dict], fallback: str = "pattern") -> str:
    if isinstance(pattern, dict) and isinstance(pattern.get("name"), str) and pattern["name"].strip():
        return pattern["name"].strip()
    return fallback
