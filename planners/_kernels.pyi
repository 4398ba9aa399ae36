# The compiled kernels of planners/_kernels.c: every array is C-contiguous float64;
# outputs are allocated by the caller and filled in place.
from numpy.typing import NDArray

def min_pair_distances(own: NDArray, opp: NDArray, cutoff: float, chunk: int, out: NDArray,
                       /) -> None: ...
def radial(own: NDArray, own_progress: NDArray, opp_progress: NDArray, dist: NDArray,
           r_center: float, s_b: float, s_c: float, squared: bool, out: NDArray, /) -> None: ...
def linear(own: NDArray, own_progress: NDArray, opp_progress: NDArray, dist: NDArray,
           r_inner: float, r_outer: float, tau: float, q: float, out: NDArray, /) -> None: ...
