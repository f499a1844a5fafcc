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
