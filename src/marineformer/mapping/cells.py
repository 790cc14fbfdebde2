"""Thinning samples to one per grid cell, as both maps keep their samples."""

from __future__ import annotations

import math

__all__ = ["CellSet"]


class CellSet:
    """The cells of side ``cell`` (m) that hold a sample, at most ``cap`` of them; ``dropped``
    counts the samples refused because the set was full."""

    def __init__(self, cell: float, cap: int) -> None:
        self.cell = float(cell)
        self.cap = int(cap)
        self.reset()

    def reset(self) -> None:
        self._keys: set[tuple[int, int]] = set()
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._keys)

    def claim(self, x: float, y: float) -> bool:
        """Whether a sample at (x, y) is new: its cell had none and the set has room (then it is taken)."""
        key = (int(math.floor(x / self.cell)), int(math.floor(y / self.cell)))
        if key in self._keys:
            return False
        if len(self._keys) >= self.cap:
            self.dropped += 1
            return False
        self._keys.add(key)
        return True
