"""engine.metrics: the run metrics dict (keys, JSON, definitions at rest and under known deformations)."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from engine import metrics as M
from engine import tension as T
from engine.model import build_model
from engine.pattern import load_pattern

REQUIRED = ["particles", "links", "seams", "bonding_particles", "steps", "dt", "sim_time_s", "wall_s", "compile_s",
            "converged", "stop_reason", "seam_gap_max_mm", "seam_gap_mean_mm", "seam_length_error_max",
            "outline_deviation_max_mm", "penetration_max_mm", "penetrating_particles", "strain_p50", "strain_p95",
            "strain_max", "energy_final_j", "passes", "backoffs", "warnings", "body_field",
            "self_crossings", "welded_seams", "seam_length_body_stretch_max", "seam_length_offset_max",
            "seam_length_error_sewing_max", "seam_length_fold_max", "seam_length_fit_min"]
CELL_CM = 1.0


def _pattern(slant: float = 5.0, gap_cm: float = 10.0) -> dict:
    """Two pieces side by side, a's slanted right edge parallel to b's slanted left edge, gap_cm
    apart along x, sewn along those edges."""
    a = {"name": "a", "outline": [[0, 0], [20, 0], [20 + slant, 30], [0, 30]]}
    b = {"name": "b", "outline": [[0, 0], [20, 0], [20, 30], [slant, 30]],
         "placement": {"translation": [20 + gap_cm, 0, 0]}}
    return {"units": "cm", "cell_size": CELL_CM, "pieces": [a, b],
            "seams": [{"name": "side", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}]}


@pytest.fixture(scope="module")
def models():
    g = load_pattern(_pattern())
    return {j: build_model(g, j) for j in ("bonding", "naive")}


@pytest.mark.parametrize("join", ["bonding", "naive"])
def test_keys_and_json(models, join):
    m = models[join]
    d = M.compute_metrics(m, M.rest_result(m), wall_s=1.5, compile_s=0.25)
    for k in REQUIRED:
        assert k in d, k
    s = json.dumps(d, allow_nan=False)
    assert json.loads(s) == d
    assert d["particles"] == m.n_particles
    assert d["links"] == m.link_count()["total"]
    assert d["seams"] == 1
    assert d["bonding_particles"] == int((m.pts.seam >= 0).sum()) == 2 * int(m.pts.seam_n[0])
    assert d["wall_s"] == 1.5 and d["compile_s"] == 0.25
    assert d["steps"] == 0 and d["penetrating_particles"] == 0 and d["penetration_max_mm"] == 0.0
    assert d["strain_max"] < 1e-12 and d["energy_final_j"] == 0.0


@pytest.mark.parametrize("join", ["bonding", "naive"])
def test_seam_gap_at_rest_is_the_initial_distance(models, join):
    m = models[join]
    d = M.compute_metrics(m, M.rest_result(m))
    gap = np.linalg.norm(m.emb_x0[m.pts.pair_a] - m.emb_x0[m.pts.pair_b], axis=1)
    assert d["seam_gap_max_mm"] == pytest.approx(gap.max() * 1e3, rel=1e-12)
    assert d["seam_gap_mean_mm"] == pytest.approx(gap.mean() * 1e3, rel=1e-12)
    if join == "bonding":  # the sewn edges are parallel, 10 cm apart along x
        assert np.allclose(gap, 0.10, atol=1e-9)
    else:  # the staircase particles are up to a cell off the outline
        assert np.abs(gap - 0.10).max() < 2 * CELL_CM / 100


def test_outline_deviation_bonding_vs_naive(models):
    b = CELL_CM / 100
    dev = {j: M.compute_metrics(m, M.rest_result(m)) for j, m in models.items()}
    assert dev["bonding"]["outline_deviation_max_mm"] < 1e-6
    assert dev["bonding"]["outline_spacing_error_max_mm"] < 1e-6
    # naive: the seam's outline points are the staircase's grid particles
    assert dev["naive"]["outline_deviation_seam_max_mm"] > 0.1 * b * 1e3
    assert dev["naive"]["outline_deviation_max_mm"] > 0.1 * b * 1e3
    assert dev["naive"]["outline_deviation_hem_max_mm"] < 1e-6  # hem points stay embedded
    assert dev["naive"]["outline_deviation_max_mm"] < 1.5 * b * 1e3


def test_outline_deviation_grows_with_distortion(models):
    m = models["bonding"]
    x = m.x0.reshape(-1, 3).copy()
    x[:, 1] *= 1.05
    res = SimpleNamespace(x=x, xe=T.embedded_values(m, x))
    d = M.compute_metrics(m, res)
    # every structural link along the warp is stretched 5 %, none along the weft
    assert d["strain_max"] == pytest.approx(0.05, rel=1e-9)
    assert d["strain_p95"] == pytest.approx(0.05, rel=1e-9)
    assert d["strain_p50"] < 0.05  # about half the links are weft links (0)
    # a distance of up to 1.5 b along the warp changes by up to 5 %
    assert 0.01 * CELL_CM * 10 < d["outline_deviation_max_mm"] <= 0.05 * 1.5 * CELL_CM * 10 + 1e-9
    assert d["converged"] is False and d["passes"] == []


def test_seam_length_error_when_sewn(models):
    m = models["bonding"]
    # move piece b onto piece a so that every bonding pair coincides
    x = m.x0.reshape(-1, 3).copy()
    xe = m.emb_x0.copy()
    pid = m.piece_id.reshape(-1)
    shift = xe[m.pts.pair_a[0]] - xe[m.pts.pair_b[0]]
    x[pid == 1] += shift
    xe[m.pts.piece == 1] += shift
    d = M.compute_metrics(m, SimpleNamespace(x=x, xe=xe))
    assert d["seam_gap_max_mm"] < 1e-9
    assert d["seam_length_error_max"] < 1e-9  # the midpoints run along the designed seam of length l_s


def test_penetration_with_a_body(models, tmp_path, monkeypatch):
    from engine.body import body_from_arrays

    monkeypatch.setenv("SEAMSIM_CACHE_DIR", str(tmp_path))
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    box.apply_translation((0.1, 0.15, 0.0))  # straddles piece a (x 0..0.2, y 0..0.3, z = 0)
    body = body_from_arrays(box.vertices, box.faces, name="box", spacing=0.01, use_cache=False)
    m = models["bonding"]
    d = M.compute_metrics(m, M.rest_result(m), body)
    assert d["body_field"]["sign_disagreements"] == 0 and d["body_field"]["lipschitz"] < 3.0
    assert d["warnings"] == []
    assert d["penetrating_particles"] > 50  # about 10 x 10 particles inside the box
    assert d["penetration_max_mm"] == pytest.approx(50.0, abs=5.0)  # half the box
    assert math.isfinite(d["penetration_tol_mm"])


def _rotate_about(p: np.ndarray, a: np.ndarray, axis: np.ndarray, deg: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    t = math.radians(deg)
    q = p - a
    return a + q * math.cos(t) + np.cross(k, q) * math.sin(t) + np.outer(q @ k, k) * (1 - math.cos(t))


def test_self_crossings_of_the_welded_mesh(models):
    m = models["bonding"]
    x = m.x0.reshape(-1, 3).copy()
    pid = m.piece_id.reshape(-1)
    xe0 = m.emb_x0
    x[pid == 1] += xe0[m.pts.pair_a[0]] - xe0[m.pts.pair_b[0]]  # b sewn onto a: one flat sheet
    xe = T.embedded_values(m, x)
    d = M.compute_metrics(m, SimpleNamespace(x=x, xe=xe))
    assert d["self_crossings"] == 0 and d["welded_seams"] == 1
    # fold b over a about the seam (170 deg: b above a, touching it only along the seam)
    a0, a1 = xe[m.pts.pair_a[0]], xe[m.pts.pair_a[-1]]
    xf = x.copy()
    xf[pid == 1] = _rotate_about(x[pid == 1], a0, a1 - a0, 170.0)
    d = M.compute_metrics(m, SimpleNamespace(x=xf, xe=T.embedded_values(m, xf)))
    assert d["self_crossings"] == 0 and d["welded_seams"] == 1
    # push b's far half 4 cm towards a (1.7-3.5 cm above it), through a: its edges now cross a's triangles
    xa = x[pid == 0]
    n = np.cross(xa[1] - xa[0], a1 - a0)
    n /= np.linalg.norm(n)
    up = np.sign(np.median((xf[pid == 1] - a0) @ n))
    far = (pid == 1) & (np.linalg.norm(np.cross(xf - a0, (a1 - a0) / np.linalg.norm(a1 - a0)), axis=1) > 0.1)
    xf[far] -= 0.04 * up * n
    d = M.compute_metrics(m, SimpleNamespace(x=xf, xe=T.embedded_values(m, xf)))
    assert d["self_crossings"] > 10


def _on_arc(m, radius: float, arc: float) -> np.ndarray:
    """Embedded points with the 'side' seam's pairs (both sides) placed in order on a circle of
    `radius` round the origin in the x-y plane, spanning `arc` radians."""
    xe = m.emb_x0.copy()
    pts = m.pts
    o = np.argsort(pts.order[pts.pair_a], kind="stable")
    t = np.linspace(0.0, arc, len(o))
    p = radius * np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=1)
    xe[pts.pair_a[o]] = p
    xe[pts.pair_b[o]] = p
    return xe


def test_body_stretch_of_a_seam_line_round_a_sphere(models, tmp_path, monkeypatch):
    """The 30.4 cm 'side' seam laid round a 10 cm sphere 2 mm off its skin (skin 2 mm): wrapped over
    an arc whose chords on the sphere measure 1.03 l it is stretched 3 % by the body (the
    seam_line_body_parts definition, the sphere's field within 0.1 %) and named in a warning;
    over an arc of 0.97 l on the sphere it is not (0); lifted 2 cm off, nothing rests on the body.
    The offset's part (seam_line_body_parts) is the steps' length over the surface's: skin / R of it."""
    from engine.body import body_from_arrays

    monkeypatch.setenv("SEAMSIM_CACHE_DIR", str(tmp_path))
    R, skin = 0.1, 0.002
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=R)
    body = body_from_arrays(sphere.vertices, sphere.faces, name="sphere", spacing=0.008, use_cache=False)
    m = models["bonding"]
    ls = float(m.pts.seam_ls[0])
    n = int(m.pts.pair_seam.size)

    def arc_for(f: float) -> float:  # the arc whose n - 1 equal chords on the sphere sum to f * ls
        return 2 * (n - 1) * np.arcsin(f * ls / (2 * (n - 1) * R))

    st, _, names = M.seam_line_body_parts(m, _on_arc(m, R + skin, arc_for(1.03)), body, skin)
    assert names == ["side"] and st == pytest.approx([0.03], abs=1e-3)
    assert M.body_stretch_warnings(st, names)[0].startswith("seam line 'side' rests on the body along a path 3.0 %")
    st, _, _ = M.seam_line_body_parts(m, _on_arc(m, R + skin, arc_for(0.97)), body, skin)
    assert st == pytest.approx([0.0]) and M.body_stretch_warnings(st, names) == []
    st, _, _ = M.seam_line_body_parts(m, _on_arc(m, R + 0.02, arc_for(1.03)), body, skin)
    assert st == pytest.approx([0.0])
    # the offset's part: at R + skin the steps are (R + skin) / R x their length on the surface, so
    # the line gains 0.97 l x skin / R = 1.94 % (a 2 mm offset on a 10 cm radius) over the surface's;
    # the body's part of that line is 0 (it fits the surface); lifted off, neither part
    st, off, names = M.seam_line_body_parts(m, _on_arc(m, R + skin, arc_for(0.97)), body, skin)
    assert st == pytest.approx([0.0]) and off == pytest.approx([0.97 * skin / R], abs=1e-3) and names == ["side"]
    st, off, _ = M.seam_line_body_parts(m, _on_arc(m, R + skin, arc_for(1.03)), body, skin)
    assert st == pytest.approx([0.03], abs=1e-3) and off == pytest.approx([1.03 * skin / R], abs=1e-3)
    _, off, _ = M.seam_line_body_parts(m, _on_arc(m, R + 0.02, arc_for(1.03)), body, skin)
    assert off == pytest.approx([0.0])


