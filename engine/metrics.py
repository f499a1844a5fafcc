"""Run metrics: one flat, JSON-serialisable dict per simulation (SI units unless the key says).

Definitions
- seam_gap_max_mm / seam_gap_mean_mm: |x_bond(n, I) - x_bond(n, II)| over all bonding pairs, at the
  end of the run (the embedded points xe of the result).
- seam_length_error_max: per seam line (engine.seamlines: the seams that continue one another
  between the same two pieces, as GarmentCode splits a side seam at a dart), the polyline through
  the midpoints of its seams' paired bonding particles (in seam order, seam after seam, with the
  step from one seam's last midpoint to the next one's first) has length L; the error is
  |L - l| / l with l the sum of its seams' l_s = min(l^I, l^II) (docs/METHOD.md section 3); the
  max over lines. seam_length_error_seam_max: the same per seam (a seam shorter than a cell
  cannot take its own ease: a 1.46 mm edge sewn to a 0.75 mm one stays ~1.3 mm, 38 %).
- seam_length_body_stretch_max: per seam line, over its steps (between consecutive midpoints)
  whose both ends rest on the body (phi < skin + 1 mm): max(0, sum min(|Q_i+1 - Q_i|, |P_i+1 - P_i|)
  - sum d_i) / l, P the midpoints, Q the same moved onto the body's surface (phi = 0), d_i the
  steps' designed lengths: the stretch a cloth of no thickness would at least need to lie on the
  body where the line lies (the shorter step: across a concave skin it need not follow the
  surface), i.e. the part
  of the length error that is the pattern's fit (no ease round the body), not the sewing. Max over
  lines, 0 without a body. A line above 1 % is named in the warnings.
- seam_length_offset_max: per seam line, over the same steps, sum (|P_i+1 - P_i| - min(|Q_i+1 - Q_i|,
  |P_i+1 - P_i|)) / l: the length the line gains from resting phi ~ skin off the body (the contact
  offset, a collision margin) rather than on its surface; about 2 pi skin per turn round the body.
  Max over lines, 0 without a body. With the body stretch it splits a long line's error into what
  the pattern's fit forces, what the offset adds and the rest (the sewing's).
- seam_length_error_sewing_max: per seam line, with e = (L - l) / l signed: max(0, e - body stretch
  - offset) where e >= 0, -e where e < 0 (a short line is the sewing's whole); the max over lines.
  Without a body it is seam_length_error_max. Not a pass criterion of its own: the share of the
  length error a seam line has beyond what a rigid body and the collision margin force on it.
- seam_length_fold_max: per seam line read short (e < 0), the part of its shortfall the fabric along
  it does not share: min(-e, max(0, e_f - e)), e_f the strain of the fabric along the line
  (seam_line_fabric_errors: per step between bonding particles, the stretch |F t| in the step's
  designed direction t of the flat grid triangles at its ends' nearest ties, F their deformation
  gradient; on the l_s side, both sides' mean on an equal seam). The bonding polyline, a point
  about a cell, cuts the corner of a sharp fold of the cloth between two of its points; the
  triangles, flat however the cloth bends at its particles, do not. Diagnostic, not a pass criterion.
- seam_length_fit_min: with a body, per closed seam ring round the trunk (engine.seamrings: the seams
  that close into a ring across one divide, a waistband sewn to a skirt), the body's least girth
  (convex hull, at its surface) over the heights the ring can slide to, against the ring's designed
  length (the sum of its seams' l_s): (g_min - l) / l, the least length error the body forces on
  its lines together, held level (tilted, a little less: s031 +3.4 %, its lines read 2.4-2.9 %);
  for a band (two rings sewn to the same pieces, a waistband's edges, its height apart) the larger
  of its two rings' where that is least; max over rings and bands (negative: every ring fits with
  that much to spare), 0 without a body or ring. One above 1 % is named in the warnings: no run
  of that pattern on that body passes. A band with a free hem (a hoodie's hem band) is named where
  its fabric must stretch more than 3 % at its ring or hem (not in this value: the hem may take it).
  A sewn ring round a limb (engine.limbfit: a cuff round an arm) counts the same way against the
  limb's least convex girth as far along it as the garment's other seams let it go (s007's cuffs
  +51 / +55 %), and a crotch below a trunk ring (engine.crotchfit: centre front and back seams)
  against the body's convex length from front to back under it (s018 +28 %).
- outline_deviation_max_mm / _mean_mm: how far the simulated boundary is from the designed
  outline, measured in each piece's own fabric. For every embedded outline point e (bonding and
  hem) and every edge particle t of its piece within 1.5 b of the point's DESIGNED position
  (on the exact outline, SeamPoints.uv; always at least the nearest edge particle), compare the
  simulated distance |x_e - x_t| with the designed distance |uv_e - uv_t| in the flat pattern:
      dev_e = max_t | |x_e - x_t| - |uv_e - uv_t| |.
  It is 0 when the outline point sits where the pattern puts it relative to the fabric around it
  (bonding particles at rest reproduce their designed position exactly), and grows with fabric
  distortion next to the outline and with the staircase: a naive join sews the nearest grid edge
  particle itself (|x_e - x_t| = 0) instead of the outline point up to about b / sqrt(2) away from
  it. Max over all points and mean of dev_e; also split by kind (_seam_, _hem_ keys).
- outline_spacing_error_max_mm: consecutive outline points of a piece (PieceInfo.loop order),
  | |x_a - x_b| - |uv_a - uv_b| |, max (the outline's own length distortion).
- penetration_max_mm / penetrating_particles: engine.body.penetration over the live grid
  particles: deepest point below the body surface (phi < 0), and the count with phi < -tol
  (penetration_tol_mm, default 0.1 mm). 0 / 0 without a body.
- strain_p50 / strain_p95 / strain_max: over all structural (warp and weft) links, of the
  positive part max(eps, 0) of the link strain eps = (l - l0) / l0 (fractions, not %);
  compression_max: the largest compression, as a positive fraction.
- energy_final_j: elastic (grid + seams, as the step kernels count it) + kinetic energy at the end.
- warnings: what the user should know about the run's inputs (a body mesh repaired or with a
  suspicious distance field, pieces pushed out of the body before sewing, pieces placed on the body
  that travelled more than 20 cm up or down it while sewing, seam lines the body stretches) and,
  last, the seams the body holds open at the end of the run (engine.heldopen), one
  sentence each.
- sew_travel_mm: with a body, how far the pieces placed on it (median clearance <= 12 cm at the
  start) travelled up (+) or down (-) it while sewing: the largest vertical departure of their
  common mass-weighted centre (engine.hold.SewTravel). Tens of cm: the garment was sewn away from
  where the pattern places it (GarmentCode's s016 -56 cm, s037 -61 cm; the bundled five 0.5-7.6 cm).
- guard_events: the stability guard's verdicts (engine.guard), one line each: "numerical blow-up"
  (the chunk was redone with a halved step: a back-off) or "held contact" (velocities of particles
  pressed on the body that did not move set to their displacement rate).
- body_field: the body's distance-field check (engine.body.Body.field_report: slope bound, sign
  disagreements with the winding number on a fixed sample, buried faces, repair); None without a body.
- self_crossings: cloth edges of the exported (welded) garment mesh that cross a cloth triangle
  sharing no vertex with them (engine.crossings; GarmentCode's quality gate). Counted on the
  welded mesh (engine.weld: every closed seam one surface), so the two sides of a seam are
  adjacent and a crossing at a seam is counted once; welded_seams says how many seams were closed
  enough to weld (the others count as separate pieces).
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

from . import tension

PENETRATION_TOL_M = 1e-4
CONTACT_BAND_M = 1e-3  # a seam point nearer the body than skin + this rests on it


def outline_deviation(model, x: np.ndarray, xe: np.ndarray) -> np.ndarray:
    """dev_e (metres) of every embedded outline point (see module docstring); (k,)."""
    k = len(model.pts.uv)
    e, t, d0 = model.outline_pairs
    dev = np.zeros(k)
    if len(e):
        x = np.asarray(x).reshape(-1, 3)
        d = np.linalg.norm(np.asarray(xe)[e] - x[t], axis=1)
        np.maximum.at(dev, e, np.abs(d - d0))
    return dev


def outline_spacing_error(model, xe: np.ndarray) -> np.ndarray:
    """| |x_a - x_b| - |uv_a - uv_b| | over consecutive outline points of every piece (metres)."""
    out = []
    for info in model.pieces:
        loop = np.asarray(info.loop, dtype=np.int64)
        if len(loop) < 2:
            continue
        nxt = np.roll(loop, -1)
        d = np.linalg.norm(xe[loop] - xe[nxt], axis=1)
        d0 = np.linalg.norm(model.pts.uv[loop] - model.pts.uv[nxt], axis=1)
        out.append(np.abs(d - d0))
    return np.concatenate(out) if out else np.zeros(0)


def seam_gaps(model, xe: np.ndarray) -> np.ndarray:
    pts = model.pts
    if not len(pts.pair_a):
        return np.zeros(0)
    return np.linalg.norm(xe[pts.pair_a] - xe[pts.pair_b], axis=1)


def seam_length_errors(model, xe: np.ndarray) -> np.ndarray:
    """Per seam |L_mid - l_s| / l_s (see module docstring)."""
    pts = model.pts
    S = len(model.seam_names)
    err = np.zeros(S)
    for s in range(S):
        sel = np.nonzero(pts.pair_seam == s)[0]
        if len(sel) < 2:
            continue
        a, b = pts.pair_a[sel], pts.pair_b[sel]
        o = np.argsort(pts.order[a], kind="stable")
        mid = 0.5 * (xe[a[o]] + xe[b[o]])
        L = float(np.linalg.norm(np.diff(mid, axis=0), axis=1).sum())
        ls = float(pts.seam_ls[s])
        err[s] = abs(L - ls) / ls if ls > 0 else 0.0
    return err


def _midline(model, xe: np.ndarray, s: int) -> np.ndarray:
    """The midpoints of seam s's bonding pairs, in seam order."""
    pts = model.pts
    sel = np.nonzero(pts.pair_seam == s)[0]
    a, b = pts.pair_a[sel], pts.pair_b[sel]
    o = np.argsort(pts.order[a], kind="stable")
    return 0.5 * (xe[a[o]] + xe[b[o]])


