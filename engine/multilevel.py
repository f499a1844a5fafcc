"""Coarse-to-fine: sew and settle on a grid of twice the cell, carry that state to the real grid
and relax there (AssembleOptions.coarse_to_fine; issue 11, docs/METHOD.md).

Why: only the static end state is reported, and the step count is where the time goes. At cell 2b
the explicit step is about twice as long and there are about four times fewer particles, so a
simulated second costs about an eighth; the fine run then starts near its own equilibrium.

Prolongation: every fine grid node has a rest position in its piece's plane. Inside a coarse cell
that is whole fabric (its four sides and both diagonals made: no cut, no outline through it) it
gets the bilinear combination of the cell's four corners; elsewhere (the band along the outline,
beside a cut) it is embedded in the coarse piece's grid by the engine's own embedding
(engine.seams.embed_points, tied to every live coarse node it sees within 1.5 coarse cells instead
of to the edge particles only). Both are exact for any affine deformation of the coarse grid. Why
not the embedding everywhere: it is a weighted least-squares fit over ~8 nodes, which smooths; on
the tube's settled coarse state (strains < 0.6 %) it shortcut the coarse folds and the fine links
started up to 5.6 % compressed (15 % at the outline), which sent particles off at 28 m/s in the
first step; the bilinear interpolation reproduces every coarse node.
The fine bonding and hem points are embedded in the fine grid (the Model's own embedding) and
follow it. Velocities start at zero. Fine seam pairs whose two points start within weld_tol are
welded at once, and so is every fine pair whose coarse neighbours along the seam (the coarse pairs
before and after its place on the seam) were welded: its gap is then the prolongation's error, not
an open seam. Measured on the T-shirt: after the coarse sew closed every coarse pair to < 0.5 mm,
64 of its 214 fine pairs started 1-3.7 mm apart (the fine bonding points lie on the outline, where
the coarse grid's interpolation is an extrapolation from the nodes inside, on a curved surface);
held open, they sent the fine run back into a sew stage and it cost as much as a single-level run
(11,200 fine steps against 11,712). Welded but left apart, they made the welded mesh cross itself
where the two sides overlapped (60 crossings at the start). So the welded pairs are closed before
the first step (snap_welds): the fine grid moves by the least-norm correction that puts both
points of every welded pair at the pair's midpoint (only the seam ties move, by a few mm; 0
crossings at the start, gaps <= 0.63 mm, the last where two seams' end points share their ties).
On a body, fine particles nearer than the skin are then projected out to it (engine.pushout):
between coarse nodes on the skin of a convex body the interpolation cuts a fraction of a mm inside,
and contact, which sets a resolved particle's velocity to its displacement over the step, sent the
tube's particles off at 6-28 m/s in the first steps (a blow-up 4 back-offs deep, h 39 -> 2.4 us).

Multipliers: a welded pair's multiplier is the load its stretch of seam carries (force per pair
= force per length x pair spacing), so a fine pair takes the coarse multiplier interpolated at its
place along the seam (its fraction of the seam), times (N_c - 1) / (N_f - 1), the ratio of the
spacings. A seam chain's multiplier is the tension of the seam line, a force that does not depend
on the spacing: it is interpolated unscaled. The fine run then drapes (every pair welded) or sews
what is left (stage "sew" with the ramp done and the pull caps grown as far as the coarse sew
grew them), with the usual equilibrium test.
"""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from . import kernels
from .geom import PatternGeom
from .model import Model, build_model
from .options import SimOptions
from .pushout import project_out
from .seams import SeamError, embed_points
from .simulate import Progress, SimResult, SimulationError, simulate
from .state import State

COARSEN = 2.0  # coarse cell / fine cell


@dataclass
class Prolongation:
    """Fine grid node n = sum_t w[n, t] * coarse node idx[n, t] (idx -1 padded; dead fine nodes have
    no weights and stay at the origin, as Model.state leaves them)."""

    idx: np.ndarray  # (N_fine, MAX_WEIGHTS) coarse global indices
    w: np.ndarray  # (N_fine, MAX_WEIGHTS)

    def apply(self, x_coarse: np.ndarray) -> np.ndarray:
        out = np.zeros((len(self.idx), 3))
        kernels.embedded_positions(np.ascontiguousarray(x_coarse), self.idx, self.w, out)
        return out


def coarse_geom(geom: PatternGeom, factor: float = COARSEN, keep: frozenset = frozenset()) -> PatternGeom:
    """The same pattern with every piece's cell `factor` times larger (the pieces named in `keep`:
    their own cell)."""
    return dataclasses.replace(geom, pieces=[dataclasses.replace(p, cell=p.cell * (1.0 if p.name in keep else factor))
                                             for p in geom.pieces])


_ON_PIECE = re.compile(r"on piece '([^']+)'")


