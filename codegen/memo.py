"""Kept: the last few results of an expensive build, by a key the caller derives from what the
result depends on (a spec's fields, a robot's numbers: codegen.spec.Spec.digest,
codegen.robot.Robot.digest), so that one process (generate-c and its stability check, regen,
the bench) builds each once."""
from __future__ import annotations

from typing import Callable


class Kept:
    def __init__(self, size: int):
        self.size, self.values = size, {}

    def get(self, key, make: Callable):
        """The value kept for key, else make()'s, kept (the oldest dropped beyond size)."""
        if key not in self.values:
            if len(self.values) >= self.size:
                self.values.pop(next(iter(self.values)))
            self.values[key] = make()
        return self.values[key]
