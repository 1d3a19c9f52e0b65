"""numba compilation, cached where it can be (shared by the vision kernels and the SITL's
law updates).

``njit(cache=True)`` keeps the machine code in ``__pycache__`` beside the source, or in the
user's cache directory (``NUMBA_CACHE_DIR`` overrides both; the systemd unit points it at
the service's ``CacheDirectory``); where neither is writable (a read-only install run by a
user without a home) numba refuses to decorate at import time. :func:`compiled` then
compiles without the cache, every process start (seconds, not an error), and says so once
in the log.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from numba import njit

__all__ = ["compiled"]

log = logging.getLogger(__name__)


def compiled(fn: Callable[..., Any] | None = None, *, nogil: bool = False) -> Any:
    """``numba.njit(cache=True, nogil=nogil)(fn)``, or the same without the cache (and a
    warning) when no cache location is writable. The result keeps ``py_func``, the
    interpreted function. Usable as ``@compiled`` or ``@compiled(nogil=True)`` (a kernel
    that other threads run beside Python code)."""
    if fn is None:
        return lambda f: compiled(f, nogil=nogil)
    try:
        return njit(cache=True, nogil=nogil)(fn)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        log.warning("numba cannot cache %s (%s); compiling it at every start", fn.__name__, exc)
        return njit(nogil=nogil)(fn)
