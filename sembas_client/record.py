"""The exploration record: everything one exploration produced, as a typed value."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .config import ExplorerConfig
from .domain import Domain
from .errors import FormatError
from .structs import Halfspace, ClassifiedSample, Stage, as_point

if TYPE_CHECKING:
    from .explorer import Explorer

RECORD_FORMAT = "racebound.sembas_client.exploration"
RECORD_VERSION = 1


@dataclass(frozen=True, eq=False, repr=False)
class ExplorationRecord:
    """Config, domain, every sample with its stage, the boundary, the volume estimate
    and sample counts. Points are normalised; `domain` maps them to weights."""

    config: ExplorerConfig
    domain: Domain
    phase: str
    done_reason: str | None
    samples: tuple[ClassifiedSample, ...]
    boundary: tuple[Halfspace, ...]
    samples_per_boundary_point: tuple[int, ...]
    samples_per_stage: Mapping[str, int]
    volume: float
    paths: Mapping[str, int] = field(default_factory=dict)
    state: Mapping[str, Any] | None = None
    """The explorer state (for resume) when the exploration had not finished."""
    unused: int = 0
    """Answers that arrived for requests made obsolete in the meantime (the rest of a
    global-search batch, adherers in flight at the end: at most K - 1 each time with
    look-ahead K). They are not in ``samples``: which of them arrive before the
    exploration ends depends on timing, and the record must not; they influenced
    nothing (their races are in the server's log)."""

    @classmethod
    def from_explorer(cls, explorer: Explorer) -> ExplorationRecord:
        """The record of the samples that counted: a function of the configuration and
        the classes only, whatever order or timing the answers came in."""
        status = explorer.status()
        told = explorer.samples
        used = tuple(s for s in told if s.used)
        per_stage = {stage: 0 for stage in status.samples_per_stage}
        for s in used:
            per_stage[s.stage.value] = per_stage.get(s.stage.value, 0) + 1
        return cls(
            config=explorer.config, domain=explorer.domain, phase=status.phase.value,
            done_reason=status.done_reason.value if status.done_reason else None,
            samples=used, boundary=tuple(explorer.boundary),
            samples_per_boundary_point=tuple(explorer.samples_per_boundary_point),
            samples_per_stage=per_stage, volume=explorer.volume(),
            paths={"lost": status.paths_lost, "out_of_domain": status.paths_out_of_domain,
                   "skipped": status.paths_skipped},
            state=None if explorer.done else explorer.to_state(),
            unused=len(told) - len(used))

    @property
    def volume_estimated(self) -> bool:
        """Whether ``volume`` is the method's estimate: the exploration ended by its own
        rule. A cap (``max_samples``) or an interruption stops it with part of the
        boundary found, and a volume from a part of the boundary means nothing (a few
        halfspaces bound a region of any size): show it as not estimated."""
        return self.state is None and self.done_reason not in (None, "sample_budget")

    @property
    def sample_count(self) -> int:
        return len(self.samples)

    @property
    def failed(self) -> int:
        """Samples whose race could not be run (counted outside the target mode)."""
        return sum(s.failed for s in self.samples)

    def __repr__(self) -> str:
        # A summary: the full field-by-field repr formats every sample's numpy point
        # (tens of ms per thousand samples), and asyncio.run formats its main task's
        # result, i.e. the records of a finished exploration, twice when it ends.
        return (f"ExplorationRecord(phase={self.phase!r}, done_reason={self.done_reason!r}, "
                f"samples={self.sample_count}, boundary={len(self.boundary)}, "
                f"volume={self.volume!r})")

    def to_json(self) -> dict[str, Any]:
        return {
            "format": RECORD_FORMAT, "version": RECORD_VERSION,
            "config": self.config.to_json(), "domain": self.domain.to_json(),
            "phase": self.phase, "done_reason": self.done_reason, "volume": self.volume,
            "samples_per_stage": dict(self.samples_per_stage),
            "samples_per_boundary_point": list(self.samples_per_boundary_point),
            "paths": dict(self.paths),
            "boundary": [h.to_json() for h in self.boundary],
            "samples": [{"id": s.id, "point": [float(c) for c in s.point], "cls": s.cls,
                         "stage": s.stage.value, "used": s.used,
                         **({"failed": True} if s.failed else {})} for s in self.samples],
            "failed_samples": self.failed,
            "state": self.state, "unused_samples": self.unused,
        }

    @classmethod
    def from_json(cls, data: Any, source: str | None = None) -> ExplorationRecord:
        def fail(where: str, reason: str) -> FormatError:
            return FormatError(where, reason, source)

        if not isinstance(data, dict) or data.get("format") != RECORD_FORMAT:
            raise fail("top level", f"not an exploration record (format {RECORD_FORMAT!r})")
        if data.get("version") != RECORD_VERSION:
            raise fail("version", f"unsupported version {data.get('version')!r}")
        try:
            config = ExplorerConfig.from_json(data["config"])
            domain = Domain.from_json(data["domain"])
        except KeyError as exc:
            raise fail(str(exc), "missing") from None
        except ValueError as exc:
            raise fail("config/domain", str(exc)) from None
        try:
            boundary = tuple(Halfspace(h["b"], h["n"]) for h in data["boundary"])
            samples = tuple(ClassifiedSample(int(s["id"]), as_point(s["point"], config.dims),
                                   bool(s["cls"]), Stage(s["stage"]), bool(s.get("used", True)),
                                   bool(s.get("failed", False)))
                            for s in data["samples"])
            return cls(config, domain, str(data["phase"]), data.get("done_reason"), samples,
                       boundary, tuple(int(c) for c in data["samples_per_boundary_point"]),
                       {str(k): int(v) for k, v in data["samples_per_stage"].items()},
                       float(data["volume"]), dict(data.get("paths", {})), data.get("state"),
                       int(data.get("unused_samples", 0)))
        except KeyError as exc:
            raise fail(str(exc), "missing") from None
        except (TypeError, ValueError, AttributeError) as exc:
            raise fail("samples/boundary", str(exc)) from None
