"""engine.selfcontact: particle-particle self-collision of the cloth.

Scenes are free particles (no cloth forces) stepped by x += h v, then self_contact, so every
effect seen is the contact's own: two sheets driven into each other, a sheet folded onto itself,
compressed fabric (excluded linked neighbours, colliding 2-step ones), a seam's coincident edges (excluded), momentum, the
Verlet list's completeness against brute force, the overflow fallback, and bit-for-bit repeats.
"""

from __future__ import annotations

import numpy as np
import pytest

from engine.model import build_model
from engine.pattern import load_pattern
from engine.selfcontact import (EXCLUDE_REACH, EXCLUDE_STEPS, RADIUS_FACTOR, SEAM_EXCLUDE_REACH, ZONE_SLOPE,
                                SelfContact, fabric_exclusions, fabric_graph, seam_zone, single_seam_zone)

B = 0.005  # m: the cell of every scene here (0.5 cm)
H_STEP = 1e-4  # s


def _square(name: str, size: float = 10.0, z_cm: float = 0.0, dx_cm: float = 0.0, dy_cm: float = 0.0) -> dict:
    return {"name": name, "outline": [[0, 0], [size, 0], [size, size], [0, size]],
            "placement": {"translation": [dx_cm, dy_cm, z_cm]}}


def _model(pieces, seams=(), cell_cm: float = B * 100):
    return build_model(load_pattern({"units": "cm", "cell_size": cell_cm, "pieces": list(pieces),
                                     "seams": list(seams)}))


def _state(model):
    N = model.H * model.W
    return np.ascontiguousarray(model.x0.reshape(N, 3).copy()), np.zeros((N, 3))


def _live(model):
    return model.inv_mass.reshape(-1) > 0


def _run(sc, x, v, live, steps, h=H_STEP, each=None):
    hits = []
    for k in range(steps):
        x[live] += h * v[live]
        hits.append(sc.apply(x, v, h))
        if each is not None:
            each(k)
    return hits