def coarse_model(geom: PatternGeom, fine: Model) -> tuple[Model, frozenset]:
    """The coarse level's Model and the pieces kept at their own cell. A piece too thin or too
    sharp for 2b (its seam points find no edge particles: SeamError naming it) keeps its cell b,
    the others are coarsened: GarmentCode's s022 (tiered dress) has a tier band one coarse row wide,
    and with every piece at 2b its coarse grid did not build (the whole run went single-level).
    Raises SeamError / ValueError when the error names no piece left to keep, or when every piece
    would be kept (no coarse level then)."""
    keep: frozenset = frozenset()
    names = {p.name for p in geom.pieces}
    while True:
        try:
            return build_model(coarse_geom(geom, keep=keep), join=fine.join, retie_corners=fine.retie_corners), keep
        except SeamError as e:
            bad = set(_ON_PIECE.findall(str(e))) & (names - keep)
            if not bad or keep | bad == names:
                raise
            keep = keep | bad


def prolongation(fine: Model, coarse: Model) -> Prolongation:
    """Every live fine grid node as a combination of coarse nodes of its piece (module docstring):
    bilinear in its coarse cell where that cell is whole fabric, else the engine's embedding."""
    from .seams import MAX_WEIGHTS
    N = fine.H * fine.W
    idx = np.full((N, MAX_WEIGHTS), -1, np.int64)
    w = np.zeros((N, MAX_WEIGHTS))
    uv = fine.uv.reshape(N, 2)
    pid = fine.piece_id.reshape(N)
    live = fine.mass.reshape(N) > 0
    gidx = np.arange(coarse.H * coarse.W).reshape(coarse.H, coarse.W)
    for p, info in enumerate(coarse.pieces):
        sel = np.flatnonzero(live & (pid == p))
        if not len(sel):
            continue
        ny, nx = info.shape
        g, gi = info.grid, gidx[:ny, info.col0:info.col0 + nx]
        cell_ok = coarse.kd1[:ny, info.col0:info.col0 + nx] > 0  # the cell (i, j) is whole fabric
        inner, nodes, wts = _bilinear(g, gi, cell_ok, uv[sel])
        idx[sel[inner], :4], w[sel[inner], :4] = nodes, wts
        rest = sel[~inner]
        if len(rest):
            e = embed_points(g, gi, uv[rest], False, _NodeNames(fine.pieces[p].name), tie_to=g.mask)
            idx[rest], w[rest] = e.idx, e.w
    return Prolongation(idx=idx, w=w)


def _bilinear(grid, gidx: np.ndarray, cell_ok: np.ndarray, P: np.ndarray):
    """(inner (m,) bool, corner nodes (n_inner, 4), bilinear weights (n_inner, 4)) of points P in
    the piece plane whose grid cell is whole fabric (cell_ok at its lower-left node)."""
    ny, nx = grid.shape
    f = (P @ grid.frame - grid.origin) / grid.cell  # fractional (column, row)
    j0, i0 = np.floor(f[:, 0]).astype(np.int64), np.floor(f[:, 1]).astype(np.int64)
    ok = (i0 >= 0) & (i0 < ny - 1) & (j0 >= 0) & (j0 < nx - 1)
    ok[ok] = cell_ok[i0[ok], j0[ok]]
    i, j = i0[ok], j0[ok]
    s, t = f[ok, 0] - j, f[ok, 1] - i
    nodes = np.stack([gidx[i, j], gidx[i, j + 1], gidx[i + 1, j], gidx[i + 1, j + 1]], axis=1)
    wts = np.stack([(1 - s) * (1 - t), s * (1 - t), (1 - s) * t, s * t], axis=1)
    return ok, nodes, wts


class _NodeNames:
    """Names of fine nodes for an embedding message (built only if one is needed)."""

    def __init__(self, piece: str):
        self.piece = piece

    def __getitem__(self, n: int) -> str:
        return f"fine grid node {n} of piece {self.piece!r}"


def _along(model: Model, sel: np.ndarray) -> np.ndarray:
    """Each bonding point's fraction of its seam side (0 at the seam's start, 1 at its end)."""
    pts = model.pts
    return pts.order[sel] / np.maximum(pts.seam_n[pts.seam[sel]] - 1, 1)


def _along_seams(fine: Model, coarse: Model, values: np.ndarray) -> np.ndarray:
    """Per-pair coarse values (P_c, k) interpolated along each seam to the fine pairs (P_f, k);
    0 on a seam the coarse model has no pair of."""
    out = np.zeros((len(fine.pts.pair_a), values.shape[1]))
    for s in range(len(fine.seam_names)):
        cf = np.flatnonzero(fine.pts.pair_seam == s)
        cc = np.flatnonzero(coarse.pts.pair_seam == s)
        if not len(cf) or not len(cc):
            continue
        tc = _along(coarse, coarse.pts.pair_a[cc])
        order = np.argsort(tc)
        tf = _along(fine, fine.pts.pair_a[cf])
        for k in range(values.shape[1]):
            out[cf, k] = np.interp(tf, tc[order], values[cc[order], k])
    return out


