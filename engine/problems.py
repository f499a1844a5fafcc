"""What is wrong with an input: a Problem (level, where, message) and the PatternError that carries them.

Its own module so that the pattern reader and its converters (engine.garmentcode) share it without
importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Problem:
    level: Literal["error", "warning"]
    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.level}: {self.where}: {self.message}"


class PatternError(ValueError):
    """Raised with every problem of a pattern that cannot be built."""

    def __init__(self, problems: list[Problem]):
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))
