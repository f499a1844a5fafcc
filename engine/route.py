"""Seam pulls routed around the body: far pairs whose straight line runs through it.

Why: GarmentCode places a garment's panels around its body, front and back 20-50 cm apart, and
some seams must close on the far side of a limb or under the crotch (a trouser leg's cuff, the
crotch of a jumpsuit). A pair pulled straight at its partner presses both sides into the body;
the contact removes that push and leaves only the pull's tangential part, which is ~0 when the
line runs through the limb's middle: the sides stop on the skin, 10-16 cm apart (s006's cuffs,
the line 41 mm deep in the calf), and the seam never closes.

What: once per chunk of steps, for every open pair farther apart than ROUTE_MIN_GAP, the body's
distance field is sampled along the straight line; if it comes within the collision skin, the
pair gets a waypoint beside the body: from the line's deepest point, out along the field's
gradient taken square to the line (the way round that is shortest there), to ROUTE_CLEAR beyond
the skin. Both sides are then pulled (with the same capped force) towards the waypoint instead of at
each other (engine.kernels.seam_forces), as a thread laid over the body. A pair whose line is
clear again, or that has closed into the linear range, is pulled straight as before.
Coherence: each pair's choice is weighted towards its seam's common way round (the mean of its
pairs' ways out, each weighted by how soon it leads out), so a seam whose line runs through the
middle of a limb goes round one side, not half of it round each.

Square (SimOptions.route_square, on by default since session 12, with Kept): a pair at least SQUARE_GAP apart goes round square to its
seam's own line (the line of its neighbours' midpoints, seam_tangents), where such a way leads out
within ROUTE_STEPS; otherwise its shortest way. Why: on a sloped ridge the shortest way out leans
along the seam (GarmentCode's s032, a shoulder seam placed 55 cm front to back: waypoints 4-6 cm
out towards the arm), each chunk's waypoint drags the pair a little along the seam, and over its
travel the seam slid off the shoulder and closed at the armpit, 20 cm low (y 1.41 -> 1.18 m); the
bodice then hung 20 cm low and both sleeves stayed 83-99 mm open at their strain caps. Square to
the seam, its shoulder seams stay on the shoulders (y 1.33-1.36 at 0.3 s against 1.24-1.29), and
s032 is 1.4 mm open at the 60 s CPU cap instead of 83 mm. Alone it was not the default: s000, s001 and
s036 were left wider open at the cap (85, 113, 71 mm against 75, 97, 53), s002 no longer settled within
it, and the passing tops took 1.5-9 % more steps (README, routing). Why s000 got worse: square while
far apart, its shoulder pairs went over the top (y 1.32 m at 0.21 s, against 1.20 without), but below
SQUARE_GAP each chunk's shortest way took them down the front of the shoulder and under the arm:
they closed behind the armpit at y 1.16 m, 23 cm below the shoulder top, the bodice hung low, its
sleeves sat in the armpits and pulled the cuffs off the forearms. That is what Kept stops.

Kept (SimOptions.route_keep, on by default): a routed pair keeps its way round. Each chunk it takes
the best of the ways within 60 deg (KEEP_COS) of the way it last went (square to its line now), where
one leads out; a pair not routed in a chunk (its line clear, near, welded) forgets its way. Why: the
shortest way round flips when a line sinks through the middle of a limb. GarmentCode's jumpsuit
(gc_jumpsuit_mean_all): its left sleeve's over-arm seam first went over the arm; as the sleeve
panels closed the line sank to the arm's axis, the seam was rerouted under the arm within 0.1 s,
closed there, the sleeve tube closed in front of the arm around nothing and hung off it at the
shoulder. Kept, the sleeve closes round the arm. With Square, the far shoulder pairs that Square sends
over the top stay on top when they come nearer than SQUARE_GAP: s000's shoulders close on the
shoulders (y 1.43 m at 0.8 s) and it is 40 mm open at the 60 s CPU cap (its cuffs, 21.9 cm round on
a 25-27 cm upper arm), against 75 mm; s032 is all welded at 1.35 s and 0.60 mm open in the drape at
the cap (94 mm). A run whose pairs never flip is unchanged: the bundled T-shirt's final state is
bit-identical (5,376 steps), with Square too (its routed pairs are under SQUARE_GAP).

Cleft (SimOptions.route_cleft, opt-in): on a body whose thighs touch (engine.legcleft finds the
cleft), a pair whose line is deepest below the crotch (the cleft's top + CLEFT_MARGIN: the legs)
takes its shortest way out, not one square to its seam. Why: a trouser's inseam runs down the leg,
so square to it is sideways; GarmentCode places the inseams' tops at the body's midline (x 1-21 mm)
near its crotch, where mean_all's thighs are 7-16 mm apart, and those pairs' lines (front panel to
back, 45 cm) were sent round the outside of a thigh: s013's crotch junction was dragged down the
right leg (y 0.63 m, x -0.07 to -0.17 m at 1.24 s of sewing), its inseam and crotch seams 13-14 cm
open at their strain caps, and the routed pulls slid the trousers 47 cm down. The shortest way is
down, between the legs. Measured (60 s CPU cap, loaded host, against main's corpus row): s013 from
capped 58 mm open, 119 crossings, travel -469 mm to equilibrium at 50.8 CPU s, 0.55 mm, 0 crossings,
travel -50 mm, but 1.32 % long (route_square off everywhere: 0.50 mm, 1.02 %, 0 crossings, -59 mm;
s006 then still slid, -506 mm); s037 1.41 -> 1.24 mm, 8.4 -> 8.8 %, 11 -> 10 crossings; the bundled
trousers 41,280 -> 40,384 steps (gap 0.265 mm, 0.25 % long). An earlier form (only pairs deepest in
the cleft's strip) left s013 sliding (-455 mm, 69 mm open). This form costs s006 (1.06 -> 1.34 mm,
0.8 -> 3.7 %, 62 -> 87 crossings, still sliding -506 mm: not its routes) and s020 (1.24 -> 0.93 mm
but 1.7 -> 4.4 %, travel -528 -> +173 mm); not run on the skirts and dresses (their hems and godets
route below the crotch too): opt-in.

Side: a seam closes on the side of the limb away from the fabric that already joins its two sides.
A sleeve's front and back panels, placed in front of and behind the arm, are sewn over the top and
under it: the underarm seam taken over the top would close around nothing, and its pull presses
the panels onto the arm and stalls (GarmentCode's s007 routed half of each underarm seam over the
arm and half under: the seam's common way only 0.25-0.38 coherent at 0.5-0.75 s of sewing). What
joins the two sides: the seam's partners (seam_partners), the other seams between the same two
pieces that do not continue it (touch it on neither outline) and lie across the pieces from it
(more than ACROSS_DEG off its line; a waist sewn in parts between darts is one line: GarmentCode's
s018 routed such parts away from each other); the pairs are routed away from their partners' centre. A seam within one piece (its two edges sewn into a tube) is joined by the piece
itself: its pairs are routed away from their fabric (fabric_probes: a particle two cells in from
each bonding point). A seam with neither (a crotch between two legs' panels, a cuff) keeps the
shortest way round. A pair whose best way round (shortest, weighted by its seam's) leads towards
that fabric (more than square to the way away from it) takes the best of the others instead, if
one leads out; a pair whose best way is already away keeps it. Opt-in (SimOptions.route_side):
it closed GarmentCode's s013 trousers (crotch and legs: 1.6 mm, all welded, at a 60 s CPU cap;
106 mm open without it), but on the s018 jumpsuit it redirected the torso's side seams and the trouser legs' seams
and left 96 mm open at a 60 s CPU cap (2.3 mm with the shortest ways at the same time), and it
did not close s007's underarm seams (75-88 mm open against 81 mm: at their strain cap they stay
open around the arm, the sleeve twisted on it). Measured again once the guard let held contacts
run (60 s CPU cap): s013 converges (0.76 mm, all welded at 1.03 s, but 4.1 % long and 8
crossings), s006 is capped without a blow-up (1.14 mm, 1.85 % long), s002 needs 85,952 steps
instead of 65,920 (its left underarm seam, whose shortest way leads over the arm, cosine 0.82 with
the way to its partner, goes under it), s018 is left 92 mm open; the T-shirt and the trousers are
unchanged (5,376 and 40,896 steps). Those cases do not separate by how far the shortest way leads
towards the fabric: s013's and s018's crotch seams and s002's underarm seam all have a median cosine
of 0.82-0.85.
"""

