"""engine.assemble: the on_prepared hook hands the run's own Model (and Body) out before the run."""

from __future__ import annotations

from conftest import two_rects
from engine.assemble import AssembleOptions, assemble
from engine.simulate import SimOptions


def test_on_prepared_is_called_once_with_the_model_the_run_uses():
    calls: list[tuple] = []
    progress_before_prepared: list[bool] = []

    def on_progress(p) -> None:
        progress_before_prepared.append(not calls)

    opt = AssembleOptions(body="none", sim=SimOptions(sew_time_max=0.05, drape_time_max=0.05, drape_time_min=0.05))
    asm = assemble(two_rects(10, 10, 2.0), opt, progress=on_progress,
                   on_prepared=lambda model, body: calls.append((model, body)))
    assert len(calls) == 1
    model, body = calls[0]
    assert model is asm.model and body is asm.body is None
    assert asm.result.x.shape[0] == model.H * model.W  # the run simulated this very model
    assert progress_before_prepared and not any(progress_before_prepared)  # every frame came after it