def carry_pair_multipliers(fine: Model, coarse: Model, lam: np.ndarray) -> np.ndarray:
    """Fine pairs' multipliers (P_f, 3) from the coarse ones (P_c, 3): interpolated along each seam,
    scaled by the ratio of the pair spacings (N_c - 1) / (N_f - 1) (module docstring)."""
    scale = (coarse.pts.seam_n - 1) / np.maximum(fine.pts.seam_n - 1, 1)
    return scale[fine.pts.pair_seam][:, None] * _along_seams(fine, coarse, lam)


def carry_welds(fine: Model, coarse: Model, welded: np.ndarray) -> np.ndarray:
    """(P_f,) bool: the fine pairs whose neighbours along the seam, the coarse pairs before and
    after their place on it, are both welded (module docstring)."""
    return _along_seams(fine, coarse, (welded != 0).astype(float)[:, None])[:, 0] >= 1.0


def carry_chain_multipliers(fine: Model, coarse: Model, lam: np.ndarray) -> np.ndarray:
    """Fine seam chains' multipliers (C_f,) from the coarse ones: a line tension, interpolated along
    each seam side at the links' midpoints, unscaled."""
    fc, cc = fine.seam_chains, coarse.seam_chains
    out = np.zeros(len(fc.a))
    for s, side in {(int(a), int(b)) for a, b in zip(fc.seam, fc.side)}:
        lf = np.flatnonzero((fc.seam == s) & (fc.side == side))
        lc = np.flatnonzero((cc.seam == s) & (cc.side == side))
        if not len(lc):
            continue
        tc = 0.5 * (_along(coarse, cc.a[lc]) + _along(coarse, cc.b[lc]))
        order = np.argsort(tc)
        tf = 0.5 * (_along(fine, fc.a[lf]) + _along(fine, fc.b[lf]))
        out[lf] = np.interp(tf, tc[order], lam[lc[order]])
    return out


def snap_welds(fine: Model, x: np.ndarray, welded: np.ndarray) -> None:
    """Move the fine grid, in place, by the least-norm correction that puts both points of every
    welded pair at the pair's midpoint (module docstring): per piece, d = W^T (W W^T + eps I)^-1
    delta, W the embedding weights of its bonding points of welded pairs, delta their moves."""
    pts, emb = fine.pts, fine.emb
    xe = np.zeros((len(pts.uv), 3))
    kernels.embedded_positions(x, emb.idx, emb.w, xe)
    a, b = pts.pair_a[welded != 0], pts.pair_b[welded != 0]
    mid = 0.5 * (xe[a] + xe[b])
    e = np.concatenate([a, b])
    delta = np.concatenate([mid - xe[a], mid - xe[b]])
    for p in range(len(fine.pieces)):
        sel = np.flatnonzero(pts.piece[e] == p)
        if not len(sel):
            continue
        rows, wts = emb.idx[e[sel]], emb.w[e[sel]]
        nodes, col = np.unique(rows[rows >= 0], return_inverse=True)
        Wm = np.zeros((len(sel), len(nodes)))
        r = np.nonzero(rows >= 0)[0]
        np.add.at(Wm, (r, col), wts[rows >= 0])
        G = Wm @ Wm.T
        G[np.diag_indices_from(G)] += 1e-9 * max(float(np.trace(G)) / len(G), 1e-30)
        x[nodes] += Wm.T @ np.linalg.solve(G, delta[sel])


def prolong_state(fine: Model, coarse: Model, cs: State, opt: SimOptions,
                  prol: Optional[Prolongation] = None, body=None) -> State:
    """The fine State that continues the coarse run `cs` (module docstring): positions prolonged,
    velocities zero, pairs within weld_tol welded, multipliers carried, the stage to go on with;
    with a body, particles nearer than the skin projected out to it."""
    prol = prolongation(fine, coarse) if prol is None else prol
    s = fine.state()
    s.x[...] = prol.apply(cs.x)
    xe = np.zeros((len(fine.pts.uv), 3))
    kernels.embedded_positions(s.x, fine.emb.idx, fine.emb.w, xe)
    gap = np.linalg.norm(xe[fine.pts.pair_a] - xe[fine.pts.pair_b], axis=1)
    s.welded[:] = (gap <= opt.weld_tol) | carry_welds(fine, coarse, cs.welded)
    snap_welds(fine, s.x, s.welded)
    if body is not None:
        live = np.flatnonzero(fine.inv_mass.reshape(-1) > 0)
        low = live[body.sample(s.x[live])[0] < opt.skin]
        if len(low):
            project_out(body, s.x, low, opt.skin)
    s.lam_pair[...] = carry_pair_multipliers(fine, coarse, cs.lam_pair)
    s.lam_chain[...] = carry_chain_multipliers(fine, coarse, cs.lam_chain)
    s.t, s.steps = cs.t, 0
    s.sew_end, s.sew_time = cs.sew_end, cs.sew_time
    s.t_sew = cs.t_sew if cs.stage == "drape" else cs.t_stage
    if s.welded.all():
        s.stage, s.t_stage = "drape", 0.0
    else:  # sew what is left: the ramp done, the caps as grown as the coarse sew left them
        s.stage, s.t_stage, s.sew_end = "sew", max(s.t_sew, opt.ramp_time), ""
    return s