from __future__ import annotations

import math

import numpy as np

ROUTE_MIN_GAP = 0.02  # m: nearer pairs are pulled straight (the linear range and contact handle them)
ROUTE_SAMPLES = 9  # points along each line sampled for its deepest point
ROUTE_DIRS = 8  # directions square to the line tried from its deepest point
ROUTE_STEPS = np.array([0.01, 0.02, 0.03, 0.04, 0.06, 0.08, 0.12, 0.16, 0.24, 0.32])  # m along each
ROUTE_COHERENCE = 0.3  # preference for the seam's common way round (0: each pair its shortest)
ROUTE_CLEAR = 0.01  # m: waypoints lie this far beyond the collision skin
SQUARE_MIN = 0.3  # a seam direction less than this share square to the pair's line is none (route_square)
# route_square only for pairs this far apart: the slide along the seam grows with the way a pair
# travels on its route (GarmentCode's shoulders slid off at 20-55 cm); the bundled T-shirt's routed
# pairs (13-15 cm at most) keep the shortest way (rule from 0 cm: 5,376 -> 6,720 steps; from 10 cm 5,312)
SQUARE_GAP = 0.15
SQUARE_SLACK_DEG = 1.0  # route_square: ways round within this of square to the seam's direction
KEEP_COS = 0.5  # route_keep: a routed pair's next way round stays within 60 deg of its last one
ROUTE_SIDE_MIN = 0.5  # |fabric direction (fabric_sides, up to 2) square to the line| below this: no side known
PROBE_CELLS = 2.0  # fabric probes lie this many cells in from their bonding point
TOUCH_CELLS = 1.5  # seams whose ends lie this close along a piece's outline continue each other
ACROSS_DEG = 45.0  # a partner seam lies more than this off a seam's own line, across its pieces