def _design_steps(model, s: int) -> np.ndarray:
    """The designed length of each step between seam s's consecutive bonding pairs, on the side
    whose edge is l_s (the shorter: a gathered side takes the other's length)."""
    pts = model.pts
    sel = np.nonzero(pts.pair_seam == s)[0]
    o = sel[np.argsort(pts.order[pts.pair_a[sel]], kind="stable")]
    da = np.linalg.norm(np.diff(pts.uv[pts.pair_a[o]], axis=0), axis=1)
    db = np.linalg.norm(np.diff(pts.uv[pts.pair_b[o]], axis=0), axis=1)
    return da if da.sum() <= db.sum() else db


def _line_polyline(model, xe: np.ndarray, line) -> tuple[np.ndarray, np.ndarray, float]:
    """A seam line's midpoints in order (its first again at the end if it is closed), the designed
    length of each step between them (0 from one seam's end to the next one's start: they meet in
    the design) and the line's designed length, the sum of its seams' l_s."""
    mids, steps = [], []
    for s, rev in line.seams:
        mid, d = _midline(model, xe, s), _design_steps(model, s)
        mids.append(mid[::-1] if rev else mid)
        steps += ([0.0] if len(mids) > 1 else []) + list(d[::-1] if rev else d)
    P = np.concatenate(mids) if mids else np.zeros((0, 3))
    if line.closed and len(P):
        P, steps = np.vstack([P, P[:1]]), steps + [0.0]
    return P, np.asarray(steps), float(sum(float(model.pts.seam_ls[s]) for s, _ in line.seams))