def simulate_coarse_to_fine(geom: PatternGeom, fine: Model, body, opt: SimOptions, seed: int = 0,
                            progress: Optional[Callable[[Progress], None]] = None,
                            should_stop: Optional[Callable[[], bool]] = None, progress_every_s: float = 1 / 30,
                            out_of_time: Optional[Callable[[], str]] = None) -> SimResult:
    """Sew and settle at cell 2b, prolong, relax at b. A pattern whose coarse grid does not build
    (a piece too small or too thin for 2b), or whose coarse or fine run fails (SimulationError),
    runs single-level from the start, with a warning saying so (the option never loses a garment
    the single-level run assembles; the time spent before is counted in wall_s)."""
    t0, c0 = time.perf_counter(), time.process_time()
    run = dict(should_stop=should_stop, progress_every_s=progress_every_s, out_of_time=out_of_time)

    def single(why: str, levels: list[dict]) -> SimResult:
        left = None if opt.wall_cap_s is None else max(opt.wall_cap_s - (time.perf_counter() - t0), 1e-3)
        res = simulate(fine, body, dataclasses.replace(opt, wall_cap_s=left), progress=progress,
                       state=fine.state(seed), **run)
        res.warnings.append(f"coarse-to-fine: {why}: single-level run")
        res.levels, res.wall_s = levels, time.perf_counter() - t0
        return res

    try:
        coarse, kept = coarse_model(geom, fine)
        prol = prolongation(fine, coarse)
    except (SeamError, ValueError) as e:
        return single(f"the grid at {COARSEN:g} x the cell does not build ({e})", [])
    shown = None if progress is None else (lambda p: progress(dataclasses.replace(p, x=prol.apply(p.x))))
    cstate = coarse.state(seed)
    try:
        cres = simulate(coarse, body, opt, progress=shown, state=cstate, **run)
    except SimulationError as e:
        return single(f"the coarse run failed ({e})", [])
    fstate = prolong_state(fine, coarse, cstate, opt, prol, body)
    cpu_coarse, wall_coarse = time.process_time() - c0, time.perf_counter() - t0
    levels = [_level(coarse, cres, wall_coarse, cpu_coarse, cres.sim_time)]
    fopt = opt
    if opt.wall_cap_s is not None:  # one budget for both levels
        fopt = dataclasses.replace(opt, wall_cap_s=max(opt.wall_cap_s - wall_coarse, 1e-3))
    try:
        res = simulate(fine, body, fopt, progress=progress, state=fstate, **run)
    except SimulationError as e:
        return single(f"the fine run from the coarse state failed ({e})", levels + [{"failed": str(e)}])
    levels.append(dict(_level(fine, res, res.wall_s, time.process_time() - c0 - cpu_coarse,
                              res.sim_time - cres.sim_time), welded_at_start=int(fstate.welded.sum()),
                       pairs=int(len(fstate.welded))))
    res.levels, res.steps, res.wall_s = levels, res.steps + cres.steps, time.perf_counter() - t0
    res.backoffs += cres.backoffs
    res.guard_events = cres.guard_events + res.guard_events
    res.warnings = cres.warnings + res.warnings
    if kept:
        res.warnings.append(f"coarse-to-fine: {len(kept)} piece(s) too thin for {COARSEN:g} x the cell kept their "
                            f"own on the coarse level: {', '.join(sorted(kept))}")
    return res


def _level(model: Model, res: SimResult, wall: float, cpu: float, sim_time: float) -> dict:
    """One level's row in SimResult.levels (metrics 'levels'); steps, time, stop of that level only."""
    return {"cell_cm": float(min(p.grid.cell for p in model.pieces) * 100), "particles": int(model.n_particles),
            "steps": int(res.steps), "dt_us": float(res.dt * 1e6), "sim_time_s": float(sim_time),
            "wall_s": float(wall), "cpu_s": float(cpu), "stop_reason": res.stop_reason, "sew_end": res.sew_end,
            "seam_gap_max_mm": float(res.seam_gap_max * 1e3)}
