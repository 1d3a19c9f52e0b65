"""The docking reference path from pre-contact to contact (thesis 2.9, eq 37-42).

Pure numpy, no simulator state: shared by the companion's guidance and the SITL benchmarks.

The desired receptacle-to-window vector ``P_BR_des(t)`` (PRF, metres) is the cubic of eq 37
with zero relative velocity at both ends (eq 38-39), which reduces to eq 40:

.. math::

    {}^P BR_{des}(t) = {}^P BR(0) \\left[ 2 (t/t_f)^3 - 3 (t/t_f)^2 + 1 \\right],
    \\quad 0 \\le t \\le t_f,

a straight line (eq 41) with peak speed and acceleration (eq 42)
``V_max = -3 BR(0) / (2 t_f)`` and ``|Acc_max| = 6 |BR(0)| / t_f^2``. Before ``t = 0`` the
path holds ``BR(0)``; after ``t_f`` it holds zero (contact).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from vision.geometry import FloatArray

__all__ = ["ReferencePathError", "docking_path", "docking_path_extrema"]


class ReferencePathError(ValueError):
    """Bad reference-path input; the message carries the value."""


def _check(BR0: ArrayLike, t_f: float) -> FloatArray:
    b = np.asarray(BR0, dtype=np.float64).reshape(-1)
    if b.shape != (3,) or not np.all(np.isfinite(b)):
        raise ReferencePathError(f"BR0 must be 3 finite components in metres; got {BR0!r}")
    if not (np.isfinite(t_f) and t_f > 0.0):
        raise ReferencePathError(f"t_f must be a positive finite duration in s; got {t_f!r}")
    return b


def docking_path(
    t: ArrayLike, BR0: ArrayLike, t_f: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Desired ``P_BR`` and its first two time derivatives at times ``t`` (eq 40).

    Parameters
    ----------
    t : array_like, shape (K,) or scalar, s
        Time since the docking phase started.
    BR0 : array_like, shape (3,), metres, PRF
        ``P_BR(0)``: window centre minus receptacle at pre-contact.
    t_f : float, s
        Docking duration.

    Returns
    -------
    BR_des : ndarray, shape (K, 3), metres, PRF
    BR_dot : ndarray, shape (K, 3), m/s
        Time derivative of ``BR_des`` (the negative of the receptacle's velocity relative
        to the window).
    BR_ddot : ndarray, shape (K, 3), m/s^2
    """
    b = _check(BR0, t_f)
    if isinstance(t, float | int) and not isinstance(t, bool):
        return _docking_path_at(float(t), b, t_f)
    tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if not np.all(np.isfinite(tt)):
        raise ReferencePathError(f"t must be finite; got {tt.tolist()}")
    s = np.clip(tt / t_f, 0.0, 1.0)[:, None]
    inside = ((tt > 0.0) & (tt < t_f))[:, None]
    shape = 2.0 * s**3 - 3.0 * s**2 + 1.0
    d_shape = np.where(inside, (6.0 * s**2 - 6.0 * s) / t_f, 0.0)
    dd_shape = np.where(inside, (12.0 * s - 6.0) / t_f**2, 0.0)
    return shape * b, d_shape * b, dd_shape * b


def _docking_path_at(
    t: float, b: FloatArray, t_f: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`docking_path` at one time, in plain floats (the guidance's call, twice a
    frame): the same values bit for bit (``s * s`` is numpy's square of an array;
    ``s**3`` and ``t_f**2`` are ``pow`` in both)."""
    if not math.isfinite(t):
        raise ReferencePathError(f"t must be finite; got {[t]}")
    s = min(max(t / t_f, 0.0), 1.0)
    inside = 0.0 < t < t_f
    shape = 2.0 * s**3 - 3.0 * (s * s) + 1.0
    d_shape = (6.0 * (s * s) - 6.0 * s) / t_f if inside else 0.0
    dd_shape = (12.0 * s - 6.0) / t_f**2 if inside else 0.0
    return (shape * b)[None], (d_shape * b)[None], (dd_shape * b)[None]


def docking_path_extrema(BR0: ArrayLike, t_f: float) -> tuple[FloatArray, FloatArray]:
    """Peak rate and peak acceleration magnitude of the path per axis (eq 42).

    Returns
    -------
    v_max : ndarray, shape (3,), m/s
        ``-3 BR0 / (2 t_f)``, the value of ``BR_dot`` at ``t_f / 2``.
    acc_max : ndarray, shape (3,), m/s^2
        ``6 |BR0| / t_f^2``, reached at both ends.
    """
    b = _check(BR0, t_f)
    return -1.5 * b / t_f, 6.0 * np.abs(b) / t_f**2
