"""Checked array access for the reference kernels: ``planners/_arrays.h`` in Python.

A reference kernel takes its arrays as the C does (through the buffer protocol:
C-contiguous, of the right format, rank and lengths, outputs writable) and raises the
same error, with the same message, for a wrong one. It reads its inputs as Python lists
(element access to lists is what makes Python loops tolerable) and writes its outputs
with :func:`fill`. Python's ``max``/``min`` and float ``%`` are the C's ``py_max``,
``py_min`` and ``py_mod``; every other operation is one IEEE double operation, as in
the C (compiled without fused multiply-adds).
"""

from __future__ import annotations

from typing import Any

import numpy as np

_KIND_NAMES = {"d": "float64", "q": "int64", "?": "bool"}


def _format_is(view: memoryview, kind: str) -> bool:
    fmt = view.format or "B"
    if fmt[:1] in ("@", "=", "<"):  # native order on the little-endian machines we build
        fmt = fmt[1:]
    if len(fmt) != 1:
        return False
    if kind == "d":
        return fmt == "d" and view.itemsize == 8
    if kind == "q":
        return fmt in ("q", "l") and view.itemsize == 8
    return fmt == "?" and view.itemsize == 1


def take(obj: Any, name: str, kind: str, ndim: int, shape: list[int],
         writable: bool = False) -> np.ndarray:
    """`obj` as an array of `ndim` dimensions of `kind` (``'d'``, ``'q'``, ``'?'``);
    a negative entry of `shape` accepts any length and is replaced by the one found.
    Raises TypeError / ValueError with the C's messages."""
    try:
        view = memoryview(obj)
        if not view.c_contiguous or (writable and view.readonly):
            raise BufferError
    except (TypeError, ValueError, BufferError):
        raise TypeError(f"{name}: expected a C-contiguous{', writable' if writable else ''} "
                        f"{_KIND_NAMES[kind]} array") from None
    if not _format_is(view, kind) or view.ndim != ndim:
        raise TypeError(f"{name}: expected a {ndim}-d {_KIND_NAMES[kind]} array, got "
                        f"{view.ndim}-d of format '{view.format or 'B'}'")
    found = view.shape or ()
    for i in range(ndim):
        if shape[i] < 0:
            shape[i] = found[i]
        elif found[i] != shape[i]:
            raise ValueError(f"{name}: axis {i} has length {found[i]}, expected {shape[i]}")
    return np.asarray(view)


def fill(out: np.ndarray, values: list[Any]) -> None:
    """Write nested lists of Python numbers into an output array, element for element
    (a Python float is a double: nothing is rounded on the way)."""
    if out.size:
        out[...] = np.asarray(values, dtype=out.dtype).reshape(out.shape)
