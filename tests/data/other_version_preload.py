"""A Dask worker preload for tests: this worker claims another racebound version (as an
older install would), before racebound's own preload reads it."""

from racebound import sim

sim.__version__ = "0.0.0-other"
