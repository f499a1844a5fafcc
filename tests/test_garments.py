"""Every bundled garment assembles on the default mannequin: converged, seams closed to length,
nothing inside the body. (The pictures of these results were looked at; see README.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from engine.assemble import AssembleOptions, assemble

PATTERNS = sorted((Path(__file__).resolve().parent.parent / "patterns").glob("*.json"))


@pytest.mark.parametrize("path", PATTERNS, ids=[p.stem for p in PATTERNS])
def test_bundled_garment_assembles(path, tmp_path):
    res = assemble(path, AssembleOptions(body="default"))
    m = res.metrics
    assert m["converged"], m["stop_reason"]
    assert m["seam_gap_max_mm"] <= 1.0
    assert m["seam_length_error_max"] <= 0.01
    assert m["penetrating_particles"] == 0
    assert m["backoffs"] == 0
    assert np.isfinite(res.result.x).all()
    out = res.export(tmp_path / f"{path.stem}.glb")
    assert out.stat().st_size > 1000