def seam_partners(model) -> np.ndarray:
    """(S, S) bool: seam t is a partner of seam s if it joins the same two pieces and touches s on
    neither piece's outline (no end of one within TOUCH_CELLS cells of an end of the other, along
    the outline) and lies across the pieces from it (_across, on each piece, from either seam's
    view): it joins the two sides elsewhere (a sleeve's top seam for its underarm seam),
    rather than continuing s (a centre front sewn as two stitches). Seams within one piece have
    none (the piece itself joins their sides: fabric_sides)."""
    pts = model.pts
    S = len(model.seam_names)
    ends = np.zeros((S, 2, 2))  # arc length of each side's first and last bonding point
    for s in range(S):
        for side in (0, 1):
            m = np.nonzero((pts.seam == s) & (pts.side == side))[0]
            ends[s, side] = pts.s[m[pts.order[m].argmin()]], pts.s[m[pts.order[m].argmax()]]
    mid, chord = _side_lines(model)
    pieces = [tuple(sorted(p)) for p in model.seam_pieces]
    out = np.zeros((S, S), bool)
    for s in range(S):
        for t in range(S):
            if t == s or pieces[t] != pieces[s] or pieces[s][0] == pieces[s][1]:
                continue
            same = [(i, j) for i in (0, 1) for j in (0, 1) if model.seam_pieces[t][j] == model.seam_pieces[s][i]]
            out[s, t] = (not any(_touch(model, model.seam_pieces[s][i], ends[s, i], ends[t, j]) for i, j in same)
                         and all(_across(mid[s, i], chord[s, i], mid[t, j]) or _across(mid[t, j], chord[t, j], mid[s, i])
                                 for i, j in same))
    return out


def _side_lines(model) -> tuple[np.ndarray, np.ndarray]:
    """(S, 2, 2) each seam side's middle (the mean of its bonding points) and chord (last minus
    first bonding point), in its piece's pattern plane."""
    pts = model.pts
    S = len(model.seam_names)
    mid, chord = np.zeros((S, 2, 2)), np.zeros((S, 2, 2))
    for s in range(S):
        for side in (0, 1):
            m = pts.side_points(s, side)
            mid[s, side], chord[s, side] = pts.uv[m].mean(axis=0), pts.uv[m[-1]] - pts.uv[m[0]]
    return mid, chord