def test_sewing_part_is_what_the_body_and_the_offset_leave():
    """seam_line_sewing_errors from a line's signed error e (the 'side' seam laid straight, L = f l)
    and given parts: a long line less its body and offset parts, never below 0; a short line whole."""
    from engine.seamlines import seam_lines
    m = build_model(load_pattern(_pattern()), "bonding")
    assert len(seam_lines(m)) == 1
    ls = float(m.pts.seam_ls[0])

    def straight(f: float) -> np.ndarray:
        xe = m.emb_x0.copy()
        o = np.argsort(m.pts.order[m.pts.pair_a], kind="stable")
        t = np.linspace(0.0, f * ls, len(o))[:, None] * np.array([[0.0, 1.0, 0.0]])
        xe[m.pts.pair_a[o]] = t
        xe[m.pts.pair_b[o]] = t
        return xe

    assert M.seam_line_sewing_errors(m, straight(1.03), np.array([0.01]), np.array([0.015])) == \
        pytest.approx([0.005], abs=1e-9)
    assert M.seam_line_sewing_errors(m, straight(1.03), np.array([0.02]), np.array([0.02])) == pytest.approx([0.0])
    assert M.seam_line_sewing_errors(m, straight(0.97), np.array([0.0]), np.array([0.02])) == \
        pytest.approx([0.03], abs=1e-9)
    # without a body the metric is the line error itself
    d = M.compute_metrics(m, SimpleNamespace(x=m.x0.reshape(-1, 3), xe=straight(0.97)))
    assert d["seam_length_error_sewing_max"] == pytest.approx(d["seam_length_error_max"]) == pytest.approx(0.03)


