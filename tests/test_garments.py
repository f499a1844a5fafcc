"""Every bundled garment assembles on the default mannequin: converged, seams closed to length,
nothing inside the body.

The tube and the T-shirt run in `make test` (~8 s of simulation each on one core). The cotton
garments need a step of ~39 us (cotton is ~40x stiffer than the T-shirt's interlock) and do not
all meet the bars yet: the dress converges in ~45 s with a seam length error of 1.01 %, the skirt's
front dart tips and the trousers' waist ends of the outseams stay open (README "Status"). They are
marked `slow` and run with `make test-all`, so their numbers are checked, not hidden (issue
"Sew and drape" stays open).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from engine.assemble import AssembleOptions, assemble

PATTERNS = {p.stem: p for p in sorted((Path(__file__).resolve().parent.parent / "patterns").glob("*.json"))}
FAST = {"tube", "tshirt"}


def _check(name: str, tmp_path: Path) -> None:
    res = assemble(PATTERNS[name], AssembleOptions(body="default"))
    m = res.metrics
    assert m["converged"], m["stop_reason"]
    assert m["seam_gap_max_mm"] <= 1.0
    assert m["seam_length_error_max"] <= 0.01
    assert m["penetrating_particles"] == 0
    assert m["backoffs"] == 0
    assert np.isfinite(res.result.x).all()
    out = res.export(tmp_path / f"{name}.glb")
    assert out.stat().st_size > 1000


@pytest.mark.parametrize("name", sorted(FAST))
def test_bundled_garment_assembles(name, tmp_path):
    _check(name, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(PATTERNS) - FAST))
def test_bundled_garment_assembles_slow(name, tmp_path):
    _check(name, tmp_path)