def _length(P: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum()) if len(P) > 1 else 0.0


def _seam_line_signed_errors(model, xe: np.ndarray) -> np.ndarray:
    """Per seam line (L - sum l_s) / sum l_s, signed (short: < 0), in engine.seamlines order."""
    from .seamlines import seam_lines
    out = []
    for line in seam_lines(model):
        P, _, ls = _line_polyline(model, xe, line)
        out.append((_length(P) - ls) / ls if ls > 0 else 0.0)
    return np.asarray(out)


def seam_line_errors(model, xe: np.ndarray) -> np.ndarray:
    """Per seam line |L - sum l_s| / sum l_s (see module docstring), in engine.seamlines order."""
    return np.abs(_seam_line_signed_errors(model, xe))


_CORNERS = (((0, 1), (1, 0)), ((1, 0), (0, -1)), ((0, -1), (-1, 0)), ((-1, 0), (0, 1)))


def _node_stretch(model, live: np.ndarray, uv: np.ndarray, x: np.ndarray, n: int, t: np.ndarray) -> float:
    """The fabric's stretch |F t| in the direction t (unit, in the piece's plane) at grid node n:
    the mean over the flat triangles (n and two perpendicular links) around n with live corners of
    their deformation gradient F (3 x 2) applied to t. NaN if n has no such triangle. A triangle is
    flat whatever the cloth does, so a fold at n (the cloth bends only at its particles) is not cut.
    live (H W,) bool, uv (H W, 2): the model's live nodes and their designed positions, flat."""
    H, W = model.H, model.W
    i, j = divmod(int(n), W)
    out = []
    for (a1, b1), (a2, b2) in _CORNERS:
        p, q = (i + a1, j + b1), (i + a2, j + b2)
        if not all(0 <= r < H and 0 <= c < W for r, c in (p, q)):
            continue
        p, q = p[0] * W + p[1], q[0] * W + q[1]
        if not (live[n] and live[p] and live[q]):
            continue
        U = np.stack([uv[p] - uv[n], uv[q] - uv[n]], axis=1)  # 2 x 2
        X = np.stack([x[p] - x[n], x[q] - x[n]], axis=1)  # 3 x 2
        out.append(float(np.linalg.norm(X @ np.linalg.solve(U, t))))
    return sum(out) / len(out) if out else math.nan


