"""Cloth self-collision: particle-particle contact through a spatial hash and Verlet pair lists.

Every live particle is a sphere of diameter r (the contact radius). A pair closer than r that is
not near each other in the fabric is pushed apart to r along its separation, in proportion to the
inverse masses, and its approaching normal velocity is removed (inelastic; both corrections
conserve momentum and the centre of mass exactly up to rounding). A pair not yet touching but
within the speculative margin (r + margin) gets its approaching normal velocity limited to
gap / h, so it closes to exactly r in the next step instead of sinking in and being pushed back:
a layer stops AT r. No friction between layers (tangential velocities are kept).

The push is at most PUSH_SPEED x h per step. A layer that arrives stops at r by the velocity
limit, so its push is small and does not meet that bound (the bundled T-shirt is bit-identical
with it; at 0.5 m/s it was not: 8,960 -> 10,368 steps); the bound is for pieces placed
overlapping (GarmentCode's left and right cuffs, 151 pairs within 6 mm at t = 0): pushed apart
to r in one step, their fabric took ~11 J in one chunk at any step h (the push does not shrink
with h) and the run blew up 4 back-offs deep. Bounded, they part within ~50 steps, the lattice
following, with no back-off.

Contact radius r (default RADIUS_FACTOR * min b = 0.85 b, b the cell size). Its bounds:
  * r < b: grid neighbours at rest (b apart) are never in contact (nor are they at 15 % in-plane
    compression: they are excluded below);
  * r > b / sqrt(2): a particle of one layer passing through the middle of a grid square of the
    other (b / sqrt(2) from all four corners) is caught; at 0.85 b that happens
    sqrt(0.85^2 - 0.5) b = 0.47 b before the plane, far more than a step's travel.
  The price: two layers rest r apart (8.5 mm at b = 1 cm), a thick-looking fold.

Exclusions (pairs that never collide) follow the fabric, not the atlas: a pair is excluded when
its FABRIC distance, the shortest path over the grid's links (1 cell along a structural link,
sqrt(2) along a shear link; a link the pattern cuts, e.g. across a dart or a slit, is not a path),
is at most EXCLUDE_REACH = sqrt(2) cells: the particles a link joins (on an uncut piece the box
|di| <= 1, |dj| <= 1). Across the seams (a bonding pair joins the grid particles its two points are
embedded on, at their rest distances to those points) a path to the other side of a seam reaches
SEAM_EXCLUDE_REACH = 2 sqrt(2) cells: those within about two cells of each other through the seam
line. The other side is another piece, or the same piece along a path that crossed seams an odd
number of times (a dart's other leg); a path out across a seam and back to the same side gets
sqrt(2) only (with 2 sqrt(2) there, the bundled trousers' panels folded through themselves beside
their seams: 7 crossings, 0 without). Their links, or the seam's pull, hold them; a push would
fight it. Everything else collides: particles two steps apart in the
same piece (rest 2 b, b sqrt 5, 2 b sqrt 2) come within r = 0.85 b only in a fold or crumple
sharper than a cell, which the mesh cannot draw without its edges passing through the neighbouring
triangles (every point of a grid triangle lies within b / sqrt(2) < r of one of its corners, so a
particle cannot pass through a triangle none of whose corners it is linked to); so does a fold of a
piece onto itself, the two legs of a dart folded over, a collar folded down onto the torso it is
sewn to (beyond two cells of the seam), two pieces of different seams. At a junction (an armpit:
front, back and sleeve meet though no one seam joins all three) the fabric path runs through the
third piece.
The seam zone (off by default since session 9: SEAM_FOLD_SLOPE = 0, no list, nothing walked): a
pair excluded only through a seam (its fabric distance D is in (sqrt 2, 2 sqrt 2] cells, beyond the
piece's own reach) still collides, at the radius min(r, slope D b), slope = sin(10 deg) as built
(ZONE_SLOPE): two particles D / 2 cells from the seam line on either side are D b sin(angle / 2)
apart, so the zone touches only once the seam folds below ~20 degrees, and a seam that folds shut
meets itself there instead of passing through (GarmentCode's s037: a leg seam's fin folded flat and
its rows one cell out passed through each other). A static list (seam_zone, ~0.5-1 pair per live
particle), walked every call after the Verlet lists (_seam_zone), each pair with its own radius and
the lists' response; only pairs beside one seam (single_seam_zone: every seam within 2 sqrt 2 cells
of either particle is the same one). Bisected on GarmentCode's body (session 9, welded crossings at
the end, or at a fixed simulated time for designs the 60 s CPU cap stops: s038 at 1.6 s, the pencil
dress at 2.0 s), zone as built / off / one seam only: s037 17 / 39 / 21 (another seed 20 / 36),
s038 181 / 50 / 57 (another seed 151 / 29), s024 317 / 283 / 308, pencil dress 92 / 60 / 78,
hoody 4 / 0 / 4, s033 13 / 13 / -; in all 624 / 445 / 481, so off. Where it hurt most (s038) its
pushes acted while sewing: a godet's slit leaves strips of skirt 1-5 cells wide between two godets,
every particle there within reach of two seams, the pieces meeting folded by design; the crossings
lie at those strips, every pair of them excluded. The one-seam rule removes most of that (s038 57),
but s024 and the pencil dress stay above off; turning it on only for the drape was worse (s037 45: pairs already inside
their radius then pushed at once), and a velocity-only response too (s037 34, s038 122).
The fold guard (session 12, off by default: SimOptions.fold_guard = 0; fold_guard, _fold_guard), the zone's
one-sided alternative: for each pair excluded only through one seam, its two grid neighbours one
step farther from the seam form an outer pair; while that pair lies within FOLD_FLAT r (the seam
folded flat into a fin, its outer rows held at r by the lists), the inner pair's separation along
the outer pair's may not fall below fold_guard cells. At any open angle the two separations are
parallel and the inner one is its full length, so the guard never pushes a hinge the garment holds
sharp (what the zone did); it stops only the inner rows passing through each other. GarmentCode's
s037 (its leg seam's fin: the rows one cell out had passed, at cos -0.44 / -0.63 to the rows two
out held at r): 16 -> 6 crossings at 0.1 cells (the 10 grid x grid gone; the 6 left are the
bonding points' band at the seam line), equilibrium in 48,000 steps (45,184).
Session 14: an option now (SimOptions.fold_guard, cells; default 0, off). At 0.1 cells, on
GarmentCode's body (crossing_trace at equal simulated time; the default's from the committed 60 s
table): s027 5 crossings at 1.90 s (default 16 at 1.83 s; its fins at the waistband's seams, every
pair excluded), s008 11 at 2.60 s (12 at 2.59; its gap 0.75 mm, default 1.16), the hoody 34,304 steps
(32,896), gc_shirt 34,368 (36,544), s033 41,600 (the same), s035 49,344 (49,920), the bundled dress
39,104 (the same), but s004 62,784 (48,192: +30 %), the bundled T-shirt 5,376 (4,992: +8 %), s038 58
crossings at 2.60 s (14) and s010 33 at 2.50 s (15; its sew "not closing", gap 1.57 mm): so opt-in.
Why the seam reach is longer: a seam is a hinge (no bending stiffness across it), and the sewn
garment holds its two sides at whatever angle the garment's shape needs, down to a few tens of
degrees at a neck point where collar, front and back meet. Two particles one cell from the seam
line on either side (2 cells of fabric) are 2 sin(angle / 2) cells apart there, within r below 50
degrees; at sqrt(2) across the seam such pairs collided, the push fought the seams that held them
and fed the motion. GarmentCode's s004: its collar kept moving at 0.1-0.4 m/s through the whole 6 s
drape, driven by 5-6 such pairs at its corners (where collar, front and back torso meet); with them
excluded it settles at 3.17 s (73,984 steps, 0 crossings). GarmentCode's hoody fitted to the
mannequin, at the Lanczos step: no equilibrium in 7 s and 66 self-crossings (its two front halves
through each other beside the centre front seam, pairs that do collide: the motion carried them
through); now equilibrium at 1.74 s, 3 crossings. At the 1.23x shorter row-sum step it had settled
with sqrt(2) too (6 crossings), as if what a fight feeds in grows with h (not measured further).
With 2 sqrt(2) a seam folds to 25 degrees before its sides two cells out touch.
Session 15, shorter the other way: a seam reach of 2 cells (the pairs beyond 2 cells of fabric
across a seam collide), on GarmentCode's s027 (its waistband seams fold into fins): 30 crossings at
1.81 s (default 16 at 1.83 s), 25 at 2.11 s; the fins' rows still pass (wb_front's grid through
itself and its seam band, pairs excluded by the piece's own box or colliding): kept at 2 sqrt(2).
Measured (session 6, on the final exported mesh): until then the same piece was excluded within
2 grid steps and each seam along its whole length, 2 cells deep on both sides; GarmentCode's s003
collar folded through the back torso inside that seam band (35 crossings, 0 with fabric paths),
and the bundled trousers' front panels buckled through themselves inside the 2-step box (15; 48
with a 2 sqrt 2 fabric reach in the piece; 0 with sqrt 2).
The lists (CSR, sorted per particle) are built once per model by a bounded Dijkstra (numba; on two
layers, the parity of the seam ties a path crossed) and looked up by binary search only for pairs
within reach of a list build.

Verlet lists (what makes it cheap): the outer list holds every non-excluded pair closer than
r + margin + skin at its build (from the cells below); the inner list, drawn from the outer one,
those closer than r + margin + skin2, and only the inner list is walked every call. One pass over x
per call (_moves_one: per block of nodes a vectorised count of the moves above the running second
largest, a block walked again only when it has one) finds the two largest moves since each list's
build, exactly; while they add up to at most that list's skin, no pair outside it can have come
within r + margin, so no contact is ever missed. Otherwise the list is rebuilt first (the outer
from the cells, the inner from the outer: cheap). The pass reads the outer list's positions only
when the inner moves plus the outer moves at the inner build (a triangle-inequality bound,
_bounded_outer) may exceed the outer skin: the same rebuilds at one pass over x and xb2 instead of
x, xb and xb2 (session 13: the move pass 38 -> 22-31 us a call on s010, 8,341 live particles). The inner list keeps the outer list's order and
leaves out only pairs out of reach, so walking it gives the same bits as walking the outer list. A
restored state (a back-off) is just a large move. If the outer list overflows its preallocated
capacity, that call resolves straight from the hash (the same pairs in the same order: the same
result) and the next call rebuilds; `overflows` counts it.

Spatial hash (the reference order, and the fallback): cells of edge `search`, hashed into a
power-of-two table (>= 4 x live particles); the live particles are counting-sorted by bucket and by
cell key inside a bucket (stable: index order), so every cell is one run of slots, each slot
carrying the cell key (hash collisions are filtered exactly) and position. A pair within `search`
lies in the same or one of the 26 neighbouring cells; each pair is visited once, cell by cell:
inside the cell, then with its 13 "forward" neighbours. That order is the list's order.

Dense cells (the rebuild, session 7): the same cells, counting-sorted in a padded box indexed
((z NY) + y) NX + x, so a cell's forward neighbours are 5 runs of consecutive slots, walked per
particle in the hash's order for that particle; particles whose exclusions are exactly their grid
box of node indices (most) test them as an index offset in the distance loop instead of a look-up
per pair in reach; the groups are then put in the hash's order of cells (_hash_order): the same
list, element for element (tests/test_selfcontact.py). The hash's buckets are scattered in
memory, every neighbour cell a cache miss; the box's runs are not. Measured on GarmentCode s016
(12,852 live particles, one thread, a loaded 2-core machine, interleaved): build + scan 5.0 -> 2.6
ms, the same 593 pairs in the same order. Only the box's rows of cells (z, y) are tabled (session
11; a run's ends by bisection inside its row): a box of NX NY NZ cells, capped at 16 per particle,
did not fit the pieces far apart while sewing (GarmentCode's s015, 40,356 particles: the hash
then, ~25-30 ms a build, ~12 builds per 384 steps). More than DENSE_ROWS_PER_PARTICLE rows (or cells
along x) per particle, or a non-finite position, takes the hash.

Determinism: serial, fixed order (list order = scan order), corrections applied in place as pairs
are visited (Gauss-Seidel, one sweep per call), fastmath off: bit-identical between runs.

Cost, NUMBA_NUM_THREADS=1 on a shared 2-core Xeon: ~4 ns per particle per call when nothing is
near (the move check), ~12-15 ns when two 10k-particle sheets lie on each other everywhere
(~1.4 inner pairs per particle), plus an outer rebuild of ~400-700 ns per particle every ~30 steps
while sewing (the t-shirt: ~30-40 ns per particle per step all told, 6-12 % of its full step).
Session 7 (dense cells, one move pass), the same calls replayed through both in one process on a
loaded machine: s016 390 -> 237 us per call, T-shirt 345 -> 163, dress 83 -> 50 (bit-identical).
Session 13 (the runs' ends by forward walks, a branch-free exclusion look-up, the bounded move pass):
an outer build s010 2.78 -> 2.07 ms, s016 3.60 -> 3.00, s021 2.67 -> 2.23, T-shirt 1.38 -> 1.12 (the
same list); 1000 steps from a drape state (1.5 s; the T-shirt 1.0 s), self-contact in place, us per
step, bit-identical x: see the commit. Where it goes now (s010 at 1.5 s, tools/selfcontact_cost.py):
~12 outer builds per 1000 steps, the scan's ~20 distance tests per particle (~4.4 within the search,
~0.24 pairs kept: the rest its own fabric) ~55 % of a build, the runs' ends ~10 %, the two sorts
and the hash order ~20 %; the move pass ~60 % of a call without a build.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .bandcontact import band_contact, band_group
from .exclusion import excluded as _excluded

RADIUS_FACTOR = 0.85  # r / min b
MARGIN_FACTOR = 0.25  # speculative margin / r
SKIN_FACTOR = 1.0  # outer Verlet skin / r (hash rebuilds; 1.0: half as many as 0.5, lists ~2x longer)
INNER_SKIN_FACTOR = 0.25  # inner list skin / r (the list walked every step, refilled from the outer)
PUSH_SPEED = 5.0  # m/s: a pair closer than r is pushed apart by at most this x h per step (see module doc)
EXCLUDE_STEPS = 1  # on an uncut piece: the pairs within this many grid steps (both axes) never collide ...
EXCLUDE_REACH = EXCLUDE_STEPS * math.sqrt(2.0) + 1e-6  # ... = those within this fabric distance, cells
SEAM_EXCLUDE_REACH = 2.0 * math.sqrt(2.0) + 1e-6  # across a seam: those within this, cells (module doc)
ZONE_SLOPE = math.sin(math.radians(20.0) / 2.0)  # the seam zone as built: a seam folded below ~20 deg meets itself
SEAM_FOLD_SLOPE = 0.0  # the default: pairs beyond EXCLUDE_REACH across a seam collide at this x D b; 0: none (doc)
FOLD_FLAT = 1.5  # the fold guard acts only while its outer pair is within this x r (the seam folded flat)
MOVE_BLOCK = 64  # nodes per block of the move pass (_moves_one)
DENSE_ROWS_PER_PARTICLE = 4  # the dense scan's rows of cells, and its cells along x, at most (build_dense;
# beyond it, the hash)
PAIRS_PER_PARTICLE = 16  # default list capacity per live particle (two layers at r: ~4)
_M21 = (1 << 21) - 1
_H20 = 1 << 20
_EVEN = 0x5555555555555555  # bit 2s of every seam s: side a


def _forward_offsets() -> np.ndarray:
    off = []
    for dz in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dz > 0 or (dz == 0 and dy > 0) or (dz == 0 and dy == 0 and dx > 0):
                    off.append((dx, dy, dz))
    return np.array(off, dtype=np.int64)


FORWARD = _forward_offsets()  # (13, 3): with the own cell, every neighbouring pair of cells once


@njit(cache=True, nogil=True, inline="always")
def _key(cx, cy, cz):
    return ((cx & _M21) << 42) | ((cy & _M21) << 21) | (cz & _M21)


@njit(cache=True, nogil=True, inline="always")
def _unkey(key, shift):
    return (((key >> shift) & _M21) ^ _H20) - _H20  # sign-extend 21 bits


@njit(cache=True, nogil=True, inline="always")
def _bucket(cx, cy, cz, mask):
    return ((cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791)) & mask


@njit(cache=True, nogil=True, inline="always")
def _inclusive_prefix(count, n):
    """count[0..n) of a counting sort -> the end of each group, in place; count[n] = the total."""
    acc = 0
    for b in range(n):
        acc += count[b]
        count[b] = acc
    count[n] = acc


@njit(cache=True, nogil=True, inline="always")
def _sort_buckets(start, nb, keys, vals):
    """Inside each bucket b (slots start[b]..start[b + 1]), the slots by key, vals moved along:
    insertion sort (a bucket holds a few entries), stable, so equal keys keep their order."""
    for b in range(nb):
        lo = start[b]
        hi = start[b + 1]
        for s in range(lo + 1, hi):
            kk = keys[s]
            vv = vals[s]
            t = s - 1
            while t >= lo and keys[t] > kk:
                keys[t + 1] = keys[t]
                vals[t + 1] = vals[t]
                t -= 1
            keys[t + 1] = kk
            vals[t + 1] = vv


@njit(cache=True, nogil=True)
def build_hash(x, live, inv_cell, start, occ, s_id, s_key, s_x, s_tmp, s_bucket):
    """Counting sort of the live particles by the hash bucket of their cell (edge 1 / inv_cell).

    start (nb + 1,): bucket b's slots are start[b] .. start[b + 1] - 1 (nb a power of two), sorted
    by cell key inside the bucket; occ (nb / 64,): bit b & 63 of occ[b >> 6] set when bucket b holds
    a slot; per slot (n_live,): particle id, cell key, position. s_tmp and s_bucket (n_live,) are
    scratch.
    """
    nb = start.shape[0] - 1
    mask = nb - 1
    for b in range(nb + 1):
        start[b] = 0
    for w in range(occ.shape[0]):
        occ[w] = 0
    n = live.shape[0]
    for k in range(n):
        p = live[k]
        cx = np.int64(math.floor(x[p, 0] * inv_cell))
        cy = np.int64(math.floor(x[p, 1] * inv_cell))
        cz = np.int64(math.floor(x[p, 2] * inv_cell))
        b = _bucket(cx, cy, cz, mask)
        s_bucket[k] = b
        s_key[k] = _key(cx, cy, cz)  # by live slot for now, moved to its sorted slot below
        start[b] += 1
        occ[b >> 6] |= np.uint64(1) << np.uint64(b & 63)
    _inclusive_prefix(start, nb)  # start[b] = end of bucket b
    # reverse + decrement: stable, and start[b] ends at bucket b's first slot; the keys pass
    # through s_tmp
    for k in range(n - 1, -1, -1):
        b = s_bucket[k]
        s = start[b] - 1
        start[b] = s
        s_id[s] = live[k]
        s_tmp[s] = s_key[k]
    # inside each bucket, by cell key (insertion sort: buckets hold a few entries; stable, so a
    # cell's particles stay in index order): every cell is then one run of consecutive slots
    _sort_buckets(start, nb, s_tmp, s_id)
    for s in range(n):
        p = s_id[s]
        s_key[s] = s_tmp[s]
        s_x[s, 0] = x[p, 0]
        s_x[s, 1] = x[p, 1]
        s_x[s, 2] = x[p, 2]


@njit(cache=True, nogil=True, inline="always")
def _terms(dx, dy, dz, d2, r, inv_h, dvx, dvy, dvz):
    """The correction of one pair from its separation (dx = x_p - x_q, d2 = |dx|^2) and relative
    velocity (dvx = v_p - v_q): unit normal n (q -> p), position push c >= 0 (to distance r) and
    normal velocity change dv >= 0 (the approach removed, or limited to gap / h when apart).
    Scalars only: numba calls with array arguments are much slower in the pair loop."""
    d = math.sqrt(d2)
    if d > 1e-12:
        inv_d = 1.0 / d
        nx = dx * inv_d
        ny = dy * inv_d
        nz = dz * inv_d
    else:  # coincident: a fixed direction, deterministic
        nx = 0.0
        ny = 0.0
        nz = 1.0
        d = 0.0
    gap = d - r
    c = 0.0
    if gap < 0.0:
        c = min(-gap, PUSH_SPEED / inv_h)  # deep overlaps (placed so) part gradually
        gap = 0.0
    vn = dvx * nx + dvy * ny + dvz * nz
    vmin = -gap * inv_h  # the gap may close within the next step, no faster
    dv = vmin - vn if vn < vmin else 0.0
    return nx, ny, nz, c, dv


@njit(cache=True, nogil=True, inline="always")
def _lower_bound(a, lo, hi, v):
    """The first index in [lo, hi) of the ascending a whose value is >= v (hi if none): bisection."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


