"""First light: where to look when the neutral positions give no light.

Photonics-alignment controllers find first light with a spiral or an expanding square around the last known
position, stopping at the first reading above a threshold, then hand over to a fine search (PEERS.md). Here the
square expands over all mirror axes at once: the points of a grid of ``spacing_steps`` around a centre, shell by shell
(the points at grid distance 1 in the L∞ norm, then 2, …) out to ``radius_steps``, each shell walked point to nearest
point so that the mirrors travel little. Points outside the safety window are left out, so the search never asks the
guard for a move it would refuse.

On a Gaussian coupling a reading above a small threshold (1 %) lies within about 3 σ of the optimum in every
direction; a grid of spacing s has a point within s·√k/2 of anywhere (k axes), so a spacing of up to about 3 σ for
four axes cannot step over the light.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

#: Shells of up to this many points are walked nearest point first; a larger one (six axes) in the grid's order,
#: since the greedy walk costs the square of its points.
NEAREST_NEIGHBOUR_MAX = 2000


@dataclass(frozen=True)
class SearchGrid:
    """The expanding square of a first-light search.

    :param centre_steps: where the search starts (counters, steps); it is not itself a point of the search.
    :param spacing_steps: distance between neighbouring points on each axis (steps).
    :param radius_steps: how far the search goes from the centre on each axis (steps).
    :param window_min_steps: the guard's window, lowest counter per axis.
    :param window_max_steps: the guard's window, highest counter per axis.
    """

    centre_steps: NDArray[np.int64]
    spacing_steps: int
    radius_steps: int
    window_min_steps: NDArray[np.int64]
    window_max_steps: NDArray[np.int64]

    @property
    def shells(self) -> int:
        """The number of shells of the square (radius over spacing, rounded down)."""
        return self.radius_steps // self.spacing_steps if self.spacing_steps > 0 else 0

    def shell(self, index: int) -> NDArray[np.int64]:
        """The points of shell ``index`` (1 … ``shells``) inside the window, one row each, in the order visited."""
        built = self._built
        if index not in built:
            built[index] = self._build_shell(index)
        return built[index]

    @cached_property
    def _built(self) -> dict[int, NDArray[np.int64]]:
        # Each shell is built when the search reaches it: six axes have 14 896 points at distance 2 and 102 024 at
        # distance 3, and the search usually stops in the first.
        return {}

    def _build_shell(self, index: int) -> NDArray[np.int64]:
        k = self.centre_steps.size
        ranges = [np.arange(-index, index + 1)] * k
        units = np.stack(np.meshgrid(*ranges, indexing="ij"), axis=-1).reshape(-1, k)
        units = units[np.abs(units).max(axis=1) == index]
        points = self.centre_steps + units * self.spacing_steps
        inside = np.all((points >= self.window_min_steps) & (points <= self.window_max_steps), axis=1)
        if inside.sum() > NEAREST_NEIGHBOUR_MAX:
            return points[inside]  # in the grid's own order: each point one spacing from the last, mostly
        return _nearest_neighbour_order(points[inside], self.centre_steps)

    def points(self) -> Iterator[NDArray[np.int64]]:
        """Every point of the search, shell by shell."""
        for index in range(1, self.shells + 1):
            yield from self.shell(index)

    def size(self) -> int:
        """How many points the whole search visits (counted, not built: a box of grid points inside the window)."""

        def box(index: int) -> int:
            # The grid points within ``index`` spacings of the centre on every axis, inside the window.
            lo = np.maximum(-index, -((self.centre_steps - self.window_min_steps) // self.spacing_steps))
            hi = np.minimum(index, (self.window_max_steps - self.centre_steps) // self.spacing_steps)
            return int(np.prod(np.maximum(hi - lo + 1, 0)))

        return box(self.shells) - box(0)

    def describe(self) -> str:
        """The searched region in words, for an error message."""
        return (
            f"{self.size()} points of a grid of {self.spacing_steps} steps out to ±{self.radius_steps} steps per axis "
            f"around the counters {self.centre_steps.tolist()}"
        )


def _nearest_neighbour_order(points: NDArray[np.int64], start: NDArray[np.int64]) -> NDArray[np.int64]:
    """``points`` reordered as a greedy walk, each next point the nearest (L∞) to the last one, from ``start``."""
    if len(points) == 0:
        return points
    left = np.ones(len(points), dtype=bool)
    order = []
    here = start
    for _ in range(len(points)):
        distance = np.where(left, np.abs(points - here).max(axis=1), np.iinfo(np.int64).max)
        nearest = int(distance.argmin())
        order.append(nearest)
        left[nearest] = False
        here = points[nearest]
    return points[order]


@dataclass(frozen=True)
class SearchPlan:
    """The first-light search at its longest, before anything moves."""

    low_steps: NDArray[np.int64]  # the lowest counter each axis reaches
    high_steps: NDArray[np.int64]  # and the highest
    moves: int  # the moves, each cut to the guard's largest reset step
    seconds: float  # at the controllers' stored velocities, with 0.05 s a move


def plan_search(
    grid: SearchGrid, start_steps: NDArray[np.int64], velocities_steps_per_s: NDArray[np.float64], max_step: int
) -> SearchPlan:
    """The plan of ``grid``'s search from ``start_steps``: its ranges, its moves and its time."""
    points = np.array([start_steps, grid.centre_steps, *grid.points()], dtype=np.int64)
    hops = np.abs(np.diff(points, axis=0))
    velocities = np.maximum(np.asarray(velocities_steps_per_s, dtype=np.float64), 1.0)
    moves = int(sum(max(1, -(-int(h.max()) // max_step)) for h in hops if h.any()))
    seconds = float((hops / velocities).max(axis=1).sum()) + 0.05 * moves
    return SearchPlan(points.min(axis=0), points.max(axis=0), moves, seconds)
