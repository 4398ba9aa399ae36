# The compiled kernels of sim/_kernels.c: every array is C-contiguous float64 (laps
# int64, out bool); outputs are allocated by the caller and filled in place.
from numpy.typing import NDArray

def rollout(state: NDArray, accel: NDArray, delta: NDArray, v_max: float, steps: int,
            dt: float, l_r: float, l_f: float, points: NDArray, headings: NDArray,
            final: NDArray, /) -> None: ...
def total_angles(points: NDArray, start_angle: float, start_laps: int, lap_from: float,
                 lap_to: float, every_step: bool, totals: NDArray, laps: NDArray, /) -> None: ...
def angle_span(points: NDArray, start_angle: float, start_laps: int, out: NDArray, /
               ) -> None: ...
def footprints_touch(xa: float, ya: float, ha: float, xb: float, yb: float, hb: float,
                     length: float, width: float, /) -> bool: ...
def rectangles_intersect(center_a: NDArray, heading_a: NDArray, center_b: NDArray,
                         heading_b: NDArray, length: float, width: float, out: NDArray,
                         /) -> None: ...
def execute(path_a: NDArray, head_a: NDArray, path_d: NDArray, head_d: NDArray,
            angle_a: float, laps_a: int, angle_d: float, laps_d: int, ahead_before: bool,
            touching_before: bool, lap_from: float, lap_to: float, r_in: float, r_out: float,
            length: float, width: float, /
            ) -> tuple[bool, bool, float, bool, int, bool, bool, int, bool, bool,
                       float, int, float, float, int, float, float, int]: ...
def race_round(state_a: NDArray, state_d: NDArray, accel: NDArray, delta: NDArray,
               v_max_a: float, v_max_d: float, dt: float, l_r: float, l_f: float,
               angle_a: float, laps_a: int, angle_d: float, laps_d: int,
               angles_from_states: bool, lap_from: float, lap_to: float, point_decimals: int,
               round_points: bool, angle_span_progress: bool, structure: str, c1: float,
               c2: float, c3: float, c4: float, squared: bool, cutoff: float, chunk: int,
               rounding: NDArray, points: NDArray, headings: NDArray, final: NDArray,
               costs: NDArray, /) -> tuple[float, float, str | None]: ...
