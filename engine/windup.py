"""Anti-windup of the welded pairs' multipliers in the drape: a pair whose gap does not answer its
multiplier stops raising it.

Why: a pair's multiplier is integral feedback (kernels.seam_forces): it grows by rate x k x gap per
second and, where the pair can close, the gap falls at that rate (about e^-8t draping). Where it
cannot (the last pair of a side seam at the corner where it meets a waistband: its two points are
extrapolated past the last particle row, tie weights 1.05 / 0.41 / -0.26 / ..., and their ties are
shared with the waistband seams' last pairs, which pull them elsewhere), the gap stays put while
the multiplier winds up towards its cap (4x the seam's strain-cap force), the pairs of the junction
pulling against each other harder every window. GarmentCode's s021: such a corner pair 4.5 -> 10.3 N
over 1 s of drape, its gap 0.87-1.0 mm throughout; the garment around the junction cannot come to
rest while the forces on it keep changing.

The watch (conditional integration, the textbook anti-windup): every drape window, a welded pair
above the drape's learning band whose gap has not fallen by `response` (10 %) over `span` while its
multiplier changed stops learning: its multiplier is frozen where it is (a negative cap,
kernels._learn_pair), a constant force from then on. Freezing the size alone is not enough: at
gc_dress_pencil's waist the multipliers of pairs held 0.6-0.9 mm open turned at 7-14 N/s while
their size stayed ~2 N, chasing the gap's direction. A frozen pair whose gap later grows past
max(WINDUP_REOPEN x its gap when frozen, `reopen`) carries a new load, not a conflict: it learns
again. The end state is a static equilibrium of the forces then acting; only the frozen
multipliers are no longer the ones that would close their gaps, so a gap may stay above weld_tol.

Measured (README, "Integration, staging, stability"): with span 0.2 s the T-shirt and the skirt run
bit-identical (nothing freezes); span 0.1 s froze T-shirt pairs still closing under a growing load
(gap 0.50 -> 0.63-1.77 mm, by the reopening factor). GarmentCode's s020 jumpsuit, whose waistband
pairs (mid-seam, 1.0-1.2 mm open, each learning at 14-20 N/s) kept setting off bursts: equilibrium
at 2.44 s, but 1.89 mm open; gc_dress_pencil: 3.61 s instead of 4.29 s, 0.90 mm instead of 0.51;
s021: still moving at 4.09 s (base: equilibrium at 4.28 s), 1.44 mm instead of 0.70. Not the
default (SimOptions.pair_windup_time None).
"""

from __future__ import annotations

import numpy as np

WINDUP_SPAN = 0.2  # s: a pair's gap must answer its changing multiplier within this
WINDUP_RESPONSE = 0.1  # ... by falling at least this fraction
WINDUP_REOPEN = 1.1  # a frozen pair learns again once its gap exceeds this x its gap when frozen


class WindupWatch:
    """Per welded pair: the gap and |lam| at the start of its current watch span; frozen pairs."""

    def __init__(self, lam_cap: np.ndarray, band: float, reopen: float, span: float = WINDUP_SPAN,
                 response: float = WINDUP_RESPONSE):
        self.lam_cap = lam_cap  # the Integrator's (P,) multiplier caps, lowered in place
        self.full = lam_cap.copy()
        self.band, self.reopen, self.span, self.response = band, reopen, span, response
        n = len(lam_cap)
        self.g0 = np.full(n, np.inf)
        self.l0 = np.zeros((n, 3))
        self.t0 = np.zeros(n)
        self.frozen = np.zeros(n, bool)
        self.g_frozen = np.zeros(n)

    def update(self, t: float, gap: np.ndarray, lam: np.ndarray, welded: np.ndarray) -> int:
        """After a drape window at time t: gap (P,) m, lam (P, 3) multipliers N, welded (P,).
        Returns how many pairs are frozen now."""
        back = self.frozen & (gap > np.maximum(WINDUP_REOPEN * self.g_frozen, self.reopen))
        if back.any():  # a new load, not a conflict: the full cap again
            self.lam_cap[back] = self.full[back]
            self.frozen[back] = False
        active = (welded != 0) & (gap > self.band) & ~self.frozen
        restart = ~active | (gap <= (1.0 - self.response) * self.g0)
        due = ~restart & (t - self.t0 >= self.span * (1 - 1e-9))
        wound = due & (np.abs(lam - self.l0).max(1) > 0.0)
        if wound.any():
            self.lam_cap[wound] = -self.full[wound]
            self.frozen[wound] = True
            self.g_frozen[wound] = gap[wound]
        restart |= due
        self.g0[restart] = gap[restart]
        self.l0[restart] = lam[restart]
        self.t0[restart] = t
        return int(self.frozen.sum())
