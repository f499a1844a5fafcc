"""Sewing keeps every piece near the height the pattern places it at (with a body).

Why: sewing runs without gravity, so nothing but the seams' pulls (internal forces) moves the
pieces, and where the garment ends up depends on which seams close first. GarmentCode places a
flared skirt's panels upright at the hem's radius, 75-90 cm out round the A-posed arms, their hem
corners already touching: those close first and act as hinges, each panel swings its waist edge
in and down about its hem, the light waistband (15 g against 174 g of panels) is pulled down to
meet it, and the skirt ends sewn inside out with its waistband at knee height (s016: waistband
centre 1.04 -> 0.48 m while the panels' centres moved 3-5 cm; s030: 0.97 -> 0.50 m); the drape
then let it fall off the hips to the feet, still moving at the CPU cap. The pattern's placement
says at what height each piece belongs on the body; seams that close by moving pieces towards
each other hardly need to move them vertically (the bundled T-shirt's pieces: 1-5 cm).

So while sewing, each piece placed on the body keeps its mass-weighted centre near `band` of its
starting height: past it, after every chunk of steps, the piece's mean vertical velocity away from
the band is removed, uniformly over the piece (no strain, no change in how it hangs or folds; it may
creep past the band by what one chunk's pull adds). Not also shifted back to the band's edge: with
that, s030's waistband, held at the edge against pulls still doubling, blew up (4 back-offs at
t = 1.0 s); without, it sews on (3.8 mm gap at 1.3 s, waistband 14 cm up). Inside the band nothing is
touched (a run whose pieces stay in it
is bit-identical to one without the limit). The drape is free of it: only the path to the sewn
state changes, not the static equilibrium the drape then finds.

Grouped (`sew_height_group`): one centre for all held pieces together. Pieces placed on the body
move towards each other to close their seams (GarmentCode's hoody: back torsos up 10-11 cm, hood
down 8.5 cm, past a per-piece band at 0.26 s), but their common centre stays (3.2 cm at most);
what drags the whole placed group up or down the body is the reaction to far pieces (sewing
conserves momentum: no gravity, internal forces), and that is what the grouped band stops.

Garment centre (`sew_centre_band`, opt-in): the whole garment's centre of mass (every piece, placed
on the body or not), pinned: once more than the band below where it started, it loses its mean
vertical velocity and is moved back to the band's edge by one uniform shift (a rigid translation:
nothing strains, unlike a per-piece shift). Below only: the body lifts tops and dresses while
sewing (centre up 5-22 cm: s004 7.8, s012 5.4, s026 12.6, s033 22.2, the T-shirt 5.9, the dress 7.8;
never more than 1.2 cm down: the trousers), onto the shoulders or the waist, where the drape's
gravity finds them hanging; a garment slid down the legs does not climb back.

Why: sewing has no gravity and the seams' pulls are internal, so only the body moves that centre,
and GarmentCode's pants slide down it. s006: its pants' top (95 cm) is placed at y 0.87-0.92 m on
103-106 cm of hips; from 0.2 s of sewing ~70 of their particles press on the body's downward-facing
surface at y 0.82 (the seat's underside), the body's push accelerates the whole garment, every
piece at the same -1.1 to -1.3 m/s, and it slides 46 cm to the ankles by 0.8 s. The per-piece band
cannot stop it: GarmentCode places the pant legs 12+ cm off the body, so only the cuffs and a
waistband are held. The velocity alone (no shift) let the centre creep 3.3 cm in 0.8 s at a 2 cm
band (the push grows as the seams close), so it is pinned. Measured at 0.02 m (60 s CPU cap, the
corpus, a loaded host; before -> after): s006 sew travel -490 -> -28 mm, gap 1.70 -> 1.16 mm,
31 -> 14 crossings, but length 2.4 -> 11 % (held on the hips: body stretch 9 %), still capped in
the drape; s013 -469 -> +76 mm, but its crotch seams stay 14 cm open on the body (58 -> 106 mm at
the cap: the slide was what let them close); s020 (its held waistband first lifted +17 cm) gap
1.48 -> 0.93 mm, 13 -> 17 crossings, length 2.6 -> 4.5 %, capped in the drape; s018 87 -> 118 mm
(its bodice still slides: travel -367 -> -310 mm); s037 (held by the ring fit) untouched. Held both ways
(first tried): s006 the same, s020 capped while sewing at 37 mm, the skirt 36,672 -> 43,904 steps;
at 0.1 m both ways s006 -96 mm, 80 crossings, s013 109 mm. Below only, the nine other garments
measured sew bit-identically (s004, s012, s026, s033, gc_dress_pencil, the bundled T-shirt, dress,
skirt and trousers: their centre never 2 cm down while sewing). No pass gained or lost; s013 worse: so not the default.

Tried, not kept: the top ring (s006's waistband, engine.ringfit's ring) held alone, its centre
pinned at 2 cm (an outside hold, as GarmentCode attaches waistbands to the body, for the seams to
pull the pants up to it): the garment's centre stayed (+1.7 cm at 0.8 s), but the light band pinned
against the pants' pull backed off (s006: 2 back-offs, capped sewing at 20 mm; s013: 1, 104 mm); its
velocity alone (no shift) only slowed the slide (-4.3 cm at 0.8 s against -46).
"""

from __future__ import annotations

import numpy as np

