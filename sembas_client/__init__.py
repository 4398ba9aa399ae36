"""racebound's boundary explorer (the SEMBAS method) and its bridge to the Rust SEMBAS.

Knows only the wire protocols and an abstract classifier; the core does no I/O
(file writing lives in :mod:`sembas_client.io`, sockets in :mod:`sembas_client.bridge`).
"""

from .adherers import (
                       Adherer,
                       AdhererFactory,
                       BinarySearchAdherer,
                       BinarySearchAdhererFactory,
                       ConstantAdherer,
                       ConstantAdhererFactory,
)
from .config import ExplorerConfig
from .domain import Domain
from .driver import Classifier, classify_function, run
from .errors import (
                       BoundaryLost,
                       DriverError,
                       DuplicateTellError,
                       ExplorationError,
                       ExplorerConfigError,
                       FormatError,
                       InvalidClassError,
                       OutOfDomain,
                       RequestError,
                       SembasError,
                       StateError,
                       UnknownRequestError,
)
from .explorer import DoneReason, Explorer, ExplorerStatus
from .formats import (
                       SampleLogBlock,
                       SembasResult,
                       parse_sample_log,
                       parse_sembas_result,
                       to_sample_log,
                       to_sembas_result,
)
from .record import ExplorationRecord
from .structs import (
                       BoundaryPair,
                       ClassifiedSample,
                       FoundBoundary,
                       Halfspace,
                       OutOfMode,
                       Phase,
                       Request,
                       Searching,
                       Stage,
                       WithinMode,
)
from .volume import (
                       Envelope,
                       EnvelopeComparison,
                       compare_envelopes,
                       estimate_volume,
)

__all__ = [
                       "Adherer",
                       "AdhererFactory",
                       "BinarySearchAdherer",
                       "BinarySearchAdhererFactory",
                       "BoundaryLost",
                       "BoundaryPair",
                       "ClassifiedSample",
                       "Classifier",
                       "ConstantAdherer",
                       "ConstantAdhererFactory",
                       "Domain",
                       "DoneReason",
                       "DriverError",
                       "DuplicateTellError",
                       "Envelope",
                       "EnvelopeComparison",
                       "ExplorationError",
                       "ExplorationRecord",
                       "Explorer",
                       "ExplorerConfig",
                       "ExplorerConfigError",
                       "ExplorerStatus",
                       "FormatError",
                       "FoundBoundary",
                       "Halfspace",
                       "InvalidClassError",
                       "OutOfDomain",
                       "OutOfMode",
                       "Phase",
                       "Request",
                       "RequestError",
                       "SampleLogBlock",
                       "Searching",
                       "SembasError",
                       "SembasResult",
                       "Stage",
                       "StateError",
                       "UnknownRequestError",
                       "WithinMode",
                       "classify_function",
                       "compare_envelopes",
                       "estimate_volume",
                       "parse_sample_log",
                       "parse_sembas_result",
                       "run",
                       "to_sample_log",
                       "to_sembas_result",
]