def _side_fabric_strain(model, x: np.ndarray, pts_idx: np.ndarray) -> float:
    """Strain of the fabric along one seam side: the steps between consecutive bonding particles,
    each stretched as the fabric is in the step's direction at the two ends' nearest ties
    (_node_stretch, the mean of those known), summed by designed length over the steps known; NaN
    if none is (no tie has a flat triangle)."""
    live, nodes_uv = (model.mass > 0).reshape(-1), model.uv.reshape(-1, 2)
    uv = model.pts.uv[pts_idx]
    d = np.diff(uv, axis=0)
    d0 = np.linalg.norm(d, axis=1)
    ties = model.emb.idx[pts_idx, 0]
    L = L0 = 0.0
    for k in np.flatnonzero(d0 > 0):
        f = [v for v in (_node_stretch(model, live, nodes_uv, x, n, d[k] / d0[k]) for n in (ties[k], ties[k + 1]))
             if not math.isnan(v)]
        if f:
            L += d0[k] * sum(f) / len(f)
            L0 += d0[k]
    return L / L0 - 1.0 if L0 > 0 else math.nan


def seam_line_fabric_errors(model, x: np.ndarray) -> np.ndarray:
    """Per seam line, the signed strain of the fabric along it (NaN where unknown): per seam that of
    its l_s side (_side_fabric_strain; on an equal seam the mean of the sides known), weighted by
    l_s. Why: the seam line is measured through bonding particles about a cell apart; where the
    cloth folds sharply across the line between two of them (a tight waistband bunched into a
    crease) that polyline cuts the fold's corner and reads shorter than the fabric along the seam:
    GarmentCode's gathered skirt's waistband side seam reads -2.58 %, its fabric +0.67 %."""
    from .seamlines import seam_lines
    x = np.asarray(x).reshape(-1, 3)
    pts = model.pts
    strain = np.full(len(model.seam_names), math.nan)
    for s in range(len(model.seam_names)):
        sides = []
        for side in (0, 1):
            sides.append(_side_fabric_strain(model, x, pts.side_points(s, side)))
        R = pts.seam_R[s]
        if abs(R[0] - R[1]) <= 1e-9 * max(R):
            known = [v for v in sides if not math.isnan(v)]
            strain[s] = sum(known) / len(known) if known else math.nan
        else:
            strain[s] = sides[int(np.argmin(R))]
    out = []
    for line in seam_lines(model):
        ls = np.array([float(pts.seam_ls[s]) for s, _ in line.seams])
        out.append(float((strain[[s for s, _ in line.seams]] * ls).sum() / ls.sum()) if ls.sum() > 0 else math.nan)
    return np.asarray(out)