def _across(mid: np.ndarray, chord: np.ndarray, other: np.ndarray) -> bool:
    """Whether `other` (2,) lies across the piece from a seam side (its middle and chord, 2,):
    more than ACROSS_DEG off the side's own line, as a sleeve's top seam lies from its underarm seam.
    Seams that lie along each other's line (a waist sewn in parts between darts) are not."""
    v = other - mid
    nv, nc = np.linalg.norm(v), np.linalg.norm(chord)
    return bool(nv > 0 and nc > 0 and abs(v @ chord) < math.cos(math.radians(ACROSS_DEG)) * nv * nc)


def _touch(model, piece: int, e1: np.ndarray, e2: np.ndarray) -> bool:
    """Whether an end of e1 (2,) lies within TOUCH_CELLS cells of an end of e2, along the outline."""
    g = model.pieces[piece].grid
    L = g.outline.length
    d = np.abs(e1[:, None] - e2[None, :]) % L
    return bool((np.minimum(d, L - d) <= TOUCH_CELLS * g.cell).any())


def fabric_probes(model) -> np.ndarray:
    """(k,) int64: for each embedded point of `model` (bonding and hem), the flat index of a live
    particle of its own piece about PROBE_CELLS cells in from it (towards the centroid of the
    piece's particles within that radius: into the fabric), or -1 if its piece has none."""
    from scipy.spatial import cKDTree
    pts = model.pts
    probe = np.full(len(pts.uv), -1, np.int64)
    pid = model.piece_id.reshape(-1)
    live = model.mass.reshape(-1) > 0
    uv = model.uv.reshape(-1, 2)
    for p, info in enumerate(model.pieces):
        nodes = np.nonzero(live & (pid == p))[0]
        mine = np.nonzero(pts.piece == p)[0]
        if len(nodes) == 0 or len(mine) == 0:
            continue
        tree = cKDTree(uv[nodes])
        r = PROBE_CELLS * info.grid.cell
        near = tree.query_ball_point(pts.uv[mine], r)
        cen = np.array([uv[nodes[i]].mean(axis=0) if len(i) else q for i, q in zip(near, pts.uv[mine])])
        d = cen - pts.uv[mine]
        n = np.linalg.norm(d, axis=1)
        tgt = pts.uv[mine] + r * d / np.maximum(n, 1e-12)[:, None]
        probe[mine] = nodes[tree.query(tgt)[1]]
    return probe


def fabric_sides(x: np.ndarray, xe: np.ndarray, probe: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray,
                 pair_seam: np.ndarray, partners: np.ndarray, one_piece: np.ndarray) -> np.ndarray:
    """(P, 3): per pair, where the fabric that joins its two sides lies (module docstring), at
    particle positions x (N, 3) and embedded positions xe (k, 3): twice the unit direction from the
    pair's middle to its seam's partners' centre (partners: seam_partners); for a seam within one
    piece (one_piece (S,) bool) without partners, the sum of the unit directions from each side's
    bonding point to its fabric probe (fabric_probes); 0 (no side) otherwise."""
    S = len(partners)
    mid = 0.5 * (xe[pair_a] + xe[pair_b])
    tot = np.zeros((S, 3))
    np.add.at(tot, pair_seam, mid)
    cnt = np.bincount(pair_seam, minlength=S).astype(np.float64)
    pw = partners.astype(np.float64)
    n = pw @ cnt
    cen = (pw @ tot) / np.maximum(n, 1.0)[:, None]
    d = cen[pair_seam] - mid
    out = np.where((n > 0)[pair_seam, None], 2.0 * d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None], 0.0)
    own = (one_piece & (n == 0))[pair_seam]
    if own.any():
        for e in (pair_a, pair_b):
            pr = probe[e]
            v = np.where((pr >= 0)[:, None], x[np.maximum(pr, 0)] - xe[e], 0.0)
            out[own] += (v / np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None])[own]
    return out


