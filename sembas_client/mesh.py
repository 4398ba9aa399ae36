"""Mesh exploration: a FIFO queue of paths over the growing boundary."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


from .adherers import Adherer, AdhererFactory
from .geometry import cardinal_directions
from .nn_index import PointIndex
from .structs import FloatArray, Halfspace


@dataclass(frozen=True, eq=False)
class Path:
    """Adhere from boundary halfspace `halfspace_id` along unit `direction`."""

    halfspace_id: int
    direction: FloatArray


class MeshExplorer:
    """Owns the boundary (halfspaces in discovery order), the nearest-neighbour
    index over their points and the path queue. For every new halfspace the 2(N-1)
    cardinal directions are enqueued; a popped path is skipped when b + d*v lies
    within `margin` of an existing boundary point."""

    def __init__(self, dims: int, jump_distance: float, margin: float,
                 factory: AdhererFactory) -> None:
        self._d = jump_distance
        self._margin = margin
        self._factory = factory
        self.boundary: list[Halfspace] = []
        self._index = PointIndex(dims)
        self._queue: deque[Path] = deque()
        self.skipped = 0

    @property
    def queue_length(self) -> int:
        return len(self._queue)

    def add(self, hs: Halfspace) -> int:
        """Add a boundary halfspace and enqueue its paths; returns its id."""
        hs_id = len(self.boundary)
        self.boundary.append(hs)
        self._index.add(hs.b)
        for v in cardinal_directions(hs.n):
            self._queue.append(Path(hs_id, v))
        return hs_id

    def next_adherer(self) -> tuple[Path, Adherer] | None:
        """Pop paths until one is not covered yet; None when the queue is empty."""
        while self._queue:
            path = self._queue.popleft()
            pivot = self.boundary[path.halfspace_id]
            target = pivot.b + self._d * path.direction
            if self._index.any_within(target, self._margin):
                self.skipped += 1
                continue
            return path, self._factory.adhere_from(pivot, self._d * path.direction)
        return None
