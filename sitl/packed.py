"""A float64 buffer filled in place from Python floats: the input of a compiled law update.

``load(*values)`` packs the values straight into the buffer's memory (:mod:`struct`:
under half the cost of filling an array from a list, and no array per call), so the
120 Hz loop hands its floats to numba without building arrays.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from functools import partial

import numpy as np

from vision.geometry import FloatArray

__all__ = ["packed_buffer"]


def packed_buffer(n: int) -> tuple[FloatArray, Callable[..., None]]:
    """A zeroed float64 buffer of ``n`` entries and its ``load(*values)`` (exactly ``n``
    floats, else :class:`struct.error` and the buffer is unchanged)."""
    buf = np.zeros(n)
    return buf, partial(struct.Struct(f"={n}d").pack_into, buf.data, 0)
