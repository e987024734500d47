"""Numbers tabulated over the fold angle, interpolated linearly: the one table the model's
fold-dependent quantities use (the controller's inertia J(α), the mixer's allocation A(α)⁻¹ and
A(α), the flight core's CoG height, the simulated airframe's mass properties).

The model's quantities (eqs. 2–5 and the allocation) cost a matrix build or an inversion each; on
the 400 Hz loop they are read from a table computed once per vehicle model, on an even grid over
[fold_min, fold_max] (1° steps unless said), and the last angle's row is kept, since most ticks
the arms do not move. Between nodes the error is second order in the step (the README's figures
are for 1°: below 4e-5 of J, 1e-5 of A⁻¹). Outside the range the end rows hold.

Hot path: plain floats and tuples, no numpy.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from mypy_extensions import mypyc_attr


def grid_nodes(fold_min_rad: float, fold_max_rad: float, step_deg: float = 1.0) -> int:
    """How many nodes an even grid of at most `step_deg` over the fold range has (at least 2)."""
    span = fold_max_rad - fold_min_rad
    return max(2, int(math.ceil(math.degrees(span) / step_deg - 1e-9)) + 1)


def grid_rad(fold_min_rad: float, fold_max_rad: float, nodes: int) -> tuple[float, ...]:
    """The fold angles of the grid's nodes."""
    return tuple(float(a) for a in np.linspace(fold_min_rad, fold_max_rad, nodes))


@mypyc_attr(serializable=True)
class FoldTable:
    """Rows of numbers on an even fold grid; `table(fold_rad)` is the row at `fold_rad`,
    interpolated between the two nodes around it (a node's own row, exactly, on a node)."""

    __slots__ = ("fold_min_rad", "fold_max_rad", "rows", "_inv_step", "_last", "_delta", "_fold", "_row")

    def __init__(self, fold_min_rad: float, fold_max_rad: float, rows: Sequence[Sequence[float]]) -> None:
        if len(rows) < 2 or not fold_max_rad > fold_min_rad:
            raise ValueError("a fold table needs two rows or more over a fold range that is not empty")
        self.fold_min_rad, self.fold_max_rad = fold_min_rad, fold_max_rad
        self.rows: tuple[tuple[float, ...], ...] = tuple(tuple(float(x) for x in r) for r in rows)
        self._last = len(self.rows) - 1
        self._inv_step = self._last / (fold_max_rad - fold_min_rad)
        # each entry's change from one node to the next
        self._delta = tuple(tuple(b - a for a, b in zip(lo, hi)) for lo, hi in zip(self.rows, self.rows[1:]))
        self._fold = math.nan
        self._row: Sequence[float] = self.rows[0]

    def locate(self, fold_rad: float) -> tuple[int, float]:
        """The node below `fold_rad` and the fraction of the way to the next (clamped to the range)."""
        x = (fold_rad - self.fold_min_rad) * self._inv_step
        last = self._last
        x = 0.0 if x < 0.0 else (float(last) if x > last else x)
        i = min(int(x), last - 1)
        return i, x - i

    def __call__(self, fold_rad: float) -> Sequence[float]:
        if fold_rad != self._fold:
            i, w = self.locate(fold_rad)
            self._row = [a + w * d for a, d in zip(self.rows[i], self._delta[i])] if w else self.rows[i]
            self._fold = fold_rad
        return self._row

    def at(self, fold_rad: float) -> list[float]:
        """The row at `fold_rad`, always a new list (no cache: for a table shared between threads)."""
        i, w = self.locate(fold_rad)
        return [a + w * d for a, d in zip(self.rows[i], self._delta[i])]

    def first(self, fold_rad: float) -> float:
        """The row's first number at `fold_rad` (a table of one quantity), without building the row."""
        i, w = self.locate(fold_rad)
        return self.rows[i][0] + w * self._delta[i][0]
