"""The largest patterns the limits of engine/pattern.py accept, and how long they take to validate.

`python -m bench.worstcase` prints, for each worst case, its size and the time check_pattern
takes (one core); tests/test_server_limits.py checks that they are accepted (or refused only by
the particle cap) and prints the same figures. Each case pushes one limit to the edge:

* many-pieces: MAX_PIECES pieces sharing MAX_VERTICES vertices, MAX_SEAMS seams, longest names;
* big-pieces: pieces of MAX_VERTICES_PER_PIECE vertices (MAX_VERTICES in all);
* curvy: every edge a quadratic curve (half the vertex budget goes to control points), so the
  flattened outlines reach MAX_OUTLINE_POINTS;
* seams-on-two: MAX_SEAMS seams between two pieces (the seam checks compare seams per piece);
* strips: the most outline points to tie to the grids within the particle cap (thin pieces).
"""

from __future__ import annotations

import math
import time

from engine import pattern as P


def _circle(n: int, r: float, x0: float = 0.0) -> list[list[float]]:
    return [[x0 + r * math.cos(2 * math.pi * k / n), r * math.sin(2 * math.pi * k / n)] for k in range(n)]


def _name(base: str, k: int) -> str:
    tag = f"{base}{k}-"
    return (tag * (P.MAX_NAME_LENGTH // len(tag) + 1))[:P.MAX_NAME_LENGTH]


def _ring_seams(names: list[str], n_vertices: list[int], count: int) -> list[dict]:
    """count seams, each joining a one-edge stretch of piece k to one of piece k+1 (no overlaps)."""
    seams, used = [], [0] * len(names)
    for s in range(count):
        a, b = s % len(names), (s + 1) % len(names)
        ia, ib = used[a], used[b]
        used[a] += 2
        used[b] += 2
        if ia + 1 >= n_vertices[a] or ib + 1 >= n_vertices[b]:
            break
        seams.append({"name": _name("seam", s),
                      "a": {"piece": names[a], "from": ia, "to": ia + 1, "dir": "+"},
                      "b": {"piece": names[b], "from": ib + 1, "to": ib, "dir": "-"}})
    return seams


def many_pieces() -> dict:
    n = P.MAX_VERTICES // P.MAX_PIECES
    names = [_name("piece", k) for k in range(P.MAX_PIECES)]
    pieces = [{"name": nm, "outline": _circle(n, 10.0, 25.0 * k)} for k, nm in enumerate(names)]
    return {"name": _name("pattern", 0), "units": "cm", "cell_size": 5.0, "pieces": pieces,
            "seams": _ring_seams(names, [n] * len(names), P.MAX_SEAMS)}


def big_pieces() -> dict:
    k = P.MAX_VERTICES // P.MAX_VERTICES_PER_PIECE
    names = [f"big{i}" for i in range(k)]
    pieces = [{"name": nm, "outline": _circle(P.MAX_VERTICES_PER_PIECE, 40.0, 100.0 * i)} for i, nm in enumerate(names)]
    return {"name": "big-pieces", "units": "cm", "cell_size": 5.0, "pieces": pieces,
            "seams": _ring_seams(names, [P.MAX_VERTICES_PER_PIECE] * k, P.MAX_SEAMS)}


def curvy() -> dict:
    per_piece = P.MAX_VERTICES_PER_PIECE // 2  # vertex + control point per curved edge
    k = P.MAX_VERTICES // (2 * per_piece)
    pieces = []
    for i in range(k):
        ol = _circle(per_piece, 40.0, 100.0 * i)
        curves = []
        for e in range(per_piece):
            (ax, ay), (bx, by) = ol[e], ol[(e + 1) % per_piece]
            curves.append({"edge": e, "kind": "quadratic", "control": [[(ax + bx) / 2 * 1.0002, (ay + by) / 2 * 1.0002]]})
        pieces.append({"name": f"curvy{i}", "outline": ol, "curves": curves})
    return {"name": "curvy", "units": "cm", "cell_size": 5.0, "pieces": pieces, "seams": []}


def seams_on_two() -> dict:
    n = 2 * P.MAX_SEAMS + 2
    names = ["left", "right"]
    pieces = [{"name": nm, "outline": _circle(n, 40.0, 100.0 * i)} for i, nm in enumerate(names)]
    seams = []
    for s in range(P.MAX_SEAMS):
        seams.append({"name": f"s{s}", "a": {"piece": "left", "from": s, "to": s + 1, "dir": "+"},
                      "b": {"piece": "right", "from": n - 1 - s, "to": n - 2 - s, "dir": "-"}})
    return {"name": "seams-on-two", "units": "cm", "cell_size": 5.0, "pieces": pieces, "seams": seams}


def strips() -> dict:
    """The most outline points to tie: 4.9 m strips 3 cells wide, as many as the default particle
    cap and MAX_TIE_POINTS allow (points ~ outline / cell, particles ~ area / cell^2: thin pieces
    have the most points per particle); grid-aligned, so every point's ties are collinear and
    need a completed frame."""
    length, width, cell = 490.0, 3.0, 1.0  # cm
    per = (length * width) / cell ** 2 + 2 * (length + width) / cell
    points = 2 * (length + width) / cell  # hem points of one strip
    n = min(P.MAX_PIECES, int(P.DEFAULT_MAX_PARTICLES // per), int(P.MAX_TIE_POINTS // points))
    pieces = [{"name": f"strip{i}", "outline": [[0, 10 * i], [length, 10 * i], [length, 10 * i + width], [0, 10 * i + width]]}
              for i in range(n)]
    return {"name": "strips", "units": "cm", "cell_size": cell, "pieces": pieces, "seams": []}


CASES = {"many-pieces": many_pieces, "big-pieces": big_pieces, "curvy": curvy, "seams-on-two": seams_on_two,
         "strips": strips}


def measure(repeat: int = 1) -> list[dict]:
    """[{case, pieces, vertices, seams, points, seconds, cpu_seconds, errors}] (best of `repeat`)."""
    import json
    out = []
    for name, make in CASES.items():
        pat = make()
        best, cpu, geom, probs = math.inf, math.inf, None, []
        for _ in range(repeat):
            text = json.dumps(pat)
            t0, c0 = time.perf_counter(), time.process_time()
            geom, probs = P.check_pattern(text, max_particles=10**9)
            best = min(best, time.perf_counter() - t0)
            cpu = min(cpu, time.process_time() - c0)
        out.append({"case": name, "pieces": len(pat["pieces"]), "seams": len(pat["seams"]),
                    "vertices": sum(len(p["outline"]) for p in pat["pieces"]),
                    "points": sum(len(p.outline.points) for p in geom.pieces) if geom else None,
                    "bytes": len(json.dumps(pat)), "seconds": best, "cpu_seconds": cpu,
                    "errors": [str(p) for p in probs if p.level == "error"]})
    return out


def main() -> None:
    rows = measure(repeat=3)
    for r in rows:
        print(f"{r['case']:>13}: {r['pieces']:4d} pieces, {r['vertices']:6,} vertices, {r['seams']:4d} seams, "
              f"{r['points'] or 0:7,} outline points, {r['bytes'] / 1e6:5.2f} MB JSON: validated in "
              f"{r['seconds'] * 1e3:6.0f} ms ({r['cpu_seconds'] * 1e3:4.0f} ms CPU)"
              f"{'  ERRORS: ' + '; '.join(r['errors'][:3]) if r['errors'] else ''}")
    print(f"worst accepted upload validated in {max(r['seconds'] for r in rows):.2f} s "
          f"({max(r['cpu_seconds'] for r in rows):.2f} s CPU; check_pattern, one core)")


if __name__ == "__main__":
    main()