def pair_neighbours(pair_seam: np.ndarray, order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P,), (P,) int64: each pair's previous and next pair along its seam (by `order`, the
    pairs' order along side a; a seam's first pair is its own previous, its last its own next)."""
    P = len(pair_seam)
    prev, nxt = np.arange(P), np.arange(P)
    for s in np.unique(pair_seam):
        m = np.nonzero(pair_seam == s)[0]
        m = m[np.argsort(order[m], kind="stable")]
        prev[m[1:]], nxt[m[:-1]] = m[:-1], m[1:]
    return prev, nxt


def seam_tangents(xe: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray, prev: np.ndarray,
                  nxt: np.ndarray) -> np.ndarray:
    """(P, 3): each pair's seam direction, the difference of its neighbours' midpoints (the mean
    of both sides' lines); 0 for a seam of one pair."""
    mid = 0.5 * (xe[pair_a] + xe[pair_b])
    return mid[nxt] - mid[prev]


def _square_dirs(u: np.ndarray, tangent: np.ndarray | None = None) -> np.ndarray:
    """(n, ROUTE_DIRS, 3): unit directions square to each line direction u (n, 3), evenly round it;
    with `tangent` (n, 3), the first direction is the seam's own direction square to u (where it
    has one), so that ROUTE_DIRS / 4 and 3 ROUTE_DIRS / 4 are square to the seam too."""
    ref = np.where(np.abs(u[:, 1:2]) < 0.9, np.array([[0.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))
    e1 = np.cross(u, ref)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    if tangent is not None:
        tq = tangent - np.einsum("nk,nk->n", tangent, u)[:, None] * u
        tn = np.linalg.norm(tq, axis=1)
        ok = tn > SQUARE_MIN * np.maximum(np.linalg.norm(tangent, axis=1), 1e-12)
        e1[ok] = tq[ok] / tn[ok, None]
    e2 = np.cross(u, e1)
    ang = 2 * np.pi * np.arange(ROUTE_DIRS) / ROUTE_DIRS
    return np.cos(ang)[None, :, None] * e1[:, None, :] + np.sin(ang)[None, :, None] * e2[:, None, :]


def _along(dirs: np.ndarray, tangent: np.ndarray) -> np.ndarray:
    """(n, D): inf for the directions more than SQUARE_SLACK_DEG off square to the seam's own
    direction `tangent` (n, 3), 1 for the rest and where the seam has no direction."""
    tn = np.linalg.norm(tangent, axis=1)
    c = np.abs(np.einsum("ndk,nk->nd", dirs, tangent / np.maximum(tn, 1e-12)[:, None]))
    return np.where((c > math.sin(math.radians(SQUARE_SLACK_DEG))) & (tn > 0)[:, None], np.inf, 1.0)


def _away(dirs: np.ndarray, u: np.ndarray, fabric: np.ndarray) -> np.ndarray:
    """(n, D): inf for the directions that lead towards the pair's fabric (more than square to the
    way away from it), 1 for the rest and wherever the side is not known."""
    f = fabric - np.einsum("nk,nk->n", fabric, u)[:, None] * u
    fn = np.linalg.norm(f, axis=1)
    towards = np.einsum("ndk,nk->nd", dirs, f / np.maximum(fn, 1e-12)[:, None]) > 1e-9
    return np.where(towards & (fn >= ROUTE_SIDE_MIN)[:, None], np.inf, 1.0)


def _kept(dirs: np.ndarray, u: np.ndarray, way: np.ndarray) -> np.ndarray:
    """(n, D): inf for the directions more than acos(KEEP_COS) off a pair's last way round `way`
    (n, 3; taken square to the line u), 1 for the rest and where the pair has no last way."""
    w = way - np.einsum("nk,nk->n", way, u)[:, None] * u
    wn = np.linalg.norm(w, axis=1)
    c = np.einsum("ndk,nk->nd", dirs, w / np.maximum(wn, 1e-12)[:, None])
    return np.where((c < KEEP_COS) & (wn > 0.5)[:, None], np.inf, 1.0)


def update_routes(body, xe: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray, pair_seam: np.ndarray,
                  n_seams: int, welded: np.ndarray, skin: float, route: np.ndarray,
                  routed: np.ndarray, fabric: np.ndarray | None = None,
                  tangent: np.ndarray | None = None, way: np.ndarray | None = None, cleft=None) -> int:
    """Set route (P, 3) and routed (P,) uint8 in place from the embedded positions xe (k, 3): a
    pair whose line comes within `skin` of the body gets a waypoint ROUTE_CLEAR beyond the skin,
    on the side away from its fabric (P, 3: fabric_sides; None: any side); with `tangent` (P, 3:
    seam_tangents) square to its seam's own direction where a way round leads out so; with `way`
    (P, 3, in/out: each pair's last way round, a unit vector, 0 for none) within 60 deg of the way it
    last went, where one leads out (module docstring: Kept); with `cleft` (engine.legcleft.Cleft) a
    pair whose line is deepest in the strip between touching thighs takes its shortest way, not one
    square to its seam (module docstring: Cleft); returns the number of pairs routed."""
    clear = skin + ROUTE_CLEAR
    routed[:] = 0
    a, b = xe[pair_a], xe[pair_b]
    d = b - a
    dist = np.linalg.norm(d, axis=1)
    cand = np.nonzero((welded == 0) & (dist > ROUTE_MIN_GAP))[0]
    if len(cand) == 0:
        if way is not None:
            way[:] = 0.0
        return 0
    t = (np.arange(ROUTE_SAMPLES) + 0.5) / ROUTE_SAMPLES
    pts = a[cand, None, :] + t[None, :, None] * d[cand, None, :]
    phi, _ = body.sample(pts.reshape(-1, 3))
    phi = phi.reshape(len(cand), ROUTE_SAMPLES)
    k = np.argmin(phi, axis=1)
    hit = phi[np.arange(len(cand)), k] < skin
    if not hit.any():
        if way is not None:
            way[:] = 0.0  # no pair routed: all forget their way
        return 0
    cand, k = cand[hit], k[hit]
    n = len(cand)
    u = d[cand] / dist[cand, None]
    deep = a[cand] + t[k][:, None] * d[cand]
    tq = None if tangent is None else np.where((dist[cand] >= SQUARE_GAP)[:, None], tangent[cand], 0.0)
    if tq is not None and cleft is not None:  # on the legs (below the crotch): the shortest way, not round a leg
        from .legcleft import CLEFT_MARGIN
        tq[deep[:, 1] <= cleft.y_hi + CLEFT_MARGIN] = 0.0
    dirs = _square_dirs(u, tq)  # (n, D, 3)
    probe = deep[:, None, None, :] + ROUTE_STEPS[None, None, :, None] * dirs[:, :, None, :]  # (n, D, S, 3)
    ph, _ = body.sample(probe.reshape(-1, 3))
    out = ph.reshape(n, ROUTE_DIRS, len(ROUTE_STEPS)) >= clear
    first = np.where(out.any(axis=2), out.argmax(axis=2), len(ROUTE_STEPS))  # (n, D) first step out
    exit_d = np.append(ROUTE_STEPS, np.inf)[first]
    # the seam's common way round: its pairs' directions weighted by how soon they lead out
    wgt = np.where(np.isfinite(exit_d), 1.0 / np.maximum(exit_d, 1e-3), 0.0)
    mean = np.zeros((n_seams, 3))
    np.add.at(mean, pair_seam[cand], (wgt[:, :, None] * dirs).sum(axis=1))
    m = mean[pair_seam[cand]]
    mn = np.linalg.norm(m, axis=1)
    cos = np.einsum("ndk,nk->nd", dirs, m / np.maximum(mn, 1e-12)[:, None])
    score = exit_d * (1.0 - ROUTE_COHERENCE * cos)
    if tq is not None:  # square to the seam where one of those leads out: not along the seam's line
        sq = score * _along(dirs, tq)
        use = np.isfinite(sq).any(axis=1)
        score = np.where(use[:, None], sq, score)
    if way is not None:  # a pair routed before keeps its way round, where one near it leads out
        kept = score * _kept(dirs, u, way[cand])
        use = np.isfinite(kept).any(axis=1)
        score = np.where(use[:, None], kept, score)
    best = np.argmin(score, axis=1)
    if fabric is not None:  # a way round towards the fabric that joins the sides: the best way away
        # from it instead, if one leads out
        sided = score * _away(dirs, u, fabric[cand])
        redo = ~np.isfinite(sided[np.arange(n), best]) & np.isfinite(sided).any(axis=1)
        best[redo] = np.argmin(sided[redo], axis=1)
    ok = np.isfinite(exit_d[np.arange(n), best])
    rows = np.nonzero(ok)[0]
    route[cand[rows]] = probe[rows, best[rows], first[rows, best[rows]]]
    routed[cand[rows]] = 1
    if way is not None:  # the ways taken, for the next chunk; pairs not routed now forget theirs
        way[routed == 0] = 0.0
        way[cand[rows]] = dirs[rows, best[rows]]
    return len(rows)
