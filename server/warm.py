"""Importing this module runs one short race, so the numba kernels are compiled (or
loaded from the disk cache) in the importing process. The server names it as the
forkserver preload: every pool worker is then forked with the kernels already loaded."""

from .worker import WARM_UP, run_spec

run_spec(WARM_UP, timeout_s=None)
