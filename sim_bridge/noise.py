"""Seeded random streams: one independent stream per effect, drawn in blocks for speed."""

from __future__ import annotations

import numpy as np
from mypy_extensions import mypyc_attr


@mypyc_attr(serializable=True)
class NormalStream:
    """Standard normal numbers from a seeded PCG64 stream, handed out one float at a time.

    Drawing 4096 at once with numpy and popping Python floats costs ~0.05 µs a number,
    against ~1 µs for a numpy call per number. The sequence depends only on the seed.
    """

    __slots__ = ("_rng", "_block", "_values")

    def __init__(self, seed_sequence: np.random.SeedSequence, block: int = 4096) -> None:
        self._rng = np.random.Generator(np.random.PCG64(seed_sequence))
        self._block = block
        self._values: list[float] = []

    def next(self) -> float:
        if not self._values:
            self._values = self._rng.standard_normal(self._block).tolist()
            self._values.reverse()
        return self._values.pop()

    def uniform(self) -> float:
        """A uniform number in [0, 1), from the same stream (for rare events)."""
        return float(self._rng.random())


def streams(seed: int, names: tuple[str, ...]) -> dict[str, NormalStream]:
    """Independent named streams from one seed; adding a name later leaves earlier ones as they were."""
    return {name: NormalStream(np.random.SeedSequence([seed, index]))
            for index, name in enumerate(names)}