def box_exclusions(ex_ptr: np.ndarray, ex_nbr: np.ndarray, live: np.ndarray, W: int) -> np.ndarray:
    """ex_box uint8 (N,): 1 where a particle's exclusions are exactly the live nodes of its 3 x 3 box
    of grid node indices (offsets -W-1, -W, -W+1, -1, 1, W-1, W, W+1: a live particle of an uncut
    piece away from its seams and cuts), so that "q is excluded from p" is "q - p is one of those
    offsets", which the dense scan tests with the distance, branch-free, instead of looking q up
    (none when W < 3: the offsets are then not distinct)."""
    N = len(ex_ptr) - 1
    box = np.zeros(N, np.uint8)
    if W < 3 or len(live) == 0:
        return box
    alive = np.zeros(N, bool)
    alive[live] = True
    cnt = np.diff(ex_ptr)
    p = np.repeat(np.arange(N, dtype=np.int64), cnt)
    d = np.abs(ex_nbr - p)
    ok = np.bincount(p[(d == 1) | (np.abs(d - W) <= 1)], minlength=N) == cnt  # every exclusion in the box
    have = np.sort(p * N + ex_nbr)
    for off in (-W - 1, -W, -W + 1, -1, 1, W - 1, W, W + 1):  # ... and every live box node excluded
        q = np.arange(N) + off
        inside = (q >= 0) & (q < N)
        lq = np.zeros(N, bool)
        lq[inside] = alive[q[inside]]
        key = np.arange(N, dtype=np.int64) * N + q
        j = np.minimum(np.searchsorted(have, key), max(len(have) - 1, 0))
        found = (have[j] == key) if len(have) else np.zeros(N, bool)
        ok &= ~lq | found
    box[live] = ok[live]
    return box


