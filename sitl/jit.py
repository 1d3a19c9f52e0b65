"""numba compilation for the simulator's law updates, cached where it can be, and the one
compiled helper the law kernels share (:func:`clip_abs`).

``njit(cache=True)`` keeps the machine code in ``__pycache__`` beside the source, or in the
user's cache directory (``NUMBA_CACHE_DIR`` overrides both); where neither is writable
(a read-only install run by a user without a home) numba refuses to decorate at import
time. :func:`compiled` then compiles without the cache, every process start (seconds, not
an error), and says so once in the log.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from numba import njit

__all__ = ["clip_abs", "compiled"]

log = logging.getLogger(__name__)


def compiled(fn: Callable[..., Any]) -> Any:
    """``numba.njit(cache=True)(fn)``, or ``numba.njit(fn)`` with a warning when no cache
    location is writable. The result keeps ``py_func``, the interpreted function."""
    try:
        return njit(cache=True)(fn)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        log.warning("numba cannot cache %s (%s); compiling it at every start", fn.__name__, exc)
        return njit(fn)


@compiled
def clip_abs(x: float, limit: float) -> float:
    """``x`` clipped to ``[-limit, limit]`` (``limit >= 0``)."""
    return limit if x > limit else (-limit if x < -limit else x)
