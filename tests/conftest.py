"""Shared helpers for the pattern / geometry / discretisation / seam / model tests.

Patterns are built as plain dicts in centimetres (the file format), then validated with
engine.pattern.check_pattern. Hypothesis runs derandomized (fixed examples, no database), so every
run tests the same cases (the "seamsim" profile, loaded here).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

try:
    from hypothesis import HealthCheck, Phase, settings
    from hypothesis import strategies as st
except ImportError:  # hypothesis is in the test extra; the property tests import it themselves
    st = None
else:
    # no shrink phase: a failing geometric example can take minutes to shrink; the failing example
    # is printed as generated (and is the same on every run)
    settings.register_profile(
        "seamsim", derandomize=True, deadline=None, database=None, print_blob=True,
        phases=(Phase.explicit, Phase.reuse, Phase.generate),
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large])
    settings.load_profile("seamsim")

ROOT = Path(__file__).resolve().parent.parent
PATTERNS_DIR = ROOT / "patterns"


# ------------------------------------------------------------------------------------------------
# pattern dicts (units: cm unless given)

def rect(name: str, w: float = 40.0, h: float = 60.0, x0: float = 0.0, y0: float = 0.0, **kw) -> dict:
    """A w x h rectangle piece, vertices 0:(x0,y0) 1:(x0+w,y0) 2:(x0+w,y0+h) 3:(x0,y0+h)."""
    return {"name": name, "outline": [[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]], **kw}


def side(piece: str, frm: int, to: int, d: str = "+") -> dict:
    return {"piece": piece, "from": frm, "to": to, "dir": d}


def seam(name: str, a: dict, b: dict) -> dict:
    return {"name": name, "a": a, "b": b}


def pattern(pieces, seams=(), units: str = "cm", **kw) -> dict:
    return {"format": "seamsim-pattern/1", "units": units, "pieces": list(pieces), "seams": list(seams), **kw}


def two_rects(w: float = 40.0, h: float = 60.0, cell: float = 1.0, **kw) -> dict:
    """Front and back rectangles sewn along one side: front right edge 1->2 to back left edge 0->3 (dir "-")."""
    return pattern([rect("front", w, h), rect("back", w, h)],
                   [seam("side", side("front", 1, 2, "+"), side("back", 0, 3, "-"))], cell_size=cell, **kw)


def geom_of(data: dict, **kw):
    """check_pattern that insists on success (and returns the PatternGeom)."""
    from engine.pattern import check_pattern

    g, probs = check_pattern(data, **kw)
    errors = [str(p) for p in probs if p.level == "error"]
    assert g is not None and not errors, errors
    return g


def errors_of(data, **kw) -> list[str]:
    from engine.pattern import check_pattern

    g, probs = check_pattern(data, **kw)
    errs = [str(p) for p in probs if p.level == "error"]
    assert g is None and errs, f"expected errors, got {[str(p) for p in probs]}"
    return errs


def star_outline(radii, gaps, phase: float = 0.0, ccw: bool = True) -> list[list[float]]:
    """A star-shaped (hence simple) polygon about the origin: vertex k at radius radii[k]."""
    g = np.asarray(gaps, dtype=float)
    ang = phase + 2 * math.pi * np.concatenate([[0.0], np.cumsum(g[:-1])]) / g.sum()
    pts = [[float(r * math.cos(a)), float(r * math.sin(a))] for r, a in zip(radii, ang)]
    return pts if ccw else pts[::-1]


def exact_outline_dense(piece: dict, unit: float = 0.01, per_curve: int = 2000) -> np.ndarray:
    """The designed outline in metres as a dense closed polyline: straight edges exact, Bezier
    edges sampled `per_curve` times (Bernstein form, independent of engine.geometry)."""
    v = np.asarray(piece["outline"], dtype=float) * unit
    curves = {c["edge"]: np.asarray(c["control"], dtype=float) * unit for c in piece.get("curves", [])}
    n = len(v)
    out = []
    for k in range(n):
        a, b = v[k], v[(k + 1) % n]
        if k in curves:
            c = curves[k]
            t = np.linspace(0, 1, per_curve, endpoint=False)[:, None]
            if len(c) == 1:
                p = (1 - t) ** 2 * a + 2 * (1 - t) * t * c[0] + t ** 2 * b
            else:
                p = (1 - t) ** 3 * a + 3 * (1 - t) ** 2 * t * c[0] + 3 * (1 - t) * t ** 2 * c[1] + t ** 3 * b
            out.append(p)
        else:
            out.append(a[None])
    pts = np.vstack(out)
    return np.vstack([pts, pts[:1]])


if st is not None:
    @st.composite
    def star_pieces(draw, name: str = "p", n_min: int = 3, n_max: int = 8, r_min: float = 14.0,
                    r_max: float = 30.0, curves: bool = False) -> dict:
        """A random star-shaped piece (cm), random orientation, grain, optional quadratic curves."""
        n = draw(st.integers(n_min, n_max))
        radii = draw(st.lists(st.floats(r_min, r_max), min_size=n, max_size=n))
        gaps = draw(st.lists(st.floats(0.5, 1.0), min_size=n, max_size=n))
        phase = draw(st.floats(0.0, 2 * math.pi))
        ccw = draw(st.booleans())
        pc = {"name": name, "outline": star_outline(radii, gaps, phase, ccw),
              "grain_deg": draw(st.floats(-180.0, 180.0))}
        if curves:
            cs = []
            v = np.asarray(pc["outline"])
            for k in range(n):
                if draw(st.booleans()):
                    a, b = v[k], v[(k + 1) % n]
                    mid, d = (a + b) / 2, b - a
                    nrm = np.array([d[1], -d[0]])
                    off = draw(st.floats(-0.25, 0.25))
                    cs.append({"edge": k, "kind": "quadratic", "control": [list(map(float, mid + off * nrm))]})
            pc["curves"] = cs
        return pc


@pytest.fixture
def two_rect_geom():
    return geom_of(two_rects())
