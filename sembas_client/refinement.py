"""Surface refinement: improve the root's surface vector from its neighbours."""

from __future__ import annotations

from .adherers import Adherer, AdhererFactory
from .geometry import cardinal_directions, normalize
from .structs import Halfspace


class SurfaceRefinement:
    """Adheres from the root toward each of its 2(N-1) cardinal directions and
    replaces the root's surface vector by the normalised mean of the neighbours'
    (kept unchanged when every neighbour was lost). The neighbours themselves are
    discarded; the caller runs the adherers and reports each outcome."""

    def __init__(self, root: Halfspace, jump_distance: float, factory: AdhererFactory) -> None:
        self.root = root
        self._directions = [jump_distance * v for v in cardinal_directions(root.n)]
        self._factory = factory
        self._next = 0
        self._found: dict[int, Halfspace] = {}
        self._finished = 0

    def next_adherer(self) -> tuple[int, Adherer] | None:
        """The next (index, adherer) to run, or None when all were started."""
        if self._next >= len(self._directions):
            return None
        i = self._next
        self._next += 1
        return i, self._factory.adhere_from(self.root, self._directions[i])

    def record(self, index: int, found: Halfspace | None) -> None:
        """Report the outcome of path `index` (None: lost or out of domain)."""
        if found is not None:
            self._found[index] = found
        self._finished += 1

    @property
    def done(self) -> bool:
        return self._finished == len(self._directions)

    def refined(self) -> Halfspace:
        if not self._found:
            return self.root
        # the mean added in index order, then divided: as numpy's mean over axis 0
        # computes it, written out so that its order is fixed here
        normals = [self._found[i].n for i in sorted(self._found)]
        total = normals[0].copy()
        for n in normals[1:]:
            total = total + n
        mean = total / float(len(normals))
        try:
            return Halfspace(self.root.b, normalize(mean))
        except ValueError:
            return self.root
