"""The kernels this process's races run on: C or reference, per package.

Loading this module loads both packages' kernels (:mod:`racebound.planners.kernels` chooses, by
``RACEBOUND_KERNELS``), so the answer is what a race here would use. ``racebound
--version``, the server's ``describe`` reply and its ``server_listening`` log line
report it.
"""

from __future__ import annotations

from racebound.planners import kernels as _kernels
from racebound.planners.costs import KERNELS as PLANNERS_KERNELS
from racebound.planners.geometry import KERNELS as _GEOMETRY_KERNELS

from .track import KERNELS as SIM_KERNELS

assert PLANNERS_KERNELS is _GEOMETRY_KERNELS and SIM_KERNELS.package == "sim"


def in_use() -> dict[str, str]:
    """Package -> kernel set its races run on here: ``"c"`` or ``"reference"``."""
    return _kernels.in_use()


def summary() -> str:
    """One phrase: e.g. ``"C (planners, sim)"``."""
    return _kernels.summary()