# a piece whose particles' median clearance from the body is at most this at the start is placed on
# the body (its height there is the design's) and is held; farther pieces come to it freely. Measured:
# the bundled five's pieces 4-8 cm, GarmentCode's waistbands 5-10 cm and skirt fronts/backs 11-17 cm,
# its flared panels and godets 16-89 cm
HOLD_CLEARANCE = 0.12
# m: a held group's centre that travels farther than this while sewing is named in the warnings. Measured
# (sewing only, largest departure): the bundled five 0.5-7.6 cm, GarmentCode's passing designs 0-9.6 cm,
# the finished ones 3.6-16.4 cm but s014 22 and s005 29; s016's skirt 56 cm down (waistband at the
# knees), s037's shorts 61 cm down (sewn round the ankles)
SEW_TRAVEL_WARN = 0.2


def held_pieces(piece_id: np.ndarray, live: np.ndarray, clearance: np.ndarray, n: int,
                limit: float = HOLD_CLEARANCE) -> np.ndarray:
    """(n,) bool: the pieces whose live particles' median clearance (signed distance to the body,
    (N,)) is at most `limit`."""
    pid = piece_id.reshape(-1)
    out = np.zeros(n, bool)
    for k in range(n):
        c = clearance[live & (pid == k)]
        out[k] = len(c) > 0 and float(np.median(c)) <= limit
    return out


class HeightHold:
    """The sewing stage's height band per held piece (module docstring), for the free live particles."""

    def __init__(self, piece_id: np.ndarray, mass: np.ndarray, free: np.ndarray, x0: np.ndarray, band: float,
                 held: np.ndarray, grouped: bool = False, pin: bool = False, below_only: bool = False):
        pid = piece_id.reshape(-1)
        live = free & (mass.reshape(-1) > 0) & (pid >= 0)
        self.sel = np.nonzero(live & held[np.clip(pid, 0, len(held) - 1)])[0]
        # grouped: the held pieces share one centre (they may move towards each other freely)
        self.pid = np.zeros(len(self.sel), np.int64) if grouped else pid[self.sel]
        self.n = 1 if grouped else len(held)
        self.m = mass.reshape(-1)[self.sel]
        self.M = np.bincount(self.pid, weights=self.m, minlength=self.n)
        self.band = float(band)
        self.pin = pin  # also move a piece past the band back to its edge (sew_centre_band: one group, a rigid shift)
        self.below_only = below_only  # only a piece below the band is held (sew_centre_band: the body lifts tops)
        self.y0 = self.centres(x0[:, 1])

    def centres(self, a: np.ndarray) -> np.ndarray:
        """(pieces,) mass-weighted mean of a (N,) per-particle value over each piece (0 for none)."""
        s = np.bincount(self.pid, weights=self.m * a[self.sel], minlength=self.n)
        return np.divide(s, self.M, out=np.zeros(self.n), where=self.M > 0)

    def apply(self, x: np.ndarray, v: np.ndarray) -> int:
        """Pieces whose centre is past the band: their mean vertical velocity away from it removed
        (v in place; x is only read unless pin: then each such piece is moved back to the band's
        edge, uniformly). Returns how many pieces were past it."""
        if len(self.sel) == 0:
            return 0
        d = self.centres(x[:, 1]) - self.y0
        out = ((-d if self.below_only else np.abs(d)) > self.band) & (self.M > 0)
        if not out.any():
            return 0
        side = np.sign(d)
        vc = self.centres(v[:, 1])
        dv = np.where(out & (vc * side > 0.0), -vc, 0.0)
        v[self.sel, 1] += dv[self.pid]
        if self.pin:
            x[self.sel, 1] -= np.where(out, d - side * self.band, 0.0)[self.pid]
        return int(out.sum())


class SewTravel:
    """How far the pieces placed on the body (held_pieces) travel up or down it while sewing: the
    largest vertical departure of their common mass-weighted centre from where it starts (signed, m).

    Why: sewing has no gravity, so nothing but the seams' pulls and the body moves the garment; a
    group placed on the body that travels tens of cm was dragged away from where the design puts it
    (GarmentCode's s016: its waistband to the knees; s037: its shorts to the ankles, where the drape
    then finds an equilibrium the pass criteria cannot tell from the right one). Measuring only."""

    def __init__(self, piece_id: np.ndarray, mass: np.ndarray, free: np.ndarray, x0: np.ndarray, held: np.ndarray,
                 names: list[str]):
        self.group = HeightHold(piece_id, mass, free, x0, 0.0, held, grouped=True)
        self.names = [names[k] for k in np.nonzero(held)[0]]
        self.travel = 0.0

    def update(self, x: np.ndarray) -> None:
        """After a sewing chunk: x (N, 3) positions."""
        if len(self.group.sel) == 0:
            return
        d = float(self.group.centres(x[:, 1])[0] - self.group.y0[0])
        if abs(d) > abs(self.travel):
            self.travel = d

    def warnings(self, limit: float = SEW_TRAVEL_WARN) -> list[str]:
        """One sentence if the group travelled farther than `limit`, else none."""
        if abs(self.travel) <= limit:
            return []
        head = (f"while sewing, the pieces placed on the body ({', '.join(self.names)}) travelled "
                f"{abs(self.travel) * 100:.0f} cm {'down' if self.travel < 0 else 'up'} it: ")
        if self.travel < 0:
            return [head + "far pieces or a tight band dragged the garment away from where the pattern places "
                           "it, so the drape starts from (and may settle in) a wrong place"]
        return [head + "the seams lifted it (onto the waist or the shoulders, where it hangs, if the pattern "
                       "was placed low): check that it ends where the pattern means it to"]
