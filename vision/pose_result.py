"""The result type shared by the pose estimators (thesis 2.6)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from vision.geometry import FloatArray, make_transform

__all__ = ["InsufficientPointsError", "PoseResult"]


class InsufficientPointsError(ValueError):
    """Too few usable correspondences and no previous estimate to fall back on."""


def _nan_covariance() -> FloatArray:
    return np.full((6, 6), np.nan)


class _Covariance:
    """The ``covariance`` field of :class:`PoseResult`: an array, or computed on first read.

    An estimator may pass a zero-argument callable instead of the (6, 6) array; it runs
    (once) when ``covariance`` is first read, so the estimates a caller discards (outlier
    drops, rematch passes) never pay for their Jacobian. ``None`` (the default) reads as
    NaN (no covariance). A data descriptor, so the frozen dataclass' ``__init__`` stores
    through it.
    """

    @overload
    def __get__(self, obj: None, objtype: type | None = None) -> None: ...
    @overload
    def __get__(self, obj: PoseResult, objtype: type | None = None) -> FloatArray: ...
    def __get__(self, obj: PoseResult | None, objtype: type | None = None) -> FloatArray | None:
        if obj is None:
            return None  # the dataclass field's default
        d = obj.__dict__
        value = d["_covariance"]
        if callable(value):
            value = d["_covariance"] = value()
        result: FloatArray = value
        return result

    def __set__(self, obj: object, value: FloatArray | Callable[[], FloatArray] | None) -> None:
        obj.__dict__["_covariance"] = _nan_covariance if value is None else value


@dataclass(frozen=True)
class PoseResult:
    """Camera-to-tanker pose ``C_T_T`` estimated from 2-D/3-D correspondences.

    Attributes
    ----------
    R_c_t : ndarray, shape (3, 3)
        Rotation taking TRF coordinates to CRF coordinates.
    t_c : ndarray, shape (3,), metres, CRF
        Position of the tanker origin (CG) in the camera frame.
    iterations : int
        Iterations the estimator ran (0 when it did not run).
    residual : float, pixels
        RMS reprojection error over the points used.
    covariance : ndarray, shape (6, 6)
        Covariance of ``[x, y, z, psi, theta, phi]`` of ``C_T_T`` (thesis eq 11 order:
        m^2, rad^2), from the Gauss-Newton normal matrix at the solution scaled by the
        residual variance; NaN when unknown. The constructor also takes a zero-argument
        callable returning it (computed on first read, then kept) or None (NaN).
    updated : bool
        False when the estimator could not run (fewer than its minimum points) and returned
        the previous estimate unchanged, as the thesis does (2.10.4).
    converged : bool
        True when the iteration met its tolerance before the iteration limit.
    n_points : int
        Number of correspondences used.
    """

    R_c_t: FloatArray
    t_c: FloatArray
    iterations: int
    residual: float
    covariance: _Covariance = _Covariance()
    updated: bool = True
    converged: bool = True
    n_points: int = 0

    @property
    def C_T_T(self) -> FloatArray:
        """The homogeneous transform ``C_T_T`` (4, 4)."""
        return make_transform(self.R_c_t, self.t_c)

    def __getstate__(self) -> dict[str, Any]:
        """Pickling and copying: the covariance computed (a callable may not pickle)."""
        self.covariance  # noqa: B018 (computes and keeps it)
        return dict(self.__dict__)

    def stale(self) -> PoseResult:
        """This estimate returned again, flagged as not updated (no new iterations)."""
        return PoseResult(
            self.R_c_t, self.t_c, 0, self.residual, self.covariance, False, self.converged, 0
        )
