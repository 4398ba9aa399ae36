"""Explorer configuration: a frozen, validated record of every method parameter."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from .errors import ExplorerConfigError

AdhererKind = Literal["binary", "constant"]

#: Look-ahead K of the racebound commands: requests an exploration keeps in flight.
DEFAULT_LOOKAHEAD = 8
SamplerKind = Literal["uniform", "sobol", "halton"]


@dataclass(frozen=True)
class ExplorerConfig:
    """Parameters of one exploration; defaults are the paper's.

    All distances are in normalised [0, 1]^N units, angles in radians.
    """

    dims: int = 3
    """N, the number of dimensions of the search space (>= 2)."""
    jump_distance: float = 0.07
    """d: adherence step length and surface-search tolerance."""
    margin_factor: float = 0.8
    """A path is skipped when its target lies within margin_factor * d of a boundary point."""
    adherer: AdhererKind = "binary"
    binary_initial_angle: float = math.pi / 2
    binary_samples: int = 3
    """Samples per binary-search adherence path, the first one included: the Rust crate's
    ``n_iter`` (3, as the authors' recorded runs confirm: 3.0-3.3 boundary-exploration
    samples per boundary point). racebound's first releases took 1 + 3 (``4``)."""
    constant_delta_angle: float = math.pi / 36
    constant_max_rotation: float = math.pi
    boundary_points: int = 250
    """Target number of boundary halfspaces (the root included)."""
    max_global_samples: int = 500
    global_sampler: SamplerKind = "uniform"
    global_batch: int = 1
    """Global-search requests handed out at once (>1 lets a driver classify in parallel;
    surplus answers of the last batch are counted in the record as unused, not kept)."""
    global_initial_points: tuple[tuple[float, ...], ...] = ()
    """Points sampled first in global search (e.g. a known target), then random ones."""
    surface_max_samples: int = 100
    refine_surface: bool = True
    parallel_paths: int = 1
    """Adherence paths in flight at once (1 = the paper's serial mesh exploration)."""
    max_samples: int | None = None
    """Optional cap on the samples that count (the record's): the exploration ends DONE
    (``sample_budget``) when it is reached. Requests made obsolete give their place back,
    asked or not, so the record is a function of the config (this cap included) and the
    classes, whatever the timing, resumed or not."""
    volume_samples: int = 1000
    volume_neighbours: int = 1
    """k: a point is predicted target when behind all its k nearest halfspaces."""
    seed: int = 42

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, reason: str) -> None:
            if not ok:
                raise ExplorerConfigError(name, getattr(self, name), reason)

        def is_int(name: str) -> bool:
            v = getattr(self, name)
            return isinstance(v, int) and not isinstance(v, bool)

        def is_num(name: str) -> bool:
            v = getattr(self, name)
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        for name in ("dims", "binary_samples", "boundary_points", "max_global_samples",
                     "global_batch", "surface_max_samples", "parallel_paths",
                     "volume_samples", "volume_neighbours", "seed"):
            need(is_int(name), name, "must be an integer")
        for name in ("jump_distance", "margin_factor", "binary_initial_angle",
                     "constant_delta_angle", "constant_max_rotation"):
            need(is_num(name), name, "must be a finite number")
        need(self.dims >= 2, "dims", "the method needs at least 2 dimensions")
        need(0 < self.jump_distance < 1, "jump_distance", "must be in (0, 1)")
        need(0 < self.margin_factor <= 1, "margin_factor", "must be in (0, 1]")
        need(self.adherer in ("binary", "constant"), "adherer", "must be 'binary' or 'constant'")
        need(0 < self.binary_initial_angle <= math.pi, "binary_initial_angle",
             "must be in (0, pi]")
        need(self.binary_samples >= 2, "binary_samples",
             "must be >= 2 (a first sample and at least one rotation)")
        need(0 < self.constant_delta_angle <= math.pi, "constant_delta_angle",
             "must be in (0, pi]")
        need(self.constant_max_rotation >= self.constant_delta_angle, "constant_max_rotation",
             "must be >= constant_delta_angle")
        need(self.boundary_points >= 1, "boundary_points", "must be >= 1")
        need(self.max_global_samples >= 1, "max_global_samples", "must be >= 1")
        need(self.global_sampler in ("uniform", "sobol", "halton"), "global_sampler",
             "must be 'uniform', 'sobol' or 'halton'")
        need(self.global_batch >= 1, "global_batch", "must be >= 1")
        need(self.surface_max_samples >= 0, "surface_max_samples", "must be >= 0")
        need(isinstance(self.refine_surface, bool), "refine_surface", "must be a bool")
        need(self.parallel_paths >= 1, "parallel_paths", "must be >= 1")
        need(self.max_samples is None or (isinstance(self.max_samples, int)
                                          and self.max_samples >= 1),
             "max_samples", "must be None or an integer >= 1")
        need(self.volume_samples >= 1, "volume_samples", "must be >= 1")
        need(self.volume_neighbours >= 1, "volume_neighbours", "must be >= 1")
        need(self.seed >= 0, "seed", "must be >= 0")
        try:
            points = tuple(tuple(float(c) for c in p) for p in self.global_initial_points)
        except (TypeError, ValueError):
            raise ExplorerConfigError("global_initial_points", self.global_initial_points,
                                      "must be a sequence of points") from None
        for p in points:
            need(len(p) == self.dims and all(0.0 <= c <= 1.0 for c in p),
                 "global_initial_points", f"every point must have {self.dims} coordinates "
                 "in [0, 1]")
        object.__setattr__(self, "global_initial_points", points)

    @classmethod
    def with_lookahead(cls, k: int, **params: Any) -> ExplorerConfig:
        """The method's parameters with look-ahead ``k``: up to ``k`` global-search samples
        and ``k`` adherence paths (each of a different boundary point) in flight at once.

        ``k`` is part of the method's configuration, not of the machine: the explorer
        applies answers in request order, so the record is a function of the seed and
        ``k`` whatever the number of workers or servers. ``k = 1`` is the paper's
        sequential exploration, sample for sample."""
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ExplorerConfigError("lookahead", k, "must be an integer >= 1")
        return cls(parallel_paths=k, global_batch=k, **params)

    @property
    def lookahead(self) -> int:
        """The look-ahead K (the larger of the path and global-search parallelism)."""
        return max(self.parallel_paths, self.global_batch)

    @property
    def margin(self) -> float:
        """Skip distance: margin_factor * jump_distance."""
        return self.margin_factor * self.jump_distance

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["global_initial_points"] = [list(p) for p in self.global_initial_points]
        return data

    @classmethod
    def from_json(cls, data: Any) -> ExplorerConfig:
        """Build from `to_json()` output; unknown keys are an error (they would be
        silently ignored parameters)."""
        if not isinstance(data, dict):
            raise ExplorerConfigError("config", data, "must be a JSON object")
        known = {f.name for f in fields(cls)} | {"binary_iterations"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ExplorerConfigError("config", unknown, "unknown configuration keys")
        kwargs = dict(data)
        if "binary_iterations" in kwargs and "binary_samples" not in kwargs:
            # records written before the Rust count was adopted: rotations after the first
            # sample, so a resumed exploration keeps the count it started with
            iterations = kwargs.pop("binary_iterations")
            kwargs["binary_samples"] = iterations + 1 if isinstance(iterations, int) else iterations
        return cls(**kwargs)
