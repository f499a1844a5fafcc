"""The public engine API: pattern in, assembled garment (mesh, metrics) out.

`assemble()` is what the CLI and the server call; everything else in the engine is reachable
from here. Stages: validate -> build_model -> load_body -> simulate -> tension -> mesh, metrics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Union

import numpy as np

from .body import Body, load_body
from .model import Model, build_model
from .options import AssembleOptions
from .geom import PatternGeom
from .pattern import load_pattern
from .simulate import Progress, SimResult, simulate


@dataclass
class Assembly:
    model: Model
    body: Optional[Body]
    result: SimResult
    metrics: dict[str, Any]
    strain: np.ndarray  # per grid particle, scalar tension strain (largest principal)
    colors: tuple[np.ndarray, np.ndarray]  # sRGB uint8: per grid particle, per embedded point
    export_mode: str = "welded"  # "welded" or "pieces" (engine.export.garment_mesh)

    def mesh(self):
        from .export import garment_mesh
        return garment_mesh(self.model, self.result.x, self.result.xe, self.colors, export=self.export_mode)

    def export(self, path: Union[str, Path]) -> Path:
        from .export import export_mesh
        path = Path(path)
        export_mesh(self.mesh(), path)
        return path


def prepare(pattern: Union[str, bytes, Path, dict], opt: AssembleOptions) -> tuple[Model, Optional[Body]]:
    """Validate and compile (raises PatternError / SeamError / ValueError with clear messages)."""
    _, model, body = prepare_geom(pattern, opt)
    return model, body


def prepare_geom(pattern: Union[str, bytes, Path, dict], opt: AssembleOptions
                 ) -> tuple[PatternGeom, Model, Optional[Body]]:
    """prepare, and the validated geometry it built the Model from (coarse-to-fine builds a second
    Model from it)."""
    body = None
    if opt.fit_body:
        from .garmentcode_fit import fit_source
        body = load_body(opt.body)
        pattern = fit_source(pattern, body)
    geom = load_pattern(pattern, max_particles=opt.max_particles,
                        cell_override_m=opt.cell_cm / 100 if opt.cell_cm else None,
                        fabric_override=opt.fabric)
    if body is None:
        body = load_body(opt.body)
    if opt.ring_fit and body is not None:
        from .ringfit import fit_rings
        geom = fit_rings(geom, body, opt.sim.skin, opt.sim.seam_strain_cap, opt.ring_fit_all)
    model = build_model(geom, join=opt.join, retie_corners=opt.retie_corners)
    return geom, model, body


def assemble(pattern: Union[str, bytes, Path, dict], opt: Optional[AssembleOptions] = None,
             progress: Optional[Callable[[Progress], None]] = None,
             should_stop: Optional[Callable[[], bool]] = None, progress_every_s: float = 1 / 30,
             on_prepared: Optional[Callable[[Model, Optional[Body]], None]] = None,
             out_of_time: Optional[Callable[[], str]] = None) -> Assembly:
    """Sew and drape a pattern; returns the model, the final state, tension and metrics.

    A wall-time cap (opt.sim.wall_cap_s, or the caller's limit: out_of_time() returns its name once
    reached, "" before) ends the run with the metrics of where it stopped (converged false,
    stop_reason "<the limit> reached at t = ...").

    on_prepared(model, body) is called once, after the build and before the run: a live view shows
    the mannequin and draws the garment from the very Model the run uses (nothing built twice).
    """
    from .metrics import compute_metrics
    from .tension import particle_tension, tension_colors
    opt = opt or AssembleOptions()
    from .export import EXPORT_MODES
    if opt.export not in EXPORT_MODES:
        raise ValueError(f"export must be one of {', '.join(EXPORT_MODES)}, not {opt.export!r}")
    t0 = time.perf_counter()
    geom, model, body = prepare_geom(pattern, opt)
    t_prep = time.perf_counter() - t0
    if on_prepared is not None:
        on_prepared(model, body)
    from .simulate import warm_up
    compile_s = warm_up()
    from .ringfit import sew_options
    sim = sew_options(geom, opt.sim)  # a garment moved to where its ring fits is held there while sewing
    if opt.coarse_to_fine:
        from .multilevel import simulate_coarse_to_fine
        result = simulate_coarse_to_fine(geom, model, body, sim, seed=opt.seed, progress=progress,
                                         should_stop=should_stop, progress_every_s=progress_every_s,
                                         out_of_time=out_of_time)
    else:
        result = simulate(model, body, sim, progress=progress, should_stop=should_stop,
                          progress_every_s=progress_every_s, state=model.state(opt.seed), out_of_time=out_of_time)
    strain = particle_tension(model, result.x).tension
    colors = tension_colors(model, result.x, result.xe)
    metrics = compute_metrics(model, result, body, compile_s=compile_s,
                              skin=opt.sim.skin if result.skin is None else result.skin)
    metrics["prepare_s"] = t_prep
    return Assembly(model=model, body=body, result=result, metrics=metrics, strain=strain, colors=colors,
                    export_mode=opt.export)