@njit(cache=True, nogil=True)
def _gather(s, n, forward, start, occ, s_id, s_key, s_x, mask, buf, gx):
    """The cell whose run of slots starts at s (of n): the particles of its slots s..e-1, then those
    of its forward neighbour cells, into buf, their positions into gx (3, n_live); returns (e, how
    many). Slot s + i pairs with buf[i + 1:]. occ: a bit per bucket, set when it holds a slot (most of the
    neighbour cells of a sheet are empty: the bit, in L1, spares a miss on `start`)."""
    key = s_key[s]
    e = s + 1
    while e < n and s_key[e] == key:
        e += 1
    cx = _unkey(key, 42)
    cy = _unkey(key, 21)
    cz = _unkey(key, 0)
    m = 0
    for t in range(s, e):  # own cell first
        buf[m] = s_id[t]
        gx[0, m] = s_x[t, 0]
        gx[1, m] = s_x[t, 1]
        gx[2, m] = s_x[t, 2]
        m += 1
    for o in range(forward.shape[0]):
        ox = cx + forward[o, 0]
        oy = cy + forward[o, 1]
        oz = cz + forward[o, 2]
        b = _bucket(ox, oy, oz, mask)
        if (occ[b >> 6] >> np.uint64(b & 63)) & np.uint64(1) == 0:
            continue
        nkey = _key(ox, oy, oz)
        t = start[b]
        t1 = start[b + 1]
        while t < t1 and s_key[t] != nkey:
            t += 1
        while t < t1 and s_key[t] == nkey:
            buf[m] = s_id[t]
            gx[0, m] = s_x[t, 0]
            gx[1, m] = s_x[t, 1]
            gx[2, m] = s_x[t, 2]
            m += 1
            t += 1
    return e, m


@njit(cache=True, nogil=True)
def _scan(x, v, inv_mass, r, reach, inv_h, search, start, occ, s_id, s_key, s_x, ex_ptr, ex_nbr, forward, buf, gx,
          sel, pairs, collect):
    """Every non-excluded pair closer than `search` (at the build positions s_x) once, cell by cell:
    the slots of a cell and of its 13 forward neighbours are gathered into `buf` (n_live,) once
    per cell, then each particle of the cell runs down that one list (few, long inner loops: the
    short per-neighbour loops cost more in mispredicted exits than the pair tests themselves).

    collect: store them in `pairs`, return their count (-1 on overflow). Else resolve them at once
    against the current x (pairs closer than `reach` there), return the number closer than r.
    """
    search2 = search * search
    r2 = r * r
    reach2 = reach * reach
    mask = start.shape[0] - 2
    cap = pairs.shape[0]
    n = start[mask + 1]  # live particles hashed
    count = 0
    s = 0
    while s < n:
        e, m = _gather(s, n, forward, start, occ, s_id, s_key, s_x, mask, buf, gx)
        for u in range(s, e):
            px = s_x[u, 0]
            py = s_x[u, 1]
            pz = s_x[u, 2]
            pu = s_id[u]
            # the candidates closer than search, in list order, into sel: branch-free (a store and
            # a conditional count per candidate; ~1 in 4 passes, a branch there mispredicts)
            nc = 0
            for k in range(u - s + 1, m):
                dx = px - gx[0, k]
                dy = py - gx[1, k]
                dz = pz - gx[2, k]
                sel[nc] = k
                nc += np.int64(dx * dx + dy * dy + dz * dz < search2)  # (NaN-safe: NaN distances fail)
            for i in range(nc):
                q = buf[sel[i]]
                if _excluded(pu, q, ex_ptr, ex_nbr):  # only pairs in reach are looked up
                    continue
                if collect:
                    if count >= cap:
                        return -1
                    pairs[count, 0] = pu
                    pairs[count, 1] = q
                    count += 1
                else:  # (the same code as the list loop in self_contact; kept as two copies on
                    # purpose: one shared helper taking x, v, inv_mass, inlined or not, made the
                    # list walk 4-5x slower, 50-60 -> 270-290 us per call on two touching 60 cm sheets)
                    p = pu
                    dx = x[p, 0] - x[q, 0]
                    dy = x[p, 1] - x[q, 1]
                    dz = x[p, 2] - x[q, 2]
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 < reach2:
                        dvx = v[p, 0] - v[q, 0]
                        dvy = v[p, 1] - v[q, 1]
                        dvz = v[p, 2] - v[q, 2]
                        # act if touching or approaching (apart and separating: nothing to do)
                        if d2 < r2 or dvx * dx + dvy * dy + dvz * dz < 0.0:
                            nx, ny, nz, c, dv = _terms(dx, dy, dz, d2, r, inv_h, dvx, dvy, dvz)
                            wp = inv_mass[p]
                            ap = wp / (wp + inv_mass[q])  # momentum: m_p ap = m_q aq
                            aq = 1.0 - ap
                            if c > 0.0:
                                count += 1
                                x[p, 0] += ap * c * nx
                                x[p, 1] += ap * c * ny
                                x[p, 2] += ap * c * nz
                                x[q, 0] -= aq * c * nx
                                x[q, 1] -= aq * c * ny
                                x[q, 2] -= aq * c * nz
                            if dv > 0.0:
                                v[p, 0] += ap * dv * nx
                                v[p, 1] += ap * dv * ny
                                v[p, 2] += ap * dv * nz
                                v[q, 0] -= aq * dv * nx
                                v[q, 1] -= aq * dv * ny
                                v[q, 2] -= aq * dv * nz
        s = e
    return count


