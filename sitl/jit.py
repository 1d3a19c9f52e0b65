"""The one compiled helper the SITL's law kernels share (:func:`clip_abs`); they are
compiled by :func:`vision.jit.compiled` (cached where it can be)."""

from __future__ import annotations

from vision.jit import compiled

__all__ = ["clip_abs"]


@compiled
def clip_abs(x: float, limit: float) -> float:
    """``x`` clipped to ``[-limit, limit]`` (``limit >= 0``)."""
    return limit if x > limit else (-limit if x < -limit else x)