@pytest.mark.parametrize("slant", [0.0, 5.0])
def test_fold_part_a_crease_across_the_seam_is_not_a_short_seam(slant):
    """A sewn seam (straight along a grid column, or slanted across the grid) folded 90 deg across
    itself at a node row: every triangle of the grid moves rigidly, so the fabric along the seam is
    at length (seam_line_fabric_errors 0), but the polyline through the bonding particles, about a
    cell apart, cuts the fold's corner and reads short; the fold part is that whole shortfall. The
    same seam shrunk 3 % with its fabric reads -3 % both ways, fold 0."""
    from engine import kernels
    m = build_model(load_pattern(_pattern(slant=slant)), "bonding")
    x = m.x0.reshape(-1, 3).copy()
    pid = m.piece_id.reshape(-1)
    xe0 = m.emb_x0
    x[pid == 1] += xe0[m.pts.pair_a[0]] - xe0[m.pts.pair_b[0]]  # piece b onto piece a: the seam sewn
    assert M.seam_line_fabric_errors(m, x) == pytest.approx([0.0], abs=1e-9)
    y0 = 0.15  # a node row (1 cm cells from y = 0)
    assert np.isclose(m.x0.reshape(-1, 3)[:, 1], y0).any()
    top = x[:, 1] > y0 + 1e-9
    folded = x.copy()
    folded[top] = _rotate_about(x[top], np.array([0.0, y0, 0.0]), np.array([1.0, 0.0, 0.0]), 90.0)

    def embedded(xx: np.ndarray) -> np.ndarray:
        out = np.zeros((len(m.pts.uv), 3))
        kernels.embedded_positions(xx, m.emb.idx, m.emb.w, out)
        return out

    xe = embedded(folded)
    e = M.seam_line_errors(m, xe)
    assert e[0] > 0.01  # the polyline reads more than 1 % short
    assert M.seam_line_fabric_errors(m, folded) == pytest.approx([0.0], abs=1e-9)
    assert M.seam_line_fold_parts(m, folded, xe) == pytest.approx(e, abs=1e-12)
    short = 0.97 * x
    xe = embedded(short)
    assert M.seam_line_errors(m, xe) == pytest.approx([0.03], abs=1e-9)
    assert M.seam_line_fabric_errors(m, short) == pytest.approx([-0.03], abs=1e-9)
    assert M.seam_line_fold_parts(m, short, xe) == pytest.approx([0.0], abs=1e-12)
