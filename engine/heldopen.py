"""Seams the body holds open: named at the end of a run (SimResult.held_open, the metrics' warnings).

Why: a seam whose pairs pull at their strain cap (the seam pull never strains the fabric by more
than seam_strain_cap) while pressed on the body, still centimetres open, cannot close in this
engine however long it runs: the fabric between its two sides does not reach round the body
there. GarmentCode's sampled designs have such cuffs: s007's (16.6 cm round, 18.3 cm at the 10 %
cap) is sewn to a short sleeve that ends on the upper arm, 28-30 cm round at the 4 mm skin offset;
s000's (21.8 cm, 24.0 cm at the cap) is placed with its top at the elbow, 27.7 cm round. Their
sewing ends "not closing" and the drape runs to the cap with 6-9 cm open. The same reading fits a
seam sewn round the wrong side of a limb (its sides pulled into the body from either side), so
the sentence names both. Only open pairs count (not welded) wider than HELD_OPEN_GAP: a pair a few
millimetres open is settling, not held. A pair routed round the body (engine.route) keeps, while
draping, the pull cap it had when sewing ended, which may be below its strain cap (a tube of 2 x 16 cm
round a 37.7 cm cylinder: sewing ends "not closing" after 1 s with its routed pulls at 17 % of the
strain cap); the sentence then gives that share instead of blaming the pattern.
"""

from __future__ import annotations

import numpy as np

HELD_OPEN_GAP = 0.01  # m: an open pair pressed on the body wider than this is held open


def held_open_seams(gap: np.ndarray, pull: np.ndarray, on_body: np.ndarray, open_: np.ndarray, pair_seam: np.ndarray,
                    n_seams: int, min_gap: float = HELD_OPEN_GAP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per seam (n_seams,): how many of its pairs are held open (open_ (P,) bool not welded, gap (P,)
    m wider than min_gap, on_body (P,) bool a side's ties in contact with the body), their widest
    gap (m) and their largest pull (P,: the pull cap as a fraction of the strain cap), 0 where none."""
    held = (gap > min_gap) & on_body & open_
    count = np.bincount(pair_seam[held], minlength=n_seams)
    widest, most = np.zeros(n_seams), np.zeros(n_seams)
    np.maximum.at(widest, pair_seam[held], gap[held])
    np.maximum.at(most, pair_seam[held], pull[held])
    return count, widest, most


def held_open_warnings(names: list[str], count: np.ndarray, widest: np.ndarray, pull: np.ndarray,
                       strain_cap: float) -> list[str]:
    """One sentence per seam with held-open pairs (held_open_seams): at their strain cap the fabric
    does not reach round the body; below it, their pull stopped growing (a pair routed round the body
    keeps the cap it had when sewing ended, engine.integrator.Integrator.pulls_growing)."""
    out = []
    for n, c, w, f in zip(names, count, widest, pull):
        if c == 0:
            continue
        head = f"seam '{n}' is held open by the body: {int(c)} pair{'s' if c > 1 else ''} up to {1e3 * w:.0f} mm apart"
        if f >= 1.0 - 1e-9:
            out.append(f"{head} pull at their strain cap ({100 * strain_cap:.0f} %) pressed on it, so the fabric "
                       f"does not reach round the body there (a pattern too tight for this body, or a seam sewn "
                       f"round the wrong side of a limb)")
        else:
            out.append(f"{head} pressed on it pull at {100 * f:.0f} % of their strain cap at most: their pull "
                       f"stopped growing when sewing ended")
    return out


def run_warnings(model, integ, state) -> list[str]:
    """held_open_warnings at the end of a run (engine.simulate): the pairs' gaps at state, their
    caps as set for the last chunk (Integrator.cap against the strain cap, seams.cap_max) and the
    body contact of the last step (a pair is on the body where a tie of either side is)."""
    if integ.body is None or integ.seam_group is None or state.welded.all():
        return []
    pts, idx = model.pts, model.emb.idx
    gap = integ.pair_gaps(state)
    pull = integ.cap / np.maximum(integ.seams.cap_max, 1e-30)
    contact = integ.contact.astype(bool)

    def touching(e: np.ndarray) -> np.ndarray:
        return (contact[np.maximum(idx[e], 0)] & (idx[e] >= 0)).any(axis=1)

    on_body = touching(pts.pair_a) | touching(pts.pair_b)
    count, widest, most = held_open_seams(gap, pull, on_body, state.welded == 0, pts.pair_seam, len(model.seam_names))
    return held_open_warnings(list(model.seam_names), count, widest, most, float(integ.opt.seam_strain_cap))
