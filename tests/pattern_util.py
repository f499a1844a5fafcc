"""Small hand-made patterns shared by several test modules."""

from __future__ import annotations


def stub_pattern(stub_b_cm: float = 0.5) -> dict:
    """Two panels side by side (2 cm cells): a 10 cm seam and above it, on the same line, a stub
    0.5 cm long on a and stub_b_cm on b (GarmentCode's side-seam stub beside a dart)."""
    top = 10.0 + stub_b_cm
    a = {"name": "a", "outline": [[0, 0], [12, 0], [12, 10], [12, 10.5], [0, 10.5]]}
    b = {"name": "b", "outline": [[0, 0], [12, 0], [12, top], [0, top], [0, 10]],
         "placement": {"translation": [16.0, 0.0, 0.0]}}
    return {"units": "cm", "cell_size": 2.0, "fabric": "cotton", "pieces": [a, b],
            "seams": [{"name": "long", "a": {"piece": "a", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "b", "from": 0, "to": 4, "dir": "-"}},
                      {"name": "stub", "a": {"piece": "a", "from": 2, "to": 3, "dir": "+"},
                       "b": {"piece": "b", "from": 4, "to": 3, "dir": "-"}}]}


def tube_pattern(left: float, right: float) -> dict:
    """Two panels, x from `left` to `right` cm and y from -5 to 5, in front of (z = +8 cm) and behind
    (z = -8) the leg, sewn along both side edges into a tube around it."""
    outline = [[left, -5], [right, -5], [right, 5], [left, 5]]
    return {"units": "cm", "cell_size": 1.0,
            "pieces": [{"name": "front", "outline": outline, "placement": {"translation": [0, 0, 8]}},
                       {"name": "back", "outline": outline, "placement": {"translation": [0, 0, -8]}}],
            "seams": [{"name": "left", "a": {"piece": "front", "from": 3, "to": 0, "dir": "+"},
                       "b": {"piece": "back", "from": 3, "to": 0, "dir": "+"}},
                      {"name": "right", "a": {"piece": "front", "from": 1, "to": 2, "dir": "+"},
                       "b": {"piece": "back", "from": 1, "to": 2, "dir": "+"}}]}