def _brute_pairs(model, x, dist):
    """Every non-excluded live pair (p < q) closer than dist, by brute force (scenes of uncut,
    unsewn squares: the exclusion is the grid box |di|, |dj| <= EXCLUDE_STEPS)."""
    live = np.nonzero(_live(model))[0]
    W = model.W
    xl = x[live]
    d = np.linalg.norm(xl[:, None, :] - xl[None, :, :], axis=2)
    a, b = np.nonzero(np.triu(d < dist, 1))
    p, q = live[a], live[b]
    pid = model.piece_id.reshape(-1)
    near = (pid[p] == pid[q]) & (np.abs(p // W - q // W) <= EXCLUDE_STEPS) & (np.abs(p % W - q % W) <= EXCLUDE_STEPS)
    keep = ~near
    return set(zip(p[keep].tolist(), q[keep].tolist()))


def _excluded_set(sc, p):
    return set(sc.ex_nbr[sc.ex_ptr[p]:sc.ex_ptr[p + 1]].tolist())


def test_default_radius_between_half_diagonal_and_cell():
    model = _model([_square("a")])
    sc = SelfContact(model)
    assert sc.r == pytest.approx(RADIUS_FACTOR * B)
    assert B / np.sqrt(2) < sc.r < B


def test_two_sheets_driven_together_never_cross_and_rest_at_r():
    model = _model([_square("a"), _square("b", z_cm=0.5)])  # 5 mm apart, grids aligned
    sc = SelfContact(model)
    x, v = _state(model)
    live = _live(model)
    pid = model.piece_id.reshape(-1)
    a, b = np.nonzero(pid == 0)[0], np.nonzero(pid == 1)[0]
    assert len(a) == len(b) and np.allclose(x[a, :2], x[b, :2])  # b[k] lies straight above a[k]
    v[a, 2], v[b, 2] = 1.0, -1.0
    m = model.mass.reshape(-1)
    p0 = (m[:, None] * v).sum(axis=0)
    gaps = []
    _run(sc, x, v, live, 300, each=lambda k: gaps.append((x[b, 2] - x[a, 2]).min()))
    assert min(gaps) > 0.0  # z order kept at every step, for every pair above each other
    sep = np.linalg.norm(x[b] - x[a], axis=1)
    assert sep.min() >= sc.r * (1 - 1e-6)
    assert sep.max() <= sc.r * (1 + 1e-6)  # and they stop AT r (speculative contact, no bounce)
    assert np.abs(v[live]).max() < 1e-9  # inelastic: equal masses, opposite speeds -> at rest
    np.testing.assert_allclose((m[:, None] * v).sum(axis=0), p0, rtol=0, atol=1e-12 * m.sum())
    assert sc.overflows == 0


def test_sheets_placed_overlapping_part_at_most_push_speed_h_per_step():
    """Two sheets placed 1 mm apart (r = 4.25 mm): parted to r gradually, never by more than
    PUSH_SPEED x h a step (pushed at once, GarmentCode's overlapping cuffs blew up)."""
    from engine.selfcontact import PUSH_SPEED

    model = _model([_square("a"), _square("b", z_cm=0.1)])
    sc = SelfContact(model)
    x, v = _state(model)
    live = _live(model)
    pid = model.piece_id.reshape(-1)
    a, b = np.nonzero(pid == 0)[0], np.nonzero(pid == 1)[0]
    seps = []
    _run(sc, x, v, live, 300, each=lambda k: seps.append((x[b, 2] - x[a, 2]).min()))
    steps = np.diff(np.r_[0.001, seps])
    assert steps.max() <= PUSH_SPEED * H_STEP * (1 + 1e-9)  # each sheet moves half of it
    assert seps[0] < 0.002 and seps[-1] == pytest.approx(sc.r, rel=1e-6)  # gradually, then at r


def test_offset_sheets_through_the_square_centres_never_cross():
    # b's particles sit over the middle of a's grid squares (b / sqrt(2) from four corners): the
    # case that needs r > b / sqrt(2). Free particles would be squeezed sideways out of the way
    # (no cloth holds a square together here), so both sheets move on rails, along z only: flat,
    # rigid sheets.
    model = _model([_square("a", size=6), _square("b", size=6, z_cm=0.5, dx_cm=0.25, dy_cm=0.25)])
    sc = SelfContact(model)
    x, v = _state(model)
    live = _live(model)
    pid = model.piece_id.reshape(-1)
    a, b = np.nonzero(pid == 0)[0], np.nonzero(pid == 1)[0]
    xy0 = x[:, :2].copy()
    v[a, 2], v[b, 2] = 1.0, -1.0
    dxy = np.linalg.norm(x[b][:, None, :2] - x[a][None, :, :2], axis=2)
    ib, ia = np.nonzero(dxy < B)  # the pairs "above each other"
    worst = []

    def rails(k):
        x[:, :2] = xy0
        v[:, :2] = 0.0
        worst.append((x[b[ib], 2] - x[a[ia], 2]).min())

    _run(sc, x, v, live, 400, each=rails)
    assert min(worst) > 0.0
    # every pair ends (nearly: several contacts per particle, one sweep per step) r apart, so a
    # particle over a square's centre stays sqrt(r^2 - b^2 / 2) = 0.47 b above its plane
    assert np.linalg.norm(x[b[ib]] - x[a[ia]], axis=1).min() >= sc.r * (1 - 1e-3)


def test_folded_sheet_keeps_its_halves_apart():
    # one piece, 20 x 10 cm, folded at its middle column jc: column jc + k lies 3 mm above jc - k
    model = _model([{"name": "s", "outline": [[0, 0], [20, 0], [20, 10], [0, 10]]}])
    sc = SelfContact(model)
    x, v = _state(model)
    live = _live(model)
    W = model.W
    j = np.arange(model.H * W) % W
    jc = int(round(0.10 / B))
    top = live & (j > jc)
    x[top, 0] = 2 * jc * B - x[top, 0]
    x[top, 2] = 0.003
    # the mirror partner below every top particle, and which pairs the contact sees (|dj| > 1)
    flat = {(round(x[p, 0] / B), round(x[p, 1] / B)): p for p in np.nonzero(live & (j < jc))[0]}
    tp = np.array([p for p in np.nonzero(top)[0] if 2 * (j[p] - jc) > EXCLUDE_STEPS])
    bp = np.array([flat[(round(x[p, 0] / B), round(x[p, 1] / B))] for p in tp])
    v[tp, 2] = -1.0  # the upper half pressed down onto the lower
    gaps = []
    _run(sc, x, v, live, 200, each=lambda k: gaps.append((x[tp, 2] - x[bp, 2]).min()))
    assert min(gaps) > 0.0
    assert np.linalg.norm(x[tp] - x[bp], axis=1).min() >= sc.r * (1 - 1e-6)
    assert (j[tp] == jc + 1).any()  # even the pair next to the crease, 2 steps apart in the fabric
    # the crease column itself (linked to both halves) was not touched by the contact
    assert np.array_equal(x[live & (j == jc), 2], np.zeros((live & (j == jc)).sum()))


@pytest.mark.parametrize("squeeze", [1.0, 0.6])
def test_grid_neighbours_are_never_pushed(squeeze):
    # linked neighbours (rest b and b sqrt 2) are excluded: at rest with a radius reaching past
    # b sqrt 2 (not 2 b), and compressed to 0.6 (diagonals at 0.85 b) with the default one
    model = _model([_square("a")])
    sc = SelfContact(model, radius=1.8 * B) if squeeze == 1.0 else SelfContact(model)
    x, v = _state(model)
    x *= squeeze
    rng = np.random.default_rng(3)
    live = _live(model)
    v[live] = rng.normal(0.0, 1.0, (live.sum(), 3))
    x1, v1 = x.copy(), v.copy()
    for _ in range(3):
        assert sc.apply(x1, v1, H_STEP) == 0
    assert np.array_equal(x1, x) and np.array_equal(v1, v)


def test_two_grid_steps_apart_do_collide():
    model = _model([_square("a")])
    sc = SelfContact(model)
    x, v = _state(model)
    x *= 0.4  # 2 b -> 0.8 b < r: a patch crumpled within a cell, pairs 2 steps apart are in contact
    assert sc.apply(x, v, H_STEP) > 0


def _scrambled_two_sheets(seed=0, jitter=0.6e-3, speed=0.5):
    model = _model([_square("a", size=8), _square("b", size=8, z_cm=0.3, dx_cm=0.13, dy_cm=0.31)])
    x, v = _state(model)
    live = _live(model)
    rng = np.random.default_rng(seed)
    x[live] += rng.normal(0.0, jitter, (live.sum(), 3))
    v[live] = rng.normal(0.0, speed, (live.sum(), 3))
    return model, x, v, live


def test_momentum_and_centre_of_mass_are_conserved():
    model, x, v, live = _scrambled_two_sheets()
    # unequal masses: scale one sheet's density
    mass = np.where(model.piece_id == 1, 3.0 * model.mass, model.mass)
    model = model.replaced(mass=mass, inv_mass=np.where(mass > 0, 1.0 / np.where(mass > 0, mass, 1.0), 0.0))
    sc = SelfContact(model)
    m = model.mass.reshape(-1)
    p0, c0 = (m[:, None] * v).sum(axis=0), (m[:, None] * x).sum(axis=0)
    hits = sc.apply(x, v, H_STEP)
    assert hits > 50
    scale_p = (m[:, None] * np.abs(v)).sum()
    np.testing.assert_allclose((m[:, None] * v).sum(axis=0), p0, rtol=0, atol=1e-12 * scale_p)
    np.testing.assert_allclose((m[:, None] * x).sum(axis=0), c0, rtol=0, atol=1e-12 * m.sum())


def test_corrections_remove_approach_and_never_add_energy():
    model, x, v, live = _scrambled_two_sheets(seed=1)
    sc = SelfContact(model)
    m = model.mass.reshape(-1)
    ke0 = 0.5 * (m[:, None] * v * v).sum()
    sc.apply(x, v, H_STEP)
    assert 0.5 * (m[:, None] * v * v).sum() <= ke0


def test_verlet_list_holds_every_pair_in_reach():
    model, x, v, live = _scrambled_two_sheets(seed=2, jitter=0.3e-3, speed=0.1)
    sc = SelfContact(model)
    reach = sc.r + sc.margin
    for k in range(60):
        x[live] += 5e-4 * v[live]  # up to ~0.1 mm a step: inner rebuilds every ~3 steps, outer every ~10
        before = x.copy()
        sc.apply(x, v, 5e-4)
        need = _brute_pairs(model, before, reach)
        for name, lst, n in (("outer", sc.pairs, sc.n_pairs), ("inner", sc.ipairs, sc.n_inner)):
            have = set(map(tuple, lst[:n].tolist()))
            have |= {(q, p) for p, q in have}
            assert need <= have, f"step {k}: {len(need - have)} pairs in reach missing from the {name} list"
    assert 1 < sc.builds < sc.inner_builds < 60


def test_overflow_falls_back_to_the_hash_with_the_same_result():
    model, x, v, live = _scrambled_two_sheets(seed=4)
    big, small = SelfContact(model), SelfContact(model, pairs_per_particle=0)  # capacity 1024
    x2, v2 = x.copy(), v.copy()
    h1 = big.apply(x, v, H_STEP)
    h2 = small.apply(x2, v2, H_STEP)
    assert big.n_pairs > 1024 and small.overflows == 1 and big.overflows == 0
    assert h1 == h2 and np.array_equal(x, x2) and np.array_equal(v, v2)


def test_bit_identical_across_runs():
    def once():
        model, x, v, live = _scrambled_two_sheets(seed=5)
        sc = SelfContact(model)
        hits = _run(sc, x, v, live, 80)
        return x, v, hits, sc.builds

    xa, va, ha, ba = once()
    xb, vb, hb, bb = once()
    assert ha == hb and ba == bb and sum(ha) > 0
    assert np.array_equal(xa, xb) and np.array_equal(va, vb)


def test_sewn_edges_are_excluded_across_their_seam():
    # b's left edge placed right onto a's right edge: the seam's tie particles coincide
    seam = {"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
            "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}
    model = _model([_square("a"), _square("b", dx_cm=10.0)], [seam])
    x, v = _state(model)
    sc = SelfContact(model)
    live = np.nonzero(_live(model))[0]
    on = live[np.abs(x[live, 0] - 0.10) < 1e-9]  # both pieces' particles on the seam line
    pid = model.piece_id.reshape(-1)
    for p in on:  # each is excluded from the other side's particle at its place
        q = on[(pid[on] != pid[p]) & (np.abs(x[on, 1] - x[p, 1]) < 1e-9)]
        assert len(q) == 1 and int(q[0]) in _excluded_set(sc, p)
    x1, v1 = x.copy(), v.copy()
    assert sc.apply(x1, v1, H_STEP) == 0
    assert np.array_equal(x1, x)
    # without the exclusion the coincident edges are pushed apart
    assert SelfContact(model, exclude_seams=False).apply(x.copy(), v.copy(), H_STEP) > 0


def test_seam_junction_pieces_not_sewn_to_each_other_are_excluded():
    # three flat squares meeting at one corner: A-B sewn along x = 10, A-C along y = 10; B's and
    # C's corners lie on A's (an armpit: front, back and sleeve) though no seam joins B and C
    seams = [{"name": "ab", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
              "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}},
             {"name": "ac", "a": {"piece": "a", "from": 2, "to": 3, "dir": "+"},
              "b": {"piece": "c", "from": 1, "to": 0, "dir": "-"}}]
    model = _model([_square("a"), _square("b", dx_cm=10.0), _square("c", dy_cm=10.0)], seams)
    x, v = _state(model)
    pid = model.piece_id.reshape(-1)
    live = _live(model)
    corner = np.nonzero(live & (np.linalg.norm(x[:, :2] - 0.10, axis=1) < 1e-9))[0]
    assert sorted(pid[corner]) == [0, 1, 2]  # the three corners coincide
    sc = SelfContact(model)
    x1, v1 = x.copy(), v.copy()
    assert sc.apply(x1, v1, H_STEP) == 0
    assert np.array_equal(x1, x)
    # B's corner reaches C's through A (the fabric path runs through the third piece)
    cb, cc = corner[pid[corner] == 1][0], corner[pid[corner] == 2][0]
    assert int(cc) in _excluded_set(sc, cb)


def _layered_reference(model, live):
    """Independent reference for the exclusions: scipy's Dijkstra on the fabric graph doubled into
    two layers (a seam tie leads to the other layer: the layer is the parity of the seams crossed),
    parallel edges reduced to their shortest; per live particle the set within EXCLUDE_REACH, and
    within SEAM_EXCLUDE_REACH those on another piece or on the odd layer (across a seam)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    N = model.H * model.W
    gp, gn, gw, gt = fabric_graph(model, ties=True)
    u = np.repeat(np.arange(N), np.diff(gp))
    rows = np.r_[u, u + N]
    cols = np.r_[gn + N * gt, gn + N * (1 - gt)]
    w = np.r_[gw, gw]
    best: dict[tuple[int, int], float] = {}
    for a, b, c in zip(rows.tolist(), cols.tolist(), w.tolist()):
        best[(a, b)] = min(best.get((a, b), np.inf), c)
    keys = list(best)
    A = csr_matrix((np.array([best[k] for k in keys]) + 1e-300, ([k[0] for k in keys], [k[1] for k in keys])),
                   shape=(2 * N, 2 * N))  # (explicit zeros must stay edges)
    D = dijkstra(A, indices=live, limit=max(EXCLUDE_REACH, SEAM_EXCLUDE_REACH))
    pid = model.piece_id.reshape(-1)
    out = []
    for k, p in enumerate(live):
        near = np.minimum(D[k, :N], D[k, N:]) <= EXCLUDE_REACH
        across = (D[k, N:] <= SEAM_EXCLUDE_REACH) | ((pid != pid[p]) & (D[k, :N] <= SEAM_EXCLUDE_REACH))
        out.append(set(np.nonzero(near | across)[0].tolist()) - {int(p)})
    return out


def test_exclusions_are_the_grid_box_on_an_uncut_piece_and_fabric_paths_across_seams():
    """Against the layered reference (_layered_reference); on a square without cuts the lists are
    exactly |di|, |dj| <= EXCLUDE_STEPS (the interior); across a seam paths reach 2 sqrt 2 cells."""
    seam = {"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
            "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}
    model = _model([_square("a", size=4), _square("b", size=4, dx_cm=4.0, z_cm=1.0)], [seam])
    N, W = model.H * model.W, model.W
    live = np.nonzero(_live(model))[0]
    ptr, nbr = fabric_exclusions(model, live)
    for p, ref in zip(live, _layered_reference(model, live)):
        assert set(nbr[ptr[p]:ptr[p + 1]].tolist()) == ref
        assert np.all(np.diff(nbr[ptr[p]:ptr[p + 1]]) > 0)  # sorted (binary search)
    pid = model.piece_id.reshape(-1)
    i, j = live // W, live % W
    inner = live[(pid[live] == 0) & (i >= 2) & (i <= 5) & (j >= 2) & (j <= 3)]  # > 2 steps from the seam
    for p in inner:
        box = {int(q) for q in live if pid[q] == 0 and q != p and abs(q // W - p // W) <= EXCLUDE_STEPS
               and abs(q % W - p % W) <= EXCLUDE_STEPS}
        assert set(nbr[ptr[p]:ptr[p + 1]].tolist()) == box
    # across the seam: the two sides' particles at the seam line are excluded, and those 1 cell in
    # on both sides (2 cells of fabric apart, within 2 sqrt 2); 2 cells in on both (4) are not;
    # in the piece itself 2 steps apart collide (the box above)
    x = model.x0.reshape(N, 3)

    def line(piece, xcm):
        return live[(pid[live] == piece) & (np.abs(x[live, 0] - xcm / 100) < 1e-9)]

    def excl(p):
        return set(nbr[ptr[p]:ptr[p + 1]].tolist())

    a_line, b_line = line(0, 4.0), line(1, 4.0)
    assert len(a_line) and len(b_line)
    assert set(b_line.tolist()) & excl(a_line[3])
    a_in, b_in = line(0, 4.0 - 100 * B), line(1, 4.0 + 100 * B)
    assert int(b_in[3]) in excl(a_in[3])
    a_2, b_2 = line(0, 4.0 - 200 * B), line(1, 4.0 + 200 * B)
    assert not set(b_2.tolist()) & excl(a_2[3])
    # the same side 2 cells apart along the seam line: 2 cells through b too (out and back across
    # the seam), which is not the other side: they collide (the trousers' panels folded through
    # themselves beside their seams when such pairs were excluded)
    y = x[a_line, 1]
    far = a_line[np.abs(y - y[3] - 2 * B) < 1e-9]
    assert len(far) == 1 and int(far[0]) not in excl(a_line[3])


def test_a_seam_folded_to_a_sharp_angle_is_not_pushed_open():
    """A sewn seam is a hinge: the garment holds its two sides at the angle its shape needs (a neck
    point where collar, front and back meet folds them to a few tens of degrees). Piece b, sewn to a
    along x = 10 cm, is folded about the seam line to an angle between the two flat sides: at 30
    degrees no pair is within r outside the exclusions (nothing is pushed, nothing changes); with
    the seam reach of the piece (sqrt 2) the particles one cell from the seam on both sides (2 cells
    of fabric, 2 sin 15 deg = 0.52 cells apart) were pushed against the seam (GarmentCode's s004
    collar: 5-6 such pairs at its corners kept it moving through the whole drape). At 20 degrees the
    sides two cells out (4 cells of fabric, 0.69 cells apart) touch: a fold that sharp collides."""
    seam = {"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
            "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}
    model = _model([_square("a"), _square("b", dx_cm=10.0)], [seam])
    live_m = _live(model)
    pid = model.piece_id.reshape(-1)
    top = live_m & (pid == 1)

    def folded(deg):
        x, v = _state(model)
        d = x[top, 0] - 0.10  # distance from the seam line in b's plane
        x[top, 0] = 0.10 - d * np.cos(np.radians(deg))
        x[top, 2] = d * np.sin(np.radians(deg))
        return x, v

    for deg, pushed in ((30.0, False), (20.0, True)):
        x, v = folded(deg)
        x1, v1 = x.copy(), v.copy()
        hits = SelfContact(model).apply(x1, v1, H_STEP)
        assert (hits > 0) == pushed and np.array_equal(x1, x) != pushed
    x, v = folded(30.0)  # with the piece's reach across the seam too, that fold is pushed open
    sc = SelfContact(model)
    sc.ex_ptr, sc.ex_nbr = fabric_exclusions(model, sc.live, seam_reach=EXCLUDE_REACH)
    assert sc.apply(x, v, H_STEP) > 0


def _sewn_pair():
    seam = {"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
            "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}
    return _model([_square("a"), _square("b", dx_cm=10.0)], [seam])


def test_the_seam_zone_is_the_pairs_excluded_only_through_the_seam_at_radii_graded_by_fabric_distance():
    """Two squares sewn along x = 10 cm, grid lines on the seam: a particle 1 cell from the seam and
    its mirror partner are 2 cells apart in the fabric, excluded only because the path crossed the
    seam (> sqrt 2): a zone pair of radius sin(10 deg) 2 b. The seam line's own particles (0 cells)
    and partners 1 cell apart (1 cell) are link-near: never in the zone. Every zone pair is an
    excluded pair of two pieces, radius min(r, slope D b) with D in (sqrt 2, 2 sqrt 2]."""
    model = _sewn_pair()
    assert len(SelfContact(model).zone_pq) == 0  # the default: the zone off (engine.selfcontact's bisect)
    sc = SelfContact(model, zone_slope=ZONE_SLOPE)
    x = model.x0.reshape(-1, 3)
    pid = model.piece_id.reshape(-1)
    zone = {(int(p), int(q)): r for (p, q), r in zip(sc.zone_pq, sc.zone_r)}
    assert len(zone) and all(p < q and pid[p] != pid[q] for p, q in zone)
    assert all(q in _excluded_set(sc, p) for p, q in zone)
    assert sc.zone_r.min() > ZONE_SLOPE * EXCLUDE_REACH * B * (1 - 1e-9)
    assert sc.zone_r.max() <= min(sc.r, ZONE_SLOPE * SEAM_EXCLUDE_REACH * B) * (1 + 1e-9)

    def at(piece, xcm, ycm):
        near = np.linalg.norm(x[:, :2] - [xcm / 100, ycm / 100], axis=1) < 1e-9
        return int(np.nonzero((pid == piece) & near)[0][0])

    pair = tuple(sorted((at(0, 9.5, 5.0), at(1, 10.5, 5.0))))
    assert zone[pair] == pytest.approx(ZONE_SLOPE * 2 * B, rel=1e-9)
    _, _, ex_d = fabric_exclusions(model, sc.live, distances=True)
    pq, rz = seam_zone(sc.ex_ptr, sc.ex_nbr, ex_d, EXCLUDE_REACH, B, sc.r, slope=ZONE_SLOPE)
    assert np.array_equal(pq, sc.zone_pq) and np.array_equal(rz, sc.zone_r)  # one seam: every pair kept
    pq, rz = seam_zone(sc.ex_ptr, sc.ex_nbr, ex_d, EXCLUDE_REACH, B, sc.r)  # the default slope, 0: nothing walked
    assert pq.shape == (0, 2) and rz.shape == (0,)
    for p, q in ((at(0, 10.0, 5.0), at(1, 10.0, 5.0)), (at(0, 9.5, 5.0), at(1, 10.0, 5.0))):
        assert q in _excluded_set(sc, p) and tuple(sorted((p, q))) not in zone


def test_the_seam_zone_keeps_to_pairs_beside_one_seam():
    """Three pieces sewn a | b | c, b a strip 1 cm (2 cells) wide between two seams, as the strip a
    godet's slit leaves between two godets (GarmentCode s038): every zone pair touching b, and
    every one from a to c through it, lies beside two seams and is left out; beside the one seam
    of two sewn squares every zone pair is kept (single_seam_zone)."""
    one = _sewn_pair()
    sc1 = SelfContact(one, zone_slope=ZONE_SLOPE)
    assert len(sc1.zone_pq) and single_seam_zone(one, sc1.zone_pq, SEAM_EXCLUDE_REACH).all()
    strip = {"name": "b", "outline": [[0, 0], [1, 0], [1, 10], [0, 10]], "placement": {"translation": [10, 0, 0]}}
    seams = [{"name": "ab", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
              "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}},
             {"name": "bc", "a": {"piece": "b", "from": 1, "to": 2, "dir": "+"},
              "b": {"piece": "c", "from": 0, "to": 3, "dir": "-"}}]
    model = _model([_square("a"), strip, _square("c", dx_cm=11.0)], seams)
    sc = SelfContact(model)
    _, _, ex_d = fabric_exclusions(model, sc.live, distances=True)
    pq, _ = seam_zone(sc.ex_ptr, sc.ex_nbr, ex_d, EXCLUDE_REACH, B, sc.r, slope=ZONE_SLOPE)
    keep = single_seam_zone(model, pq, SEAM_EXCLUDE_REACH)
    pid = model.piece_id.reshape(-1)
    on_b = (pid[pq] == 1).any(axis=1)
    a_c = (np.sort(pid[pq], axis=1) == [0, 2]).all(axis=1)
    assert on_b.any() and a_c.any() and (on_b | a_c).all()  # every zone pair is one of the two kinds
    assert not keep.any()


@pytest.mark.parametrize("zone", [True, False, "guard"])
def test_a_seam_folding_shut_does_not_pass_through_itself(zone):
    """Piece b, sewn to a along x = 10 cm, folded 10 degrees above it and swung shut at 1 m/s (a
    seam's fin collapsing, GarmentCode s037's leg seam): the particles 1 cell from the seam on both
    sides (2 cells of fabric, excluded) meet head on. With the seam zone they stop at its radius,
    b's row still above a's; without it (the exclusion alone) they pass through each other."""
    model = _sewn_pair()
    x, v = _state(model)
    if zone == "guard":  # the fold guard instead (fold_guard): the rows one cell out stay in order
        sc = SelfContact(model, fold_gap=0.1)
        assert sc.zone_pq.shape[1] == 4 and len(sc.zone_pq)
    else:
        sc = SelfContact(model, zone_slope=ZONE_SLOPE if zone else None)  # None: the default, off
    live_m = _live(model)
    pid = model.piece_id.reshape(-1)
    top = live_m & (pid == 1)
    d = x[top, 0] - 0.10
    a = np.radians(10.0)
    x[top, 0], x[top, 2] = 0.10 - d * np.cos(a), d * np.sin(a)  # folded back over a
    v[top, 0], v[top, 2] = -d * np.sin(a) * 100.0, -d * np.cos(a) * 100.0  # closing at 100 rad/s
    row_a = np.nonzero(live_m & (pid == 0) & (np.abs(model.x0.reshape(-1, 3)[:, 0] - (0.10 - B)) < 1e-9))[0]
    row_b = np.nonzero(top & (np.abs(model.x0.reshape(-1, 3)[:, 0] - (0.10 + B)) < 1e-9))[0]
    assert len(row_a) == len(row_b) > 10
    lead = []
    _run(sc, x, v, live_m, 100, each=lambda k: lead.append((x[row_b, 2] - x[row_a, 2]).min()))
    assert (min(lead) > 0.0) == bool(zone)


def test_the_fold_guard_leaves_an_open_seam_alone_and_stops_a_fin_passing_through():
    """The fold guard (fold_guard, _fold_guard): piece b folded 30 degrees back over a at the seam,
    at rest: a sharp hinge, not a fin, so nothing is pushed though the outer pairs lie within
    FOLD_FLAT r; then b's row one cell out put 0.2 cells below a's (passed through, the outer rows
    still in order): those pairs are pushed back towards their gap along the outer pairs."""
    from engine.selfcontact import _fold_guard
    model = _sewn_pair()
    x, v = _state(model)
    sc = SelfContact(model, fold_gap=0.1)
    quads, flat, gaps = sc.zone_pq, sc.zone_r[0], sc.zone_r[1:]
    assert quads.shape[1] == 4 and len(quads) and np.allclose(gaps, 0.1 * B)
    pid = model.piece_id.reshape(-1)
    assert (pid[quads[:, 0]] != pid[quads[:, 1]]).all() and (pid[quads[:, 0]] == pid[quads[:, 2]]).all()
    top = _live(model) & (pid == 1)
    d = x[top, 0] - 0.10
    a = np.radians(30.0)
    x[top, 0], x[top, 2] = 0.10 - d * np.cos(a), d * np.sin(a)
    x0 = x.copy()
    assert _fold_guard(x, v, sc.inv_mass, quads, gaps, flat, 1.0 / H_STEP) == 0 and np.array_equal(x, x0)
    x0r = model.x0.reshape(-1, 3)
    inner_b = top & (np.abs(x0r[:, 0] - (0.10 + B)) < 1e-9)
    x[inner_b, 2] = -0.2 * B  # below a's row (z = 0): passed through
    g0 = (x[quads[:, 0]] - x[quads[:, 1]]) * np.sign(pid[quads[:, 0]] - 0.5)[:, None]
    hit = _fold_guard(x, v, sc.inv_mass, quads, gaps, flat, 1.0 / H_STEP)
    assert hit > 0
    g1 = (x[quads[:, 0]] - x[quads[:, 1]]) * np.sign(pid[quads[:, 0]] - 0.5)[:, None]
    moved = np.abs(g1 - g0).max(axis=1) > 0
    assert moved.any() and (g1[moved, 2] > g0[moved, 2]).all()  # b's particle back up, towards above a's


def test_a_slit_is_far_in_the_fabric_though_near_in_the_grid():
    # a 10 x 10 cm piece with a slit 0.6 cm wide and 7 cm deep from its top edge: the particles
    # on either side of the slit are 2 grid steps apart but ~15 cm apart in the fabric (around the
    # slit's end), so they are not excluded and collide when the slit closes
    W_ = 10.0
    outline = [[0, 0], [W_, 0], [W_, W_], [5.3, W_], [5.3, 3], [4.7, 3], [4.7, W_], [0, W_]]
    model = _model([{"name": "s", "outline": outline}])
    x, v = _state(model)
    sc = SelfContact(model)
    live = np.nonzero(_live(model))[0]
    left = live[(x[live, 0] < 0.047) & (x[live, 0] > 0.047 - B) & (x[live, 1] > 0.06)]
    right = live[(x[live, 0] > 0.053) & (x[live, 0] < 0.053 + B) & (x[live, 1] > 0.06)]
    W = model.W
    p = left[0]
    q = right[np.argmin(np.abs(x[right, 1] - x[p, 1]))]
    assert abs(q % W - p % W) <= 2 and abs(q // W - p // W) <= 2  # near in the grid
    assert int(q) not in _excluded_set(sc, p)
    # squeeze the slit shut: the two flanks collide (before session 6 they were excluded)
    x1 = x.copy()
    x1[right, 0] = x[p, 0] + 0.3 * B
    assert sc.apply(x1, v.copy(), H_STEP) > 0


def test_a_piece_folded_back_over_the_piece_it_is_sewn_to_stays_apart():
    """A collar folded down onto the torso it is sewn to (s003's crossings): piece b, sewn to a
    along x = 10 cm, lies folded back over a 3 mm above it and is pressed down. Every pair more
    than SEAM_EXCLUDE_REACH cells apart in the fabric across the seam (the mirror partners 2 cells
    and more from the seam: 4 cells of fabric) stays at least r apart and in order; until session 6
    the seam excluded a 2-cell band on both sides along the whole seam, which then folded through."""
    seam = {"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
            "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}
    model = _model([_square("a"), _square("b", dx_cm=10.0)], [seam])
    x, v = _state(model)
    sc = SelfContact(model)
    live_m = _live(model)
    pid = model.piece_id.reshape(-1)
    top = live_m & (pid == 1)
    x[top, 0] = 0.20 - x[top, 0]  # mirrored about the seam line x = 10 cm
    x[top, 2] = 0.003
    below = {(round(x[p, 0] / B), round(x[p, 1] / B)): p for p in np.nonzero(live_m & (pid == 0))[0]}
    tp = np.array([p for p in np.nonzero(top)[0] if 0.10 - x[p, 0] > 1.5 * B])  # 2 cells and more from the seam
    bp = np.array([below[(round(x[p, 0] / B), round(x[p, 1] / B))] for p in tp])
    v[tp, 2] = -1.0
    gaps = []
    _run(sc, x, v, live_m, 200, each=lambda k: gaps.append((x[tp, 2] - x[bp, 2]).min()))
    assert min(gaps) > 0.0
    assert np.linalg.norm(x[tp] - x[bp], axis=1).min() >= sc.r * (1 - 1e-6)


def test_disabled_and_restored_state():
    model, x, v, live = _scrambled_two_sheets(seed=6)
    off = SelfContact(model, enabled=False)
    x1, v1 = x.copy(), v.copy()
    assert off.apply(x1, v1, H_STEP) == 0 and np.array_equal(x1, x) and np.array_equal(v1, v)
    # a jump back to an earlier state (a back-off) is a large move: the list is rebuilt
    sc = SelfContact(model)
    sc.apply(x1, v1, H_STEP)
    n = sc.builds
    sc.apply(x.copy() + 0.01, v.copy(), H_STEP)
    assert sc.builds == n + 1


def test_callable_from_a_jitted_step_loop():
    # the way the step loop calls it: the argument tuple passed into numba, star-unpacked there
    from numba import njit

    from engine.selfcontact import self_contact

    @njit
    def loop(n, x, v, inv_mass, h, sc_args):
        hits = 0
        for _ in range(n):
            for p in range(x.shape[0]):
                if inv_mass[p] > 0.0:
                    for c in range(3):
                        x[p, c] += h * v[p, c]
            hits += self_contact(x, v, h, *sc_args)
        return hits

    model, x, v, live = _scrambled_two_sheets(seed=7)
    x2, v2 = x.copy(), v.copy()
    sc, sc2 = SelfContact(model), SelfContact(model)
    hits = loop(20, x, v, sc.inv_mass, H_STEP, sc.args())
    assert hits == sum(_run(sc2, x2, v2, live, 20)) > 0
    assert np.array_equal(x, x2) and np.array_equal(v, v2)


def _sewn_folded(seed: int):
    """Two squares sewn edge to edge (their seam particles have exclusions outside the grid box)
    with b folded back over a, 3 mm above it, and jittered: pairs across the fold, the seam's
    exclusions, piece edges."""
    seam = {"name": "s", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
            "b": {"piece": "b", "from": 0, "to": 3, "dir": "-"}}
    model = _model([_square("a", size=6), _square("b", size=6, dx_cm=6.0)], [seam])
    x, v = _state(model)
    live = _live(model)
    b = live & (model.piece_id.reshape(-1) == 1)
    x[b, 0] = 0.12 - x[b, 0]
    x[b, 2] = 0.003
    rng = np.random.default_rng(seed)
    x[live] += rng.normal(0.0, 0.5e-3, (live.sum(), 3))
    v[live] = rng.normal(0.0, 0.3, (live.sum(), 3))
    return model, x, v, live


def _lists(sc, x):
    """The outer list from the hash scan and from the dense scan, at x."""
    from engine.selfcontact import _dense_list, _scan, build_hash
    search = sc.r + sc.margin + sc.skin
    build_hash(x, sc.live, 1.0 / search, sc.start, sc.occ, sc.s_id, sc.s_key, sc.s_x, sc.s_tmp, sc.s_bucket)
    n = _scan(x, np.zeros_like(x), sc.inv_mass, sc.r, sc.r + sc.margin, 1.0 / H_STEP, search, sc.start, sc.occ, sc.s_id,
              sc.s_key, sc.s_x, sc.ex_ptr, sc.ex_nbr, sc.forward, sc.s_bucket, sc.gx, sc.sel, sc.pairs, True)
    hashed = sc.pairs[:n].copy()
    NX, m = _dense_list(x, sc.live, search, sc.ex_ptr, sc.ex_nbr, sc.ex_box, sc.W, sc.dense, sc.start, sc.s_id,
                        sc.s_key, sc.s_tmp, sc.sel, sc.ipairs, sc.pairs)
    assert NX > 0 and m >= 0
    return hashed, sc.pairs[:m].copy(), search


def test_dense_scan_lists_every_pair_the_brute_force_finds_in_the_hash_scans_order():
    model, x, v, live = _sewn_folded(seed=8)
    sc = SelfContact(model)
    ids = np.nonzero(live)[0]
    assert 0 < sc.ex_box[ids].sum() < len(ids)  # box particles and others (seam, edges)
    rng = np.random.default_rng(9)
    for k in range(4):
        x[live] += rng.normal(0.0, 1.0e-3, (live.sum(), 3))  # random moves of ~1 mm
        hashed, dense, search = _lists(sc, x)
        assert np.array_equal(hashed, dense)  # the same pairs in the same order
        d = np.linalg.norm(x[ids][:, None] - x[ids][None, :], axis=2)
        a, b = np.nonzero(np.triu(d < search, 1))
        need = {(int(p), int(q)) for p, q in zip(ids[a], ids[b]) if int(q) not in _excluded_set(sc, p)}
        have = [tuple(sorted(pq)) for pq in dense.tolist()]
        assert len(have) == len(set(have)) and set(have) == need and len(need) > 100


def test_dense_scan_keeps_the_hash_order_with_pieces_far_apart():
    """A few particles 2 m and 1 m away (a piece far off while sewing): a box of cells over
    everything would need ~800 cells per particle (the box form's cap was 16); the rows of the box
    are what build_dense tables, and the list is still the hash scan's, pair for pair."""
    model, x, v, live = _sewn_folded(seed=8)
    sc = SelfContact(model)
    ids = np.nonzero(live)[0]
    far = ids[-6:]
    x[far] += np.array([2.0, 0.3, 1.0])
    hashed, dense, search = _lists(sc, x)
    assert np.array_equal(hashed, dense) and len(dense) > 100
    span = np.floor(x[ids] / search).max(axis=0) - np.floor(x[ids] / search).min(axis=0) + 3
    assert span.prod() > 16 * len(ids) + 4096  # the whole box would not have fitted


def test_box_particles_exclude_exactly_their_grid_box():
    model, x, v, live = _sewn_folded(seed=0)
    sc = SelfContact(model)
    W = model.W
    ids = np.nonzero(live)[0]
    for p in ids[sc.ex_box[ids] == 1]:
        near = ids[np.abs(ids - p) <= W + 1]
        in_box = near[(np.abs(near - p) == 1) | (np.abs(np.abs(near - p) - W) <= 1)]
        assert set(in_box.tolist()) == _excluded_set(sc, p) & set(ids.tolist())
    # the seam particles are not box particles: their exclusions reach across the seam
    pid = model.piece_id.reshape(-1)
    seam_side = ids[[any(pid[q] != pid[p] for q in _excluded_set(sc, p)) for p in ids]]
    assert len(seam_side) > 0 and not sc.ex_box[seam_side].any()


def test_move_pass_finds_the_two_largest_moves_of_the_live_nodes_exactly():
    from engine.selfcontact import MOVE_BLOCK, _moves_one, live_spans
    rng = np.random.default_rng(3)
    N = 5 * MOVE_BLOCK + 17
    x = rng.normal(size=(N, 3))
    top = np.zeros(4)
    alive = rng.random(N) < 0.6  # runs of every length, some longer than a block
    alive[MOVE_BLOCK - 5:3 * MOVE_BLOCK] = True
    alive[0] = alive[N - 1] = False
    live = np.nonzero(alive)[0]
    spans = live_spans(live)
    assert np.array_equal(np.concatenate([np.arange(a, b) for a, b in spans]), live)
    assert np.all(spans[1:, 0] > spans[:-1, 1])  # maximal runs: a dead node between any two
    for trial in range(6):
        xb, xb2 = x + rng.normal(scale=1e-3, size=(N, 3)), x + rng.normal(scale=1e-3, size=(N, 3))
        xb[~alive] = xb2[~alive] = 1e3  # dead nodes are never walked: their "moves" must not count
        if trial == 4:
            xb2[live[-3], 1] = np.nan
        if trial == 5:
            xb[N - 1, 0] = np.nan  # a NaN on a dead node is not seen either
        top[0], top[1], nan1 = _moves_one(x, xb, spans)
        top[2], top[3], nan2 = _moves_one(x, xb2, spans)
        for (m0, m1), base in ((top[:2], xb), (top[2:], xb2)):
            d = (x - base)[alive]
            m = np.sort(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
            if base is xb2 and trial == 4:
                assert nan2
                continue
            assert (m0, m1) == (m[-1], m[-2])  # exact: the same floats
        assert not nan1 and nan2 == (trial == 4)
    assert live_spans(np.zeros(0, np.int64)).shape == (0, 2)


def test_the_hash_takes_over_where_the_dense_box_is_too_large_with_the_same_result():
    model, x, v, live = _sewn_folded(seed=10)
    dense, hashed = SelfContact(model), SelfContact(model)
    hashed.dense = (np.zeros(8, np.int64),) + hashed.dense[1:]  # no box fits: every build takes the hash
    x2, v2 = x.copy(), v.copy()
    ha = _run(dense, x, v, live, 30)
    hb = _run(hashed, x2, v2, live, 30)
    assert ha == hb and sum(ha) > 0 and dense.builds == hashed.builds > 1
    assert np.array_equal(x, x2) and np.array_equal(v, v2)


def _top2_sum(x, base, ids):
    d = x[ids] - base[ids]
    m2 = np.sort(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    return m2[-1], m2[-2]


def test_the_bounded_move_pass_rebuilds_exactly_when_the_exact_moves_say_so():
    """The move pass reads the outer list's positions only when the inner moves plus the outer gap
    at the inner build may exceed the skin (_bounded_outer): every call must still rebuild the outer
    and inner lists exactly when the two largest moves since their builds say so (_stale), and the
    scene must reach calls where the bound fails while the outer list is not stale (the exact pass)."""
    model, x, v, live = _scrambled_two_sheets(seed=6, jitter=0.3e-3, speed=0.1)
    sc = SelfContact(model)
    ids = np.nonzero(live)[0]
    rng = np.random.default_rng(7)
    shaky = rng.choice(ids, 40, replace=False)  # back and forth: the triangle bound is loose for these
    h = 5e-4
    sc.apply(x, v, h)
    gap = 0.0  # the outer gap at the last inner build (what _snapshot_gap returns)
    exact_steps = 0
    for k in range(120):
        x[live] += h * v[live]
        x[shaky, 2] += 0.4e-3 * (-1.0) ** k
        a1, b1 = _top2_sum(x, sc.xb, ids)
        a2, b2 = _top2_sum(x, sc.xb2, ids)
        outer = a1 > 0.25 * sc.skin ** 2 and np.sqrt(a1) + np.sqrt(b1) > sc.skin
        inner = outer or (a2 > 0.25 * sc.skin2 ** 2 and np.sqrt(a2) + np.sqrt(b2) > sc.skin2)
        bound_fails = np.sqrt(a2) + np.sqrt(b2) + gap > sc.skin * (1.0 - 1e-9)
        exact_steps += bool(bound_fails and not outer)
        n0, i0 = sc.builds, sc.inner_builds
        before = x.copy()
        sc.apply(x, v, h)
        assert (sc.builds - n0, sc.inner_builds - i0) == (int(outer), int(inner)), f"call {k}"
        if inner:
            am, bm = _top2_sum(before, sc.xb, ids)
            gap = np.sqrt(am) + np.sqrt(bm)
    assert sc.builds > 3 and sc.inner_builds > 2 * sc.builds and exact_steps > 5