def seam_line_fold_parts(model, x: np.ndarray, xe: np.ndarray) -> np.ndarray:
    """Per seam line, the part of a short line's shortfall that the fabric along it does not share
    (seam_line_fabric_errors): min(-e, max(0, e_fabric - e)) for e = (L - l) / l < 0, else 0: the
    length its polyline loses across folds of the cloth, not a compressed seam (0 where the fabric's
    strain is unknown)."""
    e = _seam_line_signed_errors(model, xe)
    fab = seam_line_fabric_errors(model, x)
    known = ~np.isnan(fab)
    return np.where((e < 0) & known, np.minimum(-e, np.maximum(0.0, np.where(known, fab, 0.0) - e)), 0.0)


def seam_line_body_parts(model, xe: np.ndarray, body, skin: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Per seam line, the stretch the body forces on it and the length the contact offset adds to
    it (module docstring), and each line's name (its first seam's).

    Why the stretch: a pattern drafted with no ease where it wraps the body (GarmentCode's pencil
    skirt s026: an 84.3 cm waist seam where the waist's convex hull measures 84.2-85.7 cm) cannot
    lie there at its designed length even as a cloth of no thickness: that part of its seam length
    error is the pattern's fit, not the sewing. Why the offset: the cloth rests phi ~ skin off the
    body (a collision margin, not the cloth's thickness), and every line that wraps the body is
    longer there by about 2 pi skin per turn (4 mm: 2.5 cm, 3 % of an 84 cm waist): s026's back
    waist read 3.08 % long, 3.24 % of it this offset (the same line on the surface 0.16 % short)."""
    from .seamlines import seam_lines
    stretch, offset, names = [], [], []
    for line in seam_lines(model):
        P, d0, ls = _line_polyline(model, xe, line)
        phi, g = body.sample(P) if len(P) else (np.zeros(0), np.zeros((0, 3)))
        on = phi < skin + CONTACT_BAND_M
        # a step onto the surface phi = 0 is shorter where the body is convex across it; where it is
        # concave a cloth of no thickness need not follow the surface: the shorter of the two
        raw = np.linalg.norm(np.diff(P, axis=0), axis=1)
        step = np.minimum(np.linalg.norm(np.diff(P - phi[:, None] * g, axis=0), axis=1), raw)
        both = on[1:] & on[:-1]  # steps resting on the body at both ends
        excess = float(step[both].sum() - d0[both].sum())
        stretch.append(max(0.0, excess) / ls if ls > 0 else 0.0)
        offset.append(float((raw - step)[both].sum()) / ls if ls > 0 else 0.0)
        names.append(model.seam_names[line.seams[0][0]])
    return np.asarray(stretch), np.asarray(offset), names


def seam_line_sewing_errors(model, xe: np.ndarray, stretch: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Per seam line, the length error the body and the contact offset do not explain (module
    docstring): a long line's error less its body stretch and offset parts (0 where they explain it
    all), a short line's error as it is (the offset only lengthens, the body's stretch is none).
    Why: s026's back waist reads 3.08 % long, the offset 3.24 % of it, the body 0: on its surface
    it would sit at its length; a waistband side seam 8.26 % short (s014) is the sewing's, whole."""
    from .seamlines import seam_lines
    out = []
    for i, line in enumerate(seam_lines(model)):
        P, _, ls = _line_polyline(model, xe, line)
        e = (_length(P) - ls) / ls if ls > 0 else 0.0
        out.append(-e if e < 0 else max(0.0, e - float(stretch[i]) - float(offset[i])))
    return np.asarray(out)


def body_stretch_warnings(stretch: np.ndarray, names: list[str], tol: float = 0.01) -> list[str]:
    """One sentence per seam line the body stretches by more than tol (seam_line_body_parts)."""
    return [f"seam line '{n}' rests on the body along a path {100 * e:.1f} % longer than the pattern's seam: "
            f"the pattern is tight there and its seam length error includes that stretch"
            for e, n in zip(stretch, names) if e > tol]


def _clean(v: Any) -> Any:
    """Plain JSON types; non-finite floats become None."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if v is None or isinstance(v, str):
        return v
    return str(v)


def _max(a: np.ndarray) -> float:
    return float(a.max()) if len(a) else 0.0


def _mean(a: np.ndarray) -> float:
    return float(a.mean()) if len(a) else 0.0


def self_crossing_count(model, x: np.ndarray, xe: np.ndarray) -> tuple[int, int]:
    """(self_crossings, welded seams) of the welded garment mesh at x, xe (module docstring)."""
    from .crossings import self_crossings
    from .export import export_topology
    topo = export_topology(model, xe, "welded")
    return self_crossings(topo.positions(x, xe), topo.faces), len(topo.welded_seams)


def _body_stretch(model, xe: np.ndarray, body, skin: Optional[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                               list[str]]:
    """seam_line_body_parts' stretch and offset parts, the sewing's part (seam_line_sewing_errors:
    the line errors themselves without a body) and the stretch's warnings; skin None: the default's."""
    if body is None:
        return np.zeros(0), np.zeros(0), seam_line_errors(model, xe), []
    from .options import SimOptions
    stretch, offset, names = seam_line_body_parts(model, xe, body, SimOptions().skin if skin is None else float(skin))
    sewing = seam_line_sewing_errors(model, xe, stretch, offset)
    return stretch, offset, sewing, body_stretch_warnings(stretch, names)


def _ring_fit(model, xe: np.ndarray, body) -> tuple[float, list[str]]:
    """seam_length_fit_min and the warnings of the seam rings the body is too big for (engine.seamrings),
    against the body's surface (skin 0): a tight seam presses into the contact offset (s031's waist
    midpoints rest at phi -0.4 mm, median, under a 1 mm skin)."""
    if body is None:
        return 0.0, []
    from .seamrings import ring_fits, ring_warnings
    fits = ring_fits(model, xe, body, 0.0)
    seams = [f.forced for f in fits if f.lower is None or f.lower.seams]  # a hem band's hem may take it instead
    return (max(seams) if seams else 0.0), ring_warnings(model, fits)


def compute_metrics(model, result, body=None, *, wall_s: Optional[float] = None,
                    compile_s: Optional[float] = None, penetration_tol: float = PENETRATION_TOL_M,
                    skin: Optional[float] = None) -> dict:
    """Metrics of a finished run (engine.simulate.SimResult or anything with x, xe and the same
    attribute names; missing run attributes count as 0 / empty). body: engine.body.Body or None.
    wall_s defaults to result.wall_s; compile_s (numba compile time, if the caller measured it)
    to 0; skin (the run's contact offset) to the default option's."""
    N = model.H * model.W
    x = np.ascontiguousarray(np.asarray(result.x, dtype=np.float64).reshape(N, 3))
    xe = np.asarray(result.xe, dtype=np.float64).reshape(-1, 3)
    live = model.mass.reshape(-1) > 0
    pts = model.pts
    lc = model.link_count()
    gaps, dev = seam_gaps(model, xe), outline_deviation(model, x, xe)
    bond = pts.seam >= 0
    sp = outline_spacing_error(model, xe)
    eps = tension.link_strains(model, x).structural()
    pos = np.maximum(eps, 0.0)
    pen_max, pen_n = 0.0, 0
    if body is not None:
        from .body import penetration
        xl = np.ascontiguousarray(x[live])
        if len(xl):
            pen_max, pen_n = penetration(xl, body.sdf, np.asarray(body.origin, np.float64), 1.0 / body.spacing,
                                         float(penetration_tol))
    n_cross, n_welded = self_crossing_count(model, x, xe)
    stretch, offset, sewing, tight = _body_stretch(model, xe, body, skin)
    fit_min, fit_warnings = _ring_fit(model, xe, body)  # engine.seamrings, once: 0.1-0.2 s of CPU a run
    e_el, e_k = float(getattr(result, "energy_elastic", 0.0) or 0.0), float(getattr(result, "energy_kinetic", 0.0) or 0.0)
    m = {
        "particles": int(model.n_particles),
        "links": int(lc["total"]),
        "link_counts": {k: int(v) for k, v in lc.items()},
        "seams": len(model.seam_names),
        "bonding_particles": int(bond.sum()),
        "hem_points": int((~bond).sum()),
        "join": model.join,
        "steps": int(getattr(result, "steps", 0) or 0),
        "dt": float(getattr(result, "dt", 0.0) or 0.0),
        "sim_time_s": float(getattr(result, "sim_time", 0.0) or 0.0),
        "wall_s": float(wall_s if wall_s is not None else (getattr(result, "wall_s", 0.0) or 0.0)),
        "compile_s": float(compile_s or 0.0),
        "converged": bool(getattr(result, "converged", False)),
        "stop_reason": str(getattr(result, "stop_reason", "") or ""),
        "seam_gap_max_mm": _max(gaps) * 1e3,
        "seam_gap_mean_mm": _mean(gaps) * 1e3,
        "seam_length_error_max": _max(seam_line_errors(model, xe)),
        "seam_length_error_seam_max": _max(seam_length_errors(model, xe)),
        "seam_length_body_stretch_max": _max(stretch), "seam_length_offset_max": _max(offset),
        "seam_length_error_sewing_max": _max(sewing), "seam_length_fold_max": _max(seam_line_fold_parts(model, x, xe)),
        "seam_length_fit_min": fit_min, "outline_deviation_max_mm": _max(dev) * 1e3,
        "outline_deviation_mean_mm": _mean(dev) * 1e3,
        "outline_deviation_seam_max_mm": _max(dev[bond]) * 1e3,
        "outline_deviation_hem_max_mm": _max(dev[~bond]) * 1e3,
        "outline_spacing_error_max_mm": _max(sp) * 1e3,
        "penetration_max_mm": float(pen_max) * 1e3,
        "penetrating_particles": int(pen_n),
        "penetration_tol_mm": float(penetration_tol) * 1e3 if body is not None else None,
        "strain_p50": float(np.percentile(pos, 50)) if len(pos) else 0.0,
        "strain_p95": float(np.percentile(pos, 95)) if len(pos) else 0.0,
        "strain_max": _max(pos),
        "compression_max": float(max(0.0, -eps.min())) if len(eps) else 0.0,
        "self_crossings": int(n_cross),
        "welded_seams": int(n_welded),
        "energy_final_j": e_el + e_k,
        "energy_elastic_j": e_el,
        "energy_kinetic_j": e_k,
        "passes": list(getattr(result, "passes", []) or []),
        "backoffs": int(getattr(result, "backoffs", 0) or 0),
        "mass_scaled": int(getattr(result, "mass_scaled", 0) or 0),
        "sleep_potential": float(getattr(result, "sleep_potential", 0.0) or 0.0),
        **_sewing(result),
        "warnings": [*(body.warnings if body is not None else []), *getattr(model, "placement_warnings", []),
                     *(getattr(result, "warnings", []) or []), *fit_warnings, *tight,
                     *(getattr(result, "held_open", []) or [])],
        "body_field": body.field_report() if body is not None else None,
        "guard_events": list(getattr(result, "guard_events", []) or []),
    }
    m.update({k: getattr(result, k) for k in ("levels", "soft_path") if getattr(result, k, None)})  # multilevel, softpath
    return _clean(m)


def _sewing(result) -> dict:
    """The metrics of how sewing ended: sew_end, sew_time_s, sew_travel_mm (module docstring)."""
    return {"sew_end": str(getattr(result, "sew_end", "") or ""),
            "sew_time_s": float(getattr(result, "sew_time", 0.0) or 0.0),
            "sew_travel_mm": float(getattr(result, "sew_travel", 0.0) or 0.0) * 1e3}


def rest_result(model):
    """A SimResult of the model at rest (x0, embedded points at emb_x0, no steps): for metrics of the
    initial state and for tests."""
    from .simulate import SimResult

    N = model.H * model.W
    x = np.ascontiguousarray(model.x0.reshape(N, 3).copy())
    xe = np.asarray(model.emb_x0, dtype=np.float64).copy()
    g = seam_gaps(model, xe)
    return SimResult(x=x, v=np.zeros_like(x), xe=xe, welded=np.zeros(len(model.pts.pair_a), np.uint8), steps=0,
                     dt=0.0, sim_time=0.0, wall_s=0.0, converged=False, stop_reason="rest", backoffs=0,
                     seam_gap_max=_max(g), seam_gap_mean=_mean(g), energy_elastic=0.0, energy_kinetic=0.0,
                     passes=[])
