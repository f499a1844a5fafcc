"""Seam lines: the seams that continue one another between the same two pieces, in order.

Why: a pattern's seam joins one edge to one edge, so one seam of the garment is often several:
GarmentCode splits a side seam where a dart leaves it, and a waist seam at every dart. The piece
of a side seam above a side dart can be 0.75 mm on one panel and 1.46 mm on the other (s017): a
1.46 mm edge cannot gather to 0.75 mm inside one 1 cm cell, and its own length error (38-48 %,
0.4 mm) says nothing about the garment. The finished seam a tailor measures is the line: the
seam length error is taken over lines (engine.metrics).

Two seams continue one another where they join the same two pieces and an end of one meets an
end of the other in the sewn garment: the ends' bonding particles coincide in their piece's plane
(the two edges share a vertex) or are sewn together (a seam's end pair, a dart's mouth), directly
or through such links. Only where exactly two seam ends of that piece pair meet at a point is the
line continued there; a seam within one piece (a dart) is a line of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COINCIDE_M = 1e-5  # designed positions this close on one piece are one point (a shared vertex)


@dataclass(frozen=True)
class SeamLine:
    seams: tuple[tuple[int, bool], ...]  # (seam index, traversed from its last pair to its first)
    closed: bool  # the line's last end meets its first (a loop)


def _ends(model) -> np.ndarray:
    """(S, 4) point indices: side a's first and last bonding particle, side b's first and last."""
    pts = model.pts
    out = np.zeros((len(model.seam_names), 4), np.int64)
    for s in range(len(model.seam_names)):
        sel = np.nonzero(pts.pair_seam == s)[0]
        o = sel[np.argsort(pts.order[pts.pair_a[sel]], kind="stable")]
        out[s] = pts.pair_a[o[0]], pts.pair_a[o[-1]], pts.pair_b[o[0]], pts.pair_b[o[-1]]
    return out


def _garment_points(model, ends: np.ndarray) -> dict[int, int]:
    """Each end point's garment point (a root id): union of the sewn end pairs and the end points
    that coincide on their piece."""
    pts = model.pts
    parent = {int(p): int(p) for p in ends.reshape(-1)}

    def root(p: int) -> int:
        while parent[p] != p:
            parent[p] = parent[parent[p]]
            p = parent[p]
        return p

    def join(p: int, q: int) -> None:
        parent[root(p)] = root(q)

    for a0, a1, b0, b1 in ends:
        join(int(a0), int(b0))
        join(int(a1), int(b1))
    idx = np.array(sorted(parent))
    for piece in np.unique(pts.piece[idx]):
        on = idx[pts.piece[idx] == piece]
        d = np.linalg.norm(pts.uv[on][:, None] - pts.uv[on][None], axis=2)
        for i, j in zip(*np.nonzero(np.triu(d < COINCIDE_M, 1))):
            join(int(on[i]), int(on[j]))
    return {p: root(p) for p in parent}


def seam_lines(model) -> list[SeamLine]:
    """Every seam in exactly one line (module docstring), lines in the order of their first seam."""
    S = len(model.seam_names)
    if S == 0:
        return []
    ends = _ends(model)
    g = _garment_points(model, ends)
    meet: dict[tuple, list[tuple[int, int]]] = {}
    for s, (a, b) in enumerate(model.seam_pieces):
        if a == b:
            continue
        key = (min(a, b), max(a, b))
        for e, p in ((0, ends[s, 0]), (1, ends[s, 1])):
            meet.setdefault((key, g[int(p)]), []).append((s, e))
    link: dict[tuple[int, int], tuple[int, int]] = {}
    for inc in meet.values():
        if len(inc) == 2 and inc[0][0] != inc[1][0]:
            link[inc[0]], link[inc[1]] = inc[1], inc[0]
    return _walk(S, link)


def _walk(S: int, link: dict[tuple[int, int], tuple[int, int]]) -> list[SeamLine]:
    """The lines of the link graph (each seam end linked to at most one other seam end)."""
    seen = np.zeros(S, bool)
    lines = []
    for s0 in range(S):
        if seen[s0]:
            continue
        # back up to a free end (or once round a loop): enter the line there
        s, e = s0, 0
        while (s, e) in link:
            s, e = link[(s, e)]
            e = 1 - e
            if s == s0:
                break
        closed = (s, e) in link
        out = []
        while not seen[s]:
            seen[s] = True
            out.append((s, e == 1))
            if (s, 1 - e) not in link:
                break
            s, e = link[(s, 1 - e)]
        lines.append(SeamLine(seams=tuple(out), closed=closed))
    return lines
