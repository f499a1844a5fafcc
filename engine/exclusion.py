"""The exclusion look-up shared by self-contact (engine.selfcontact) and the outline band's contact
(engine.bandcontact): whether two particles never collide, from the sorted per-particle lists
(ex_ptr, ex_nbr) that SelfContact builds. Its own module because selfcontact imports bandcontact."""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True, inline="always")
def excluded(p, q, ex_ptr, ex_nbr):
    """Whether particles p, q never collide: q is in p's sorted exclusion list (a branch-free
    bisection: its trip count depends on the list's length only, the halving is a select; the
    scan's look-ups, ~2 per non-box particle, mispredicted a branch per halving)."""
    base = ex_ptr[p]
    n = ex_ptr[p + 1] - base
    if n == 0:
        return False
    while n > 1:  # invariant: q, if listed, is in [base, base + n)
        half = n >> 1
        base = base + half if ex_nbr[base + half] <= q else base
        n -= half
    return ex_nbr[base] == q