@njit(cache=True, nogil=True)
def build_dense(x, live, inv_cell, rows, d_cell, d_id, d_x, xcnt, order):
    """The live particles sorted by their cell (edge 1 / inv_cell, the hash's cells) in the order of a
    dense box of cells, padded by one empty cell on every side, indexed ((z NY) + y) NX + x: a cell's
    forward neighbours are then 5 runs of consecutive slots (the cell after it, and the 3-cell rows
    (dz, dy) = (0, +1), (+1, -1), (+1, 0), (+1, +1)). Only the box's rows (z, y) are tabled: rows
    (NY NZ + 1,) gets the first slot of each row, and a run's ends are found by bisection inside
    its row (_first): the box itself (NX NY NZ cells) is never allocated nor cleared, so pieces far
    apart while sewing still take this scan (a box of cells per particle did not fit GarmentCode's
    s015 there, and the hash scan cost ~25 ms a build instead of ~4). Two stable counting sorts (by
    x, then by row: index order inside a cell). Per slot (n_live,): cell, particle, position (d_x
    (3, n_live)); xcnt (>= NX + 1,), order (n_live,): scratch. Returns (NX, NX NY, lowest cell x,
    y, z), NX = 0 when the rows need more than rows.shape[0] - 2 entries, NX more than xcnt holds,
    or a position is not finite (the hash then)."""
    n = live.shape[0]
    lo0 = lo1 = lo2 = np.int64(1) << 62
    hi0 = hi1 = hi2 = -lo0
    for k in range(n):
        p = live[k]
        f0 = x[p, 0] * inv_cell
        f1 = x[p, 1] * inv_cell
        f2 = x[p, 2] * inv_cell
        if not (abs(f0) < 1e15 and abs(f1) < 1e15 and abs(f2) < 1e15):
            return 0, 0, 0, 0, 0
        c0 = np.int64(math.floor(f0))
        c1 = np.int64(math.floor(f1))
        c2 = np.int64(math.floor(f2))
        lo0 = min(lo0, c0)
        hi0 = max(hi0, c0)
        lo1 = min(lo1, c1)
        hi1 = max(hi1, c1)
        lo2 = min(lo2, c2)
        hi2 = max(hi2, c2)
    NX = hi0 - lo0 + 3
    NY = hi1 - lo1 + 3
    NZ = hi2 - lo2 + 3
    cap = rows.shape[0] - 2
    if n == 0 or NX > xcnt.shape[0] - 1 or NY > cap or NZ > cap or NY * NZ > cap:
        return 0, 0, 0, 0, 0
    NYZ = NY * NZ
    for c in range(NX + 1):
        xcnt[c] = 0
    for k in range(n):
        p = live[k]
        c = ((np.int64(math.floor(x[p, 2] * inv_cell)) - lo2 + 1) * NY
             + np.int64(math.floor(x[p, 1] * inv_cell)) - lo1 + 1) * NX + np.int64(math.floor(x[p, 0] * inv_cell)) - lo0 + 1
        d_cell[k] = c  # by live slot for now
        xcnt[c % NX] += 1
    _inclusive_prefix(xcnt, NX)  # then reverse + decrement: stable
    for k in range(n - 1, -1, -1):
        cx = d_cell[k] % NX
        t = xcnt[cx] - 1
        xcnt[cx] = t
        order[t] = k
    for r in range(NYZ + 2):
        rows[r] = 0
    for k in range(n):
        rows[d_cell[k] // NX] += 1
    _inclusive_prefix(rows, NYZ)  # then reverse + decrement: the first slot of each row
    for t in range(n - 1, -1, -1):
        k = order[t]
        r = d_cell[k] // NX
        u = rows[r] - 1
        rows[r] = u
        d_id[u] = live[k]
    rows[NYZ + 1] = n
    for t in range(n):
        p = d_id[t]
        d_x[0, t] = x[p, 0]
        d_x[1, t] = x[p, 1]
        d_x[2, t] = x[p, 2]
        d_cell[t] = ((np.int64(math.floor(x[p, 2] * inv_cell)) - lo2 + 1) * NY
                     + np.int64(math.floor(x[p, 1] * inv_cell)) - lo1 + 1) * NX + np.int64(math.floor(x[p, 0] * inv_cell)) - lo0 + 1
    return NX, NX * NY, lo0, lo1, lo2


@njit(cache=True, nogil=True, inline="always")
def _first(c, NX, rows, d_cell):
    """The first slot whose cell is >= c (build_dense's order: cells ascending): a bisection inside
    c's row (rows past the box's last: the end). What the dense box's prefix held at c."""
    r = c // NX  # <= NY NZ: rows[NY NZ] = rows[NY NZ + 1] = n_live
    return _lower_bound(d_cell, rows[r], rows[r + 1], c)


@njit(cache=True, nogil=True, inline="always")
def _ahead(t, c, n, d_cell):
    """The first slot >= t whose cell is >= c (d_cell ascending; n if none): _first's result when
    the answer is known to be >= t, by a forward walk (the scan's runs' ends only move forward)."""
    while t < n and d_cell[t] < c:
        t += 1
    return t


@njit(cache=True, nogil=True, inline="always")
def _near(px, py, pz, d_x, lo, hi, search2, sel, nc):
    """Append the slots lo..hi-1 closer than sqrt(search2) to (px, py, pz) to sel[nc:], in order;
    returns the new count (branch-free: a store and a conditional count per slot; ~1 in 4 passes,
    a branch there mispredicts)."""
    for t in range(lo, hi):
        dx = px - d_x[0, t]
        dy = py - d_x[1, t]
        dz = pz - d_x[2, t]
        sel[nc] = t
        nc += np.int64(dx * dx + dy * dy + dz * dz < search2)  # (NaN-safe: NaN distances fail)
    return nc


@njit(cache=True, nogil=True, inline="always")
def _count_box(px, py, pz, pu, W, d_x, d_id, lo, hi, search2):
    """How many slots _near_box would append (the same test, counted only)."""
    k = 0
    for t in range(lo, hi):
        dx = px - d_x[0, t]
        dy = py - d_x[1, t]
        dz = pz - d_x[2, t]
        d = abs(d_id[t] - pu)
        k += np.int64(dx * dx + dy * dy + dz * dz < search2) & np.int64(d != 1) & np.int64(abs(d - W) > 1)
    return k


@njit(cache=True, nogil=True, inline="always")
def _near_box(px, py, pz, pu, W, d_x, d_id, lo, hi, search2, sel, nc):
    """_near for a box particle pu (box_exclusions): only the slots that are also not in its box of
    node indices, i.e. not excluded from it (most of those in reach are: its grid neighbours)."""
    for t in range(lo, hi):
        dx = px - d_x[0, t]
        dy = py - d_x[1, t]
        dz = pz - d_x[2, t]
        d = abs(d_id[t] - pu)
        sel[nc] = t
        nc += np.int64(dx * dx + dy * dy + dz * dz < search2) & np.int64(d != 1) & np.int64(abs(d - W) > 1)
    return nc


@njit(cache=True, nogil=True)
def _scan_dense(search, NX, NXY, rows, d_cell, d_id, d_x, ex_ptr, ex_nbr, ex_box, W, sel, out, grp):
    """The pairs of _scan's list, from the dense cells (build_dense), grouped by their first particle:
    slot u's pairs go to out[grp[0, u] : grp[0, u] + grp[1, u]], in _scan's order for that particle
    (its cell's later slots, then the forward cells in FORWARD's order, each in index order: the
    same runs, walked in the same order). Returns how many (-1: more than out holds). The neighbour
    runs are near in memory (the hash's buckets are not), and a box particle's exclusions are an
    index test in the distance loop, not a look-up per pair in reach: what makes this the cheaper scan."""
    search2 = search * search
    n = d_id.shape[0]
    cap = out.shape[0]
    count = 0
    s = 0
    # the runs' ends: the first slot of a cell >= c + offset, for the 9 offsets below; the cells c
    # ascend, so each end only moves forward (a merge walk: each pointer crosses the n slots once in
    # all, instead of a bisection per end per cell, which cost most of the scan)
    r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = r8 = 0
    while s < n:
        c = d_cell[s]
        e = s + 1
        while e < n and d_cell[e] == c:
            e += 1
        b = c + NXY
        # own cell, then (0, 0, +1); the rows (0, +1), (+1, -1), (+1, 0), (+1, +1)
        r0 = _ahead(r0, c + 2, n, d_cell)
        r1, r2 = _ahead(r1, c + NX - 1, n, d_cell), _ahead(r2, c + NX + 2, n, d_cell)
        r3, r4 = _ahead(r3, b - NX - 1, n, d_cell), _ahead(r4, b - NX + 2, n, d_cell)
        r5, r6 = _ahead(r5, b - 1, n, d_cell), _ahead(r6, b + 2, n, d_cell)
        r7, r8 = _ahead(r7, b + NX - 1, n, d_cell), _ahead(r8, b + NX + 2, n, d_cell)
        for u in range(s, e):
            px = d_x[0, u]
            py = d_x[1, u]
            pz = d_x[2, u]
            pu = d_id[u]
            box = ex_box[pu] != 0
            if box:
                # most box particles keep no pair (their fabric is all that is near): a count first,
                # a plain reduction, spares them the list's stores (a store per candidate, chained)
                k = _count_box(px, py, pz, pu, W, d_x, d_id, u + 1, r0, search2)
                k += _count_box(px, py, pz, pu, W, d_x, d_id, r1, r2, search2)
                k += _count_box(px, py, pz, pu, W, d_x, d_id, r3, r4, search2)
                k += _count_box(px, py, pz, pu, W, d_x, d_id, r5, r6, search2)
                k += _count_box(px, py, pz, pu, W, d_x, d_id, r7, r8, search2)
                if k == 0:
                    grp[0, u] = count
                    grp[1, u] = 0
                    continue
                nc = _near_box(px, py, pz, pu, W, d_x, d_id, u + 1, r0, search2, sel, 0)
                nc = _near_box(px, py, pz, pu, W, d_x, d_id, r1, r2, search2, sel, nc)
                nc = _near_box(px, py, pz, pu, W, d_x, d_id, r3, r4, search2, sel, nc)
                nc = _near_box(px, py, pz, pu, W, d_x, d_id, r5, r6, search2, sel, nc)
                nc = _near_box(px, py, pz, pu, W, d_x, d_id, r7, r8, search2, sel, nc)
            else:
                nc = _near(px, py, pz, d_x, u + 1, r0, search2, sel, 0)
                nc = _near(px, py, pz, d_x, r1, r2, search2, sel, nc)
                nc = _near(px, py, pz, d_x, r3, r4, search2, sel, nc)
                nc = _near(px, py, pz, d_x, r5, r6, search2, sel, nc)
                nc = _near(px, py, pz, d_x, r7, r8, search2, sel, nc)
            grp[0, u] = count
            for i in range(nc):
                q = d_id[sel[i]]
                if not box and _excluded(pu, q, ex_ptr, ex_nbr):
                    continue
                if count >= cap:
                    return -1
                out[count, 0] = pu
                out[count, 1] = q
                count += 1
            grp[1, u] = count - grp[0, u]
        s = e
    return count


@njit(cache=True, nogil=True)
def _hash_order(NX, NXY, lo0, lo1, lo2, cst, d_cell, out, grp, start, c_cell, c_key, c_tmp, pairs):
    """_scan_dense's groups into pairs in _scan's order: the cells as the hash orders its slots (by
    bucket, then by cell key: build_hash's counting sort, over cells instead of particles), each
    cell's particles in index order. start (nb + 1,), c_cell, c_key, c_tmp, cst (n_live + 1,): scratch."""
    n = d_cell.shape[0]
    nb = start.shape[0] - 1
    mask = nb - 1
    for b in range(nb + 1):
        start[b] = 0
    m = 0
    for t in range(n):  # the occupied cells, in dense order: cell c_tmp[k] holds slots cst[k]..cst[k + 1]
        if t == 0 or d_cell[t] != d_cell[t - 1]:
            c = d_cell[t]
            cz = c // NXY
            cy = (c - cz * NXY) // NX
            cx = c - cz * NXY - cy * NX
            cx += lo0 - 1
            cy += lo1 - 1
            cz += lo2 - 1
            c_tmp[m] = c
            cst[m] = t
            b = _bucket(cx, cy, cz, mask)
            start[b] += 1
            m += 1
    cst[m] = n
    _inclusive_prefix(start, nb)
    for k in range(m - 1, -1, -1):  # by bucket, into c_cell (the cells' ordinals)
        c = c_tmp[k]
        cz = c // NXY
        cy = (c - cz * NXY) // NX
        cx = c - cz * NXY - cy * NX
        b = _bucket(cx + lo0 - 1, cy + lo1 - 1, cz + lo2 - 1, mask)
        t = start[b] - 1
        start[b] = t
        c_cell[t] = k
    for t in range(m):
        c = c_tmp[c_cell[t]]
        cz = c // NXY
        cy = (c - cz * NXY) // NX
        cx = c - cz * NXY - cy * NX
        c_key[t] = _key(cx + lo0 - 1, cy + lo1 - 1, cz + lo2 - 1)
    _sort_buckets(start, nb, c_key, c_cell)  # inside a bucket, by cell key
    k = 0
    for t in range(m):
        o = c_cell[t]
        for u in range(cst[o], cst[o + 1]):
            g = grp[0, u]
            for i in range(grp[1, u]):
                pairs[k, 0] = out[g + i, 0]
                pairs[k, 1] = out[g + i, 1]
                k += 1
    return k


@njit(cache=True, nogil=True)
def _dense_list(x, live, search, ex_ptr, ex_nbr, ex_box, W, dense, start, s_id, s_key, s_tmp, sel, out, pairs):
    """The outer list into pairs from the dense cells (build_dense, _scan_dense, _hash_order; out:
    scratch of pairs' size); returns (NX, how many): NX = 0 when no dense box fits (the hash then),
    how many -1 when the list overflows."""
    rows, d_cell, d_id, d_x, grp, xcnt, order = dense
    NX, NXY, lo0, lo1, lo2 = build_dense(x, live, 1.0 / search, rows, d_cell, d_id, d_x, xcnt, order)
    if NX == 0:
        return 0, 0
    npairs = _scan_dense(search, NX, NXY, rows, d_cell, d_id, d_x, ex_ptr, ex_nbr, ex_box, W, sel, out, grp)
    if npairs < 0:
        return NX, npairs
    return NX, _hash_order(NX, NXY, lo0, lo1, lo2, order, d_cell, out, grp, start, s_id, s_key, s_tmp, pairs)


@njit(cache=True, nogil=True, inline="always")
def _top2_span(xf, xbf, lo, hi, a, b):
    """(largest, second largest, NaN seen) of the squared moves of nodes lo..hi-1 since xbf (flat)
    joined with (a, b): the exact scalar update (NaN: stops at once)."""
    for p in range(lo, hi):
        dx = xf[3 * p] - xbf[3 * p]
        dy = xf[3 * p + 1] - xbf[3 * p + 1]
        dz = xf[3 * p + 2] - xbf[3 * p + 2]
        m2 = dx * dx + dy * dy + dz * dz
        if not (m2 <= b):
            if not (m2 == m2):
                return a, b, True
            if m2 > a:
                b = a
                a = m2
            else:
                b = m2
    return a, b, False


@njit(cache=True, nogil=True)
def _moves_one(x, xb, spans):
    """(largest, second largest squared move of the live nodes since xb, NaN seen), exactly. Walks
    only the nodes of `spans` ((K, 2) uint64, runs [lo, hi) of consecutive live node indices:
    live_spans): the others never move (inverse mass 0), and an atlas is mostly dead nodes where its
    pieces are curved bands (GarmentCode's s022: 18,057 live of 152,832 nodes, the whole-grid pass
    339 us a call, every step). Per block of MOVE_BLOCK nodes a flat branch-free count of the moves
    above the current second largest (it vectorises); only a block with one (rare once the two
    largest are known) is walked again, exactly. The two largest of a set do not depend on the
    order it is walked in: the same floats as a whole-grid pass."""
    xf = x.reshape(x.shape[0] * 3)
    xbf = xb.reshape(xb.shape[0] * 3)
    a = 0.0
    b = 0.0
    block = np.uint64(MOVE_BLOCK)
    for k in range(spans.shape[0]):
        end = spans[k, 1]
        for lo in range(spans[k, 0], end, block):
            hi = min(lo + block, end)
            c = 0
            for p in range(lo, hi):
                dx = xf[3 * p] - xbf[3 * p]
                dy = xf[3 * p + 1] - xbf[3 * p + 1]
                dz = xf[3 * p + 2] - xbf[3 * p + 2]
                c += np.int64(not (dx * dx + dy * dy + dz * dz <= b))  # (NaN counts)
            if c > 0:
                a, b, nan = _top2_span(xf, xbf, lo, hi, a, b)
                if nan:
                    return a, b, True
    return a, b, False


@njit(cache=True, nogil=True)
def _snapshot_gap(x, xb, xb2, spans):
    """xb2 = x on the live nodes (an inner build) and the sum of the two largest distances |x - xb|
    (since the outer build) then, m (NaN if any is): _bounded_outer's bound until the next inner build."""
    a = 0.0
    b = 0.0
    for k in range(spans.shape[0]):
        for p in range(spans[k, 0], spans[k, 1]):
            dx = x[p, 0] - xb[p, 0]
            dy = x[p, 1] - xb[p, 1]
            dz = x[p, 2] - xb[p, 2]
            m2 = dx * dx + dy * dy + dz * dz
            if not (m2 <= b):
                if not (m2 == m2):
                    a = b = np.nan
                elif m2 > a:
                    b = a
                    a = m2
                else:
                    b = m2
            xb2[p, 0] = x[p, 0]
            xb2[p, 1] = x[p, 1]
            xb2[p, 2] = x[p, 2]
    return math.sqrt(a) + math.sqrt(b)


@njit(cache=True, nogil=True)
def _bounded_outer(x, xb, xb2, top, spans, skin, valid):
    """The move pass of a call: the two largest squared moves since xb2 (the inner build) into
    top[2:4], since xb (the outer build) into top[0:2], the NaN flags returned; xb is read only when
    the outer list may be stale. For the two nodes p, q that moved most since the outer build,
    |x - xb|_p + |x - xb|_q <= (|x - xb2|_p + |x - xb2|_q) + (|xb2 - xb|_p + |xb2 - xb|_q): at most
    the two largest moves since the inner build plus top[4] (_snapshot_gap's sum at that build).
    While that is within the skin (less 1e-9 of it, for rounding) the outer list is not stale
    (_stale) and top[0:2] = 0 says so: the decision the exact moves give, so the same rebuilds and
    bits, from one pass over x and xb2 instead of x, xb and xb2. valid: the lists and top[4] are
    set (a build since the last reset). Otherwise the exact moves since xb too."""
    a2, b2, nan2 = _moves_one(x, xb2, spans)
    top[2] = a2
    top[3] = b2
    top[0] = 0.0
    top[1] = 0.0
    if valid and not nan2 and math.sqrt(a2) + math.sqrt(b2) + top[4] <= skin * (1.0 - 1e-9):
        return False, nan2
    a1, b1, nan1 = _moves_one(x, xb, spans)
    top[0] = a1
    top[1] = b1
    return nan1, nan2


@njit(cache=True, nogil=True, inline="always")
def _stale(nan, a, b, skin):
    """Whether a Verlet list of this skin must be rebuilt: some node moved more than skin / 2 and
    the two largest moves (a, b squared) add up to more than skin (NaN: always)."""
    return nan or (a > 0.25 * skin * skin and not (math.sqrt(a) + math.sqrt(b) <= skin))


@njit(cache=True, nogil=True)
def _snapshot(x, xb, spans):
    """xb = x on the live nodes (spans, as _moves_one): the positions a Verlet list was built at."""
    for k in range(spans.shape[0]):
        for p in range(spans[k, 0], spans[k, 1]):
            xb[p, 0] = x[p, 0]
            xb[p, 1] = x[p, 1]
            xb[p, 2] = x[p, 2]


def live_spans(live: np.ndarray) -> np.ndarray:
    """(K, 2) uint64: the runs [lo, hi) of consecutive indices in the sorted index array `live`
    (unsigned, as kernels.row_spans: the move pass's loops then vectorise)."""
    live = np.asarray(live, np.int64)
    if len(live) == 0:
        return np.zeros((0, 2), np.uint64)
    cut = np.nonzero(np.diff(live) != 1)[0]
    lo = live[np.concatenate(([0], cut + 1))]
    hi = live[np.concatenate((cut, [len(live) - 1]))] + 1
    return np.ascontiguousarray(np.stack([lo, hi], axis=1).astype(np.uint64))


@njit(cache=True, nogil=True)
def _inner_list(x, pairs, npairs, search2, ipairs):
    """The inner Verlet list: the first npairs of the outer list closer than sqrt(search2) now (NaN
    kept), in their order, into ipairs; returns how many."""
    m = 0
    for k in range(npairs):
        p = pairs[k, 0]
        q = pairs[k, 1]
        dx = x[p, 0] - x[q, 0]
        dy = x[p, 1] - x[q, 1]
        dz = x[p, 2] - x[q, 2]
        if not (dx * dx + dy * dy + dz * dz >= search2):  # (NaN kept)
            ipairs[m, 0] = p
            ipairs[m, 1] = q
            m += 1
    return m


@njit(cache=True, nogil=True)
def self_contact(x, v, h, inv_mass, ex_ptr, ex_nbr, ex_box, W, r, margin, skin, skin2, live, spans, start, occ,
                 s_id, s_key, s_x, s_tmp, s_bucket, gx, sel, forward, dense, xb, pairs, xb2, ipairs, top, state,
                 zone_pq, zone_r, band):
    """One self-contact sweep over all live particles; x, v (N, 3) C-contiguous, corrected in place.

    Every non-excluded pair closer than r + margin: closer than r -> pushed apart to r (inverse-
    mass weighted) and its approaching normal velocity removed; otherwise its approaching normal
    velocity is limited to gap / h. Returns the number of pairs that were closer than r.

    Two Verlet lists: `pairs` (every candidate closer than r + margin + skin at its build, from the
    dense cells, or the hash where no dense box fits; positions xb) and, drawn from it, `ipairs` (closer than r + margin + skin2 at its build,
    positions xb2), which is the one walked every call. Each is rebuilt when the two largest moves
    since its build add up to more than its skin.
    state (6,) int64: [pairs (-1: rebuild), builds, overflows, calls, ipairs (-1: rebuild), inner builds].
    """
    state[3] += 1
    if live.shape[0] == 0:
        return 0
    reach, inv_h = r + margin, 1.0 / h
    nan1, nan2 = _bounded_outer(x, xb, xb2, top, spans, skin, state[0] >= 0 and state[4] >= 0)
    full = state[0] < 0 or _stale(nan1, top[0], top[1], skin)
    if full:
        state[1] += 1
        _snapshot(x, xb, spans)
        search = reach + skin
        NX, npairs = _dense_list(x, live, search, ex_ptr, ex_nbr, ex_box, W, dense, start, s_id, s_key, s_tmp, sel,
                                 ipairs, pairs)
        if NX == 0:
            build_hash(x, live, 1.0 / search, start, occ, s_id, s_key, s_x, s_tmp, s_bucket)
            npairs = _scan(x, v, inv_mass, r, reach, inv_h, search, start, occ, s_id, s_key, s_x, ex_ptr, ex_nbr,
                           forward, s_bucket, gx, sel, pairs, True)
        state[0] = npairs
        if npairs < 0:
            state[2] += 1
            state[4] = -1
            if NX > 0:
                build_hash(x, live, 1.0 / search, start, occ, s_id, s_key, s_x, s_tmp, s_bucket)
            return _scan(x, v, inv_mass, r, reach, inv_h, search, start, occ, s_id, s_key, s_x, ex_ptr, ex_nbr,
                         forward, s_bucket, gx, sel, pairs, False) + _seam_zone(x, v, inv_mass, zone_pq, zone_r, inv_h)
    if full or state[4] < 0 or _stale(nan2, top[2], top[3], skin2):
        state[5] += 1
        top[4] = _snapshot_gap(x, xb, xb2, spans)
        state[4] = _inner_list(x, pairs, state[0], (reach + skin2) * (reach + skin2), ipairs)
    r2 = r * r
    reach2 = reach * reach
    hits = 0
    for k in range(state[4]):  # (the same code as in _scan: see the note there)
        p = ipairs[k, 0]
        q = ipairs[k, 1]
        dx = x[p, 0] - x[q, 0]
        dy = x[p, 1] - x[q, 1]
        dz = x[p, 2] - x[q, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < reach2:
            dvx = v[p, 0] - v[q, 0]
            dvy = v[p, 1] - v[q, 1]
            dvz = v[p, 2] - v[q, 2]
            # act if touching or approaching (apart and separating: nothing to do)
            if d2 < r2 or dvx * dx + dvy * dy + dvz * dz < 0.0:
                nx, ny, nz, c, dv = _terms(dx, dy, dz, d2, r, inv_h, dvx, dvy, dvz)
                wp = inv_mass[p]
                ap = wp / (wp + inv_mass[q])  # momentum: m_p ap = m_q aq
                aq = 1.0 - ap
                if c > 0.0:
                    hits += 1
                    x[p, 0] += ap * c * nx
                    x[p, 1] += ap * c * ny
                    x[p, 2] += ap * c * nz
                    x[q, 0] -= aq * c * nx
                    x[q, 1] -= aq * c * ny
                    x[q, 2] -= aq * c * nz
                if dv > 0.0:
                    v[p, 0] += ap * dv * nx
                    v[p, 1] += ap * dv * ny
                    v[p, 2] += ap * dv * nz
                    v[q, 0] -= aq * dv * nx
                    v[q, 1] -= aq * dv * ny
                    v[q, 2] -= aq * dv * nz
    hits += band_contact(x, v, h, inv_mass, pairs, state, r, margin, skin, PUSH_SPEED, ex_ptr, ex_nbr, band)  # (engine.bandcontact)
    return hits + _seam_zone(x, v, inv_mass, zone_pq, zone_r, inv_h)


@njit(cache=True, nogil=True)
def _listed(src, m, piece, reach, seam_reach, dist, seen, mark, dsc):
    """_bounded_dijkstra's list for one source from the m states it reached (seen[:m]): each node
    once, into seen[:k], its shortest qualifying distance (either layer) into dsc[:k], returns k;
    dist and mark reset for the next source (mark[g] holds g's slot + 1 meanwhile)."""
    N = mark.shape[0]
    k = 0
    for t in range(m):
        w = seen[t]
        g = w % N
        other = w >= N or piece[g] != piece[src]
        if g != src and dist[w] <= (seam_reach if other else reach):
            if mark[g] == 0:
                mark[g] = k + 1
                seen[k] = g
                dsc[k] = dist[w]
                k += 1
            elif dist[w] < dsc[mark[g] - 1]:
                dsc[mark[g] - 1] = dist[w]
        dist[w] = np.inf
    dist[src] = np.inf
    for t in range(k):
        mark[seen[t]] = 0
    return k


@njit(cache=True, nogil=True)
def _bounded_dijkstra(adj_ptr, adj_nbr, adj_w, adj_tie, piece, sources, reach, seam_reach, dist, heap_d, heap_n,
                      seen, mark, dsc, out_ptr, out_nbr, out_d, fill):
    """Per source: every node within fabric distance `reach`, or `seam_reach` along a path to the
    other side of a seam, itself left out, sorted, into out_nbr from out_ptr[source] (fill), or only
    counted into out_ptr[source + 1] (not fill). The other side: another piece (piece (N,)), or the
    same piece along a path that crossed seam ties (adj_tie) an odd number of times (a dart's other
    leg); a path out across a seam and back to the same side has only `reach`.
    The search runs on two layers of the N nodes: state u + N * k, k the parity of the ties crossed
    so far. Every state within max(reach, seam_reach) is expanded (a path may run further than
    `reach` before it crosses). dist (2N,): all inf on entry and on return; heap_d/heap_n: a lazy
    binary heap, capacity >= 2 x edges + 1; seen (2N,) and mark (N,) scratch (mark all 0 on entry
    and on return); dsc (2N,) scratch. With fill, out_d (parallel to out_nbr) gets each listed
    node's shortest qualifying fabric distance (> reach: listed only through a seam, SeamZone)."""
    N = mark.shape[0]
    far = max(reach, seam_reach)
    for src in sources:
        heap_d[0] = 0.0
        heap_n[0] = src
        nh = 1
        dist[src] = 0.0
        m = 0
        while nh > 0:
            d = heap_d[0]
            u = heap_n[0]
            nh -= 1  # pop: the last entry sifts down from the root
            if nh > 0:
                ld = heap_d[nh]
                ln = heap_n[nh]
                c = 0
                while True:
                    ch = 2 * c + 1
                    if ch >= nh:
                        break
                    if ch + 1 < nh and heap_d[ch + 1] < heap_d[ch]:
                        ch += 1
                    if heap_d[ch] >= ld:
                        break
                    heap_d[c] = heap_d[ch]
                    heap_n[c] = heap_n[ch]
                    c = ch
                heap_d[c] = ld
                heap_n[c] = ln
            if d > dist[u]:
                continue  # a stale entry
            layer = u // N
            for e in range(adj_ptr[u - layer * N], adj_ptr[u - layer * N + 1]):
                w = adj_nbr[e] + N * (layer ^ adj_tie[e])
                nd = d + adj_w[e]
                if nd <= far and nd < dist[w]:
                    if dist[w] == np.inf:  # reached for the first time
                        seen[m] = w
                        m += 1
                    dist[w] = nd
                    c = nh  # push: sift up
                    nh += 1
                    while c > 0:
                        par = (c - 1) >> 1
                        if heap_d[par] <= nd:
                            break
                        heap_d[c] = heap_d[par]
                        heap_n[c] = heap_n[par]
                        c = par
                    heap_d[c] = nd
                    heap_n[c] = w
        k = _listed(src, m, piece, reach, seam_reach, dist, seen, mark, dsc)
        if fill:
            k0 = out_ptr[src]
            order = np.argsort(seen[:k])
            for t in range(k):
                out_nbr[k0 + t] = seen[order[t]]
                out_d[k0 + t] = dsc[order[t]]
        else:
            out_ptr[src + 1] = k


def fabric_graph(model, seams: bool = True, ties: bool = False) -> tuple[np.ndarray, ...]:
    """(ptr (N + 1,), neighbour, length in cells) CSR of the fabric: every grid link (structural 1,
    shear sqrt 2; none where the pattern cuts it) and, with seams, every bonding pair as edges
    between the grid particles its two points are embedded on, of length the points' rest distances
    to those particles (each in its piece's cells). ties: also (per edge) whether it is a seam's."""
    H, W = model.H, model.W
    N = H * W
    g = np.arange(N, dtype=np.int64).reshape(H, W)
    us, vs, ws, ts = [], [], [], []
    for k, (di, dj), length in ((model.kx, (0, 1), 1.0), (model.ky, (1, 0), 1.0), (model.kd1, (1, 1), math.sqrt(2.0)),
                                (model.kd2, (1, -1), math.sqrt(2.0))):
        i, j = np.nonzero(k > 0)
        ok = (i + di < H) & (j + dj >= 0) & (j + dj < W)
        i, j = i[ok], j[ok]
        us.append(g[i, j])
        vs.append(g[i + di, j + dj])
        ws.append(np.full(len(i), length))
        ts.append(np.zeros(len(i), bool))
    pts, emb = model.pts, model.emb
    if seams and len(pts.pair_a):
        uv = model.uv.reshape(N, 2)
        cell = np.array([pi.grid.cell for pi in model.pieces])
        for a, b in zip(pts.pair_a, pts.pair_b):
            ia, ib = emb.idx[a][emb.idx[a] >= 0], emb.idx[b][emb.idx[b] >= 0]
            da = np.linalg.norm(uv[ia] - pts.uv[a], axis=1) / cell[pts.piece[a]]
            db = np.linalg.norm(uv[ib] - pts.uv[b], axis=1) / cell[pts.piece[b]]
            us.append(np.repeat(ia, len(ib)))
            vs.append(np.tile(ib, len(ia)))
            ws.append((da[:, None] + db[None, :]).reshape(-1))
            ts.append(np.ones(len(ia) * len(ib), bool))
    u, v, w, t = np.concatenate(us), np.concatenate(vs), np.concatenate(ws), np.concatenate(ts)
    u, v, w, t = np.r_[u, v], np.r_[v, u], np.r_[w, w], np.r_[t, t]  # both directions
    order = np.lexsort((v, u))
    u, v, w, t = u[order], v[order], w[order], t[order]
    ptr = np.zeros(N + 1, np.int64)
    np.add.at(ptr, u + 1, 1)
    out = (np.cumsum(ptr), v.astype(np.int64), w.astype(np.float64))
    return out + (t,) if ties else out


def fabric_exclusions(model, live: np.ndarray, reach: float | None = None, seams: bool = True,
                      seam_reach: float | None = None, distances: bool = False) -> tuple[np.ndarray, ...]:
    """(ptr (N + 1,), sorted neighbours) CSR: for each live particle, every particle within fabric
    distance `reach` cells (default EXCLUDE_REACH) of it, or within `seam_reach` (default
    SEAM_EXCLUDE_REACH) on the other side of a seam (another piece, or a dart's other leg:
    _bounded_dijkstra) (the module docstring's exclusions; fabric_graph). Symmetric.
    distances: also each neighbour's fabric distance, cells (the shortest that lists it)."""
    reach = EXCLUDE_REACH if reach is None else reach
    seam_reach = SEAM_EXCLUDE_REACH if seam_reach is None else seam_reach
    N = model.H * model.W
    ptr, nbr, w, tie = fabric_graph(model, seams, ties=True)
    dist = np.full(2 * N, np.inf)
    hd, hn = np.zeros(2 * len(nbr) + 1), np.zeros(2 * len(nbr) + 1, np.int64)
    src = np.asarray(live, np.int64)
    cnt = np.zeros(N + 1, np.int64)
    seen = np.zeros(2 * N, np.int64)
    mark = np.zeros(N, np.int64)
    args = (ptr, nbr, w, tie.astype(np.int64), model.piece_id.reshape(N).astype(np.int64), src, float(reach),
            float(seam_reach), dist, hd, hn, seen, mark, np.zeros(2 * N))
    _bounded_dijkstra(*args, cnt, np.zeros(0, np.int64), np.zeros(0), False)
    out_ptr = np.cumsum(cnt)
    out_nbr = np.zeros(int(out_ptr[-1]), np.int64)
    out_d = np.zeros(int(out_ptr[-1]))
    _bounded_dijkstra(*args, out_ptr, out_nbr, out_d, True)
    return (out_ptr, out_nbr, out_d) if distances else (out_ptr, out_nbr)


def seam_zone(ex_ptr: np.ndarray, ex_nbr: np.ndarray, ex_d: np.ndarray, reach: float, b: float, r: float,
              slope: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The seam zone's pairs (Z, 2) (p < q) and contact radii (Z,), m: the excluded pairs listed only
    through a seam (fabric distance D > reach cells, fabric_exclusions' distances), each colliding
    at min(r, slope D b) (default SEAM_FOLD_SLOPE; module docstring). slope 0: no pairs (the zone off)."""
    slope = SEAM_FOLD_SLOPE if slope is None else slope
    if not slope > 0.0:  # the zone off: an empty list, nothing walked per call
        return np.zeros((0, 2), np.int64), np.zeros(0)
    p = np.repeat(np.arange(len(ex_ptr) - 1, dtype=np.int64), np.diff(ex_ptr))
    keep = (ex_d > reach) & (p < ex_nbr)
    pq = np.ascontiguousarray(np.stack([p[keep], ex_nbr[keep]], axis=1))
    return pq, np.minimum(r, slope * ex_d[keep] * b)


def seams_near(model, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Per grid particle (N,): how many distinct seams have a sewn point within `reach` cells of it
    (rest positions, in its own piece), and the first of them (-1: none). Used by single_seam_zone."""
    from scipy.spatial import cKDTree
    N = model.H * model.W
    uv, pid = model.uv.reshape(N, 2), model.piece_id.reshape(N)
    cell = np.array([pc.grid.cell for pc in model.pieces])
    pts = model.pts
    count, first = np.zeros(N, np.int64), np.full(N, -1, np.int64)
    for s in np.unique(pts.seam[pts.seam >= 0]):
        hit = np.zeros(N, bool)
        for piece in np.unique(pts.piece[pts.seam == s]):
            mine = np.nonzero(pid == piece)[0]
            d, _ = cKDTree(pts.uv[(pts.seam == s) & (pts.piece == piece)]).query(
                uv[mine], distance_upper_bound=reach * cell[piece])
            hit[mine[np.isfinite(d)]] = True
        first[hit & (count == 0)] = s
        count[hit] += 1
    return count, first


def single_seam_zone(model, zone_pq: np.ndarray, reach: float) -> np.ndarray:
    """(Z,) bool: the zone pairs beside one seam only: every seam within `reach` cells of either
    particle is the same one (not at a junction, a corner, or a strip narrower than 2 x reach
    between two seams, as a godet's slit: there the pieces meet folded by design)."""
    count, first = seams_near(model, reach)
    p, q = zone_pq[:, 0], zone_pq[:, 1]
    return ((count[p] <= 1) & (count[q] <= 1) & (count[p] + count[q] >= 1)
            & ((first[p] == first[q]) | (count[p] == 0) | (count[q] == 0)))


def _seam_distance(model) -> np.ndarray:
    """Per grid particle (N,): its rest (uv) distance to the nearest sewn point of its piece, cells
    (inf: a piece with no seam)."""
    from scipy.spatial import cKDTree
    N = model.H * model.W
    uv, pid = model.uv.reshape(N, 2), model.piece_id.reshape(N)
    pts = model.pts
    out = np.full(N, np.inf)
    for piece, pc in enumerate(model.pieces):
        sel = (pts.seam >= 0) & (pts.piece == piece)
        if sel.any():
            mine = np.nonzero(pid == piece)[0]
            out[mine] = cKDTree(pts.uv[sel]).query(uv[mine])[0] / pc.grid.cell
    return out


def _outward(model, live_mask: np.ndarray, dseam: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Per particle of g: its live, linked grid neighbour (one structural step) farthest from the
    seam, if at least half a cell farther than itself; -1 where none is."""
    H, W = model.H, model.W
    i, j = g // W, g % W
    best, bd = np.full(len(g), -1, np.int64), dseam[g] + 0.5
    for k, di, dj in ((model.kx, 0, 1), (model.kx, 0, -1), (model.ky, 1, 0), (model.ky, -1, 0)):
        ni, nj = i + di, j + dj
        ok = (ni >= 0) & (ni < H) & (nj >= 0) & (nj < W)
        li, lj = np.where(di + dj > 0, i, ni), np.where(di + dj > 0, j, nj)  # the link's own node
        ok[ok] &= k[li[ok], lj[ok]] > 0
        n = np.where(ok, ni * W + nj, 0)
        ok &= live_mask[n]
        far = ok & (dseam[n] > bd)
        best[far], bd[far] = n[far], dseam[n[far]]
    return best


def fold_guard(model, ex_ptr: np.ndarray, ex_nbr: np.ndarray, ex_d: np.ndarray, live_mask: np.ndarray,
               gap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The fold guard's quads (Z, 4) (p, q, p', q') and gaps (Z,), cells -> times b by the caller:
    every pair (p, q) excluded only through one seam (seam_zone's pairs, single_seam_zone) with, for
    each, its grid neighbour one step farther from the seam (p', q'). While the outer pair lies within
    FOLD_FLAT x r (the seam folded flat into a fin), p - q may not fall below `gap` along the outer
    pair's separation: the inner rows beside a seam folded flat cannot pass through each other
    (GarmentCode s037's leg seam: the rows one cell out passed, the rows two out held at r, the two
    separations at cos -0.44 and -0.63), and at any open angle the guard never touches (there
    p - q is parallel to p' - q'). gap 0: none."""
    if not gap > 0.0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    pq, _ = seam_zone(ex_ptr, ex_nbr, ex_d, EXCLUDE_REACH, 1.0, 1.0, slope=1.0)
    pq = pq[single_seam_zone(model, pq, SEAM_EXCLUDE_REACH)]
    dseam = _seam_distance(model)
    po, qo = _outward(model, live_mask, dseam, pq[:, 0]), _outward(model, live_mask, dseam, pq[:, 1])
    ok = (po >= 0) & (qo >= 0)
    quads = np.ascontiguousarray(np.stack([pq[ok, 0], pq[ok, 1], po[ok], qo[ok]], axis=1))
    return quads, np.full(len(quads), float(gap))


@njit(cache=True, nogil=True)
def _fold_guard(x, v, inv_mass, quads, gaps, flat, inv_h):
    """fold_guard's one-sided contacts: (x_p - x_q) . s >= gap, s the unit separation of the outer
    pair (p', q'), only while |x_p' - x_q'| < flat; the push bounded as the lists' (PUSH_SPEED h),
    the velocity along s that deepens it removed. Returns the pairs pushed."""
    hits = 0
    cap = PUSH_SPEED / inv_h
    for k in range(quads.shape[0]):
        p, q, po, qo = quads[k, 0], quads[k, 1], quads[k, 2], quads[k, 3]
        sx = x[po, 0] - x[qo, 0]
        sy = x[po, 1] - x[qo, 1]
        sz = x[po, 2] - x[qo, 2]
        ls = math.sqrt(sx * sx + sy * sy + sz * sz)
        if not (ls > 0.0 and ls < flat):
            continue
        sx /= ls
        sy /= ls
        sz /= ls
        g = (x[p, 0] - x[q, 0]) * sx + (x[p, 1] - x[q, 1]) * sy + (x[p, 2] - x[q, 2]) * sz
        if g >= gaps[k]:
            continue
        ap = inv_mass[p] / (inv_mass[p] + inv_mass[q])
        aq = 1.0 - ap
        c = min(gaps[k] - g, cap)
        hits += 1
        x[p, 0] += ap * c * sx
        x[p, 1] += ap * c * sy
        x[p, 2] += ap * c * sz
        x[q, 0] -= aq * c * sx
        x[q, 1] -= aq * c * sy
        x[q, 2] -= aq * c * sz
        dv = (v[p, 0] - v[q, 0]) * sx + (v[p, 1] - v[q, 1]) * sy + (v[p, 2] - v[q, 2]) * sz
        if dv < 0.0:
            v[p, 0] -= ap * dv * sx
            v[p, 1] -= ap * dv * sy
            v[p, 2] -= ap * dv * sz
            v[q, 0] += aq * dv * sx
            v[q, 1] += aq * dv * sy
            v[q, 2] += aq * dv * sz
    return hits


@njit(cache=True, nogil=True)
def _seam_zone(x, v, inv_mass, zone_pq, zone_r, inv_h):
    """The seam zone's contacts (seam_zone), each pair at its own radius, in list order, with the
    same response as the lists' (_terms; the margin MARGIN_FACTOR x its radius). Returns the pairs
    that were closer than their radius. The response is written out as in _scan's and
    self_contact's list walks, for their measured reason (a shared helper made the walk 4-5x slower)."""
    if zone_pq.shape[1] == 4:  # the fold guard's quads (fold_guard): zone_r = [flat, gap, gap, ...]
        return _fold_guard(x, v, inv_mass, zone_pq, zone_r[1:], zone_r[0], inv_h)
    hits = 0
    for k in range(zone_pq.shape[0]):
        p = zone_pq[k, 0]
        q = zone_pq[k, 1]
        rz = zone_r[k]
        dx = x[p, 0] - x[q, 0]
        dy = x[p, 1] - x[q, 1]
        dz = x[p, 2] - x[q, 2]
        d2 = dx * dx + dy * dy + dz * dz
        reach = rz * (1.0 + MARGIN_FACTOR)
        if d2 < reach * reach:
            dvx = v[p, 0] - v[q, 0]
            dvy = v[p, 1] - v[q, 1]
            dvz = v[p, 2] - v[q, 2]
            if d2 < rz * rz or dvx * dx + dvy * dy + dvz * dz < 0.0:
                nx, ny, nz, c, dv = _terms(dx, dy, dz, d2, rz, inv_h, dvx, dvy, dvz)
                ap = inv_mass[p] / (inv_mass[p] + inv_mass[q])
                aq = 1.0 - ap
                if c > 0.0:
                    hits += 1
                    x[p, 0] += ap * c * nx
                    x[p, 1] += ap * c * ny
                    x[p, 2] += ap * c * nz
                    x[q, 0] -= aq * c * nx
                    x[q, 1] -= aq * c * ny
                    x[q, 2] -= aq * c * nz
                if dv > 0.0:
                    v[p, 0] += ap * dv * nx
                    v[p, 1] += ap * dv * ny
                    v[p, 2] += ap * dv * nz
                    v[q, 0] -= aq * dv * nx
                    v[q, 1] -= aq * dv * ny
                    v[q, 2] -= aq * dv * nz
    return hits


class SelfContact:
    """Everything self_contact needs for one model, allocated once (nothing is allocated per call).

    Build once:   sc = SelfContact(model);  sc_args = sc.args()   (a tuple of arrays and floats)
    Per step, after leapfrog's x += h V (and before the body collision, so the body has the last
    word):
        from Python:  sc.apply(x, v, h)
        in numba:     self_contact(x, v, h, *sc_args)   (sc_args passed into the jitted loop)
    x, v: the (N, 3) C-contiguous state, N = H * W. The Verlet list lives in the arrays held here
    and persists between calls; a jump of x (a restored state) only triggers a rebuild.
    """

    def __init__(self, model, radius: float | None = None, factor: float = RADIUS_FACTOR,
                 margin: float | None = None, skin: float | None = None, inner_skin: float | None = None,
                 exclude_seams: bool = True, enabled: bool = True,
                 pairs_per_particle: int = PAIRS_PER_PARTICLE, inv_mass: np.ndarray | None = None,
                 zone_slope: float | None = None, fold_gap: float = 0.0, band: bool = False):
        H, W = model.H, model.W
        N = H * W
        # inv_mass: the run's (mass scaling, pinned particles: those never move, so never collide)
        self.inv_mass = np.array(model.inv_mass.reshape(N) if inv_mass is None else inv_mass, dtype=np.float64)
        live_mask = self.inv_mass > 0
        b_min = float(model.rest[model.rest > 0].min()) if live_mask.any() else 1.0
        self.r = float(radius) if radius is not None else factor * b_min
        self.margin = MARGIN_FACTOR * self.r if margin is None else float(margin)
        self.skin = SKIN_FACTOR * self.r if skin is None else float(skin)
        self.skin2 = min(INNER_SKIN_FACTOR * self.r, self.skin) if inner_skin is None else float(inner_skin)
        if not (self.r > 0 and self.margin >= 0 and self.skin > 0 and 0 < self.skin2 <= self.skin):
            raise ValueError(f"need r > 0, margin >= 0, 0 < inner_skin <= skin (got {self.r}, {self.margin}, "
                             f"{self.skin2}, {self.skin})")
        self.live = np.nonzero(live_mask)[0].astype(np.int64) if enabled else np.zeros(0, np.int64)
        self.spans = live_spans(self.live)  # the move pass's runs of live nodes (_moves_one)
        self.ex_ptr, self.ex_nbr, ex_d = fabric_exclusions(model, self.live, seams=exclude_seams, distances=True)
        self.zone_pq, self.zone_r = seam_zone(self.ex_ptr, self.ex_nbr, ex_d, EXCLUDE_REACH, b_min, self.r, zone_slope)
        if len(self.zone_pq):
            keep = single_seam_zone(model, self.zone_pq, SEAM_EXCLUDE_REACH)
            self.zone_pq, self.zone_r = np.ascontiguousarray(self.zone_pq[keep]), self.zone_r[keep]
        if fold_gap > 0.0:
            quads, gaps = fold_guard(model, self.ex_ptr, self.ex_nbr, ex_d, live_mask & enabled, fold_gap)
            if len(quads):  # the walk's one list: the zone, or the guard (zone_r = [flat, gaps...], m)
                if len(self.zone_pq):
                    raise ValueError("the seam zone and the fold guard are alternatives: set one")
                self.zone_pq, self.zone_r = quads, np.r_[FOLD_FLAT * self.r, gaps * b_min]
        self.W = int(W)
        self.ex_box = box_exclusions(self.ex_ptr, self.ex_nbr, self.live, self.W)
        n = len(self.live)
        nb = 16
        while nb < 4 * n:  # (4 x: fewer collisions, ~10 % faster builds than 2 x)
            nb *= 2
        m = max(n, 1)
        self.start = np.zeros(nb + 1, np.int64)
        self.occ = np.zeros((nb + 63) // 64, np.uint64)
        self.s_id = np.zeros(m, np.int64)
        self.s_key = np.zeros(m, np.int64)
        self.s_x = np.zeros((m, 3))
        self.s_tmp = np.zeros(m, np.int64)
        self.s_bucket = np.zeros(m, np.int64)
        self.gx = np.zeros((3, m))
        # the dense cells of the scan (build_dense): a garment's box has ~5-30 rows of cells (z, y) per
        # 100 live particles while sewing; more rows than this (a far-flung piece) take the hash
        self.dense = (np.zeros(DENSE_ROWS_PER_PARTICLE * m + 4096, np.int64), np.zeros(m, np.int64),
                      np.zeros(m, np.int64), np.zeros((3, m)), np.zeros((2, m), np.int64),
                      np.zeros(DENSE_ROWS_PER_PARTICLE * m + 4096, np.int64), np.zeros(m + 1, np.int64))
        self.sel = np.zeros(m, np.int64)
        self.forward = FORWARD.copy()
        self.xb = np.zeros((N, 3))
        self.pairs = np.zeros((pairs_per_particle * n + 1024, 2), np.int64)
        self.xb2 = np.zeros((N, 3))
        self.ipairs = np.zeros_like(self.pairs)
        self.top = np.zeros(5)  # the move pass's two largest moves since xb, since xb2; _snapshot_gap's bound
        self.state = np.array([-1, 0, 0, 0, -1, 0], np.int64)
        self.band = band_group(model, self.inv_mass, band and enabled, n)  # the outline band (engine.bandcontact)

    def reset(self) -> None:
        """Rebuild the list on the next call (never needed for correctness)."""
        self.state[0] = -1
        self.state[4] = -1

    @property
    def n_pairs(self) -> int:
        """Candidate pairs in the current list (-1 before the first build or after an overflow)."""
        return int(self.state[0])

    @property
    def builds(self) -> int:
        return int(self.state[1])

    @property
    def overflows(self) -> int:
        return int(self.state[2])

    @property
    def calls(self) -> int:
        return int(self.state[3])

    @property
    def n_inner(self) -> int:
        """Pairs in the inner list, walked every call (-1 before its first build)."""
        return int(self.state[4])

    @property
    def inner_builds(self) -> int:
        return int(self.state[5])

    def args(self) -> tuple:
        """The arguments of self_contact after (x, v, h): self_contact(x, v, h, *sc.args())."""
        return (self.inv_mass, self.ex_ptr, self.ex_nbr, self.ex_box, self.W, self.r, self.margin,
                self.skin, self.skin2, self.live, self.spans, self.start, self.occ, self.s_id, self.s_key, self.s_x,
                self.s_tmp, self.s_bucket, self.gx, self.sel, self.forward, self.dense, self.xb, self.pairs, self.xb2,
                self.ipairs, self.top, self.state, self.zone_pq, self.zone_r, self.band)

    def apply(self, x: np.ndarray, v: np.ndarray, h: float) -> int:
        """One self_contact call; returns the number of pairs that were closer than r."""
        return int(self_contact(x, v, float(h), *self.args()))
