"""Linear-quadratic regulator design and numerical linearization (thesis eq 31-35).

A thin front end over SciPy's Riccati solvers
(:func:`scipy.linalg.solve_continuous_are`, :func:`scipy.linalg.solve_discrete_are`):
inputs are checked by name, the cost is written out below, and nothing is guessed from the
number of arguments.

Continuous time (:func:`lqr`), for :math:`\\dot x = A x + B u`,

.. math::

    J = \\int_0^\\infty \\left( x^T Q x + u^T R u + 2 x^T N u \\right) dt,
    \\qquad u = -K x, \\quad K = R^{-1} (B^T S + N^T),

with :math:`S` the stabilizing solution of
:math:`A^T S + S A - (S B + N) R^{-1} (B^T S + N^T) + Q = 0`.

Discrete time (:func:`dlqr`), for :math:`x_{k+1} = A x_k + B u_k`,

.. math::

    J = \\sum_{k=0}^\\infty \\left( x_k^T Q x_k + u_k^T R u_k + 2 x_k^T N u_k \\right),
    \\qquad K = (R + B^T S B)^{-1} (B^T S A + N^T).

The thesis (eq 31-32) weights a performance output :math:`\\tilde Y = C \\tilde Z`; that is
``Q = C.T @ Q_y @ C`` here. :func:`augment_integral` appends the integral states of eq 28
(the integral of the receptacle position), and :func:`linearize` builds ``A`` and ``B`` by
central finite differences of any state-derivative function, e.g. the JSBSim aircraft
behind :class:`sitl.fdm.Aircraft`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from vision.geometry import FloatArray, rotation_z

if TYPE_CHECKING:
    from sitl.fdm import Aircraft, TrimResult

__all__ = [
    "LqrError",
    "LqrSolution",
    "augment_integral",
    "discretize",
    "dlqr",
    "linearize",
    "linearize_aircraft",
    "linearize_gust",
    "lqr",
]


class LqrError(ValueError):
    """Bad input to an LQR design or a linearization; the message names the argument."""


@dataclass(frozen=True)
class LqrSolution:
    """Result of an LQR design.

    Attributes
    ----------
    K : ndarray, shape (m, n)
        State-feedback gain, ``u = -K x``.
    S : ndarray, shape (n, n)
        Stabilizing solution of the algebraic Riccati equation (the cost-to-go ``x^T S x``).
    poles : ndarray, shape (n,), complex
        Closed-loop eigenvalues of ``A - B K`` (continuous: s-plane; discrete: z-plane).
    """

    K: FloatArray
    S: FloatArray
    poles: np.ndarray


def _check_matrix(
    M: ArrayLike,
    rows: int,
    cols: int,
    name: str,
    symmetric: bool = False,
) -> FloatArray:
    """``M`` as a finite float matrix of shape ``(rows, cols)``; raises :class:`LqrError`."""
    a = np.atleast_2d(np.asarray(M, dtype=np.float64))
    if a.shape != (rows, cols):
        raise LqrError(f"{name} must have shape ({rows}, {cols}); got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a)).tolist()
        raise LqrError(f"{name} must be finite; got non-finite entries at {bad}")
    if symmetric:
        asym = float(np.max(np.abs(a - a.T))) if a.size else 0.0
        scale = max(1.0, float(np.max(np.abs(a))))
        if asym > 1e-9 * scale:
            raise LqrError(f"{name} must be symmetric; max |{name} - {name}^T| = {asym:.3g}")
    return a


def _check_problem(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    a = np.atleast_2d(np.asarray(A, dtype=np.float64))
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise LqrError(f"A must be square; got shape {a.shape}")
    n = a.shape[0]
    a = _check_matrix(a, n, n, "A")
    b_raw = np.atleast_2d(np.asarray(B, dtype=np.float64))
    if b_raw.ndim != 2 or b_raw.shape[0] != n or b_raw.shape[1] == 0:
        raise LqrError(f"B must have shape ({n}, m) with m >= 1; got {np.shape(B)}")
    m = b_raw.shape[1]
    b = _check_matrix(b_raw, n, m, "B")
    q = _check_matrix(Q, n, n, "Q", symmetric=True)
    r = _check_matrix(R, m, m, "R", symmetric=True)
    q_min = float(np.min(np.linalg.eigvalsh(q)))
    if q_min < -1e-10 * max(1.0, float(np.max(np.abs(q)))):
        raise LqrError(f"Q must be positive semidefinite; min eigenvalue {q_min:.3g}")
    r_min = float(np.min(np.linalg.eigvalsh(r)))
    if r_min <= 0.0:
        raise LqrError(f"R must be positive definite; min eigenvalue {r_min:.3g}")
    nn = np.zeros((n, m)) if N is None else _check_matrix(N, n, m, "N")
    return a, b, q, r, nn


def lqr(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike | None = None
) -> LqrSolution:
    """Continuous-time LQR gain (thesis eq 32-34); see the module docstring for the cost.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    Q : array_like, shape (n, n), symmetric positive semidefinite
    R : array_like, shape (m, m), symmetric positive definite
    N : array_like, shape (n, m), optional
        State-input cross weight (zero if omitted).

    Raises
    ------
    LqrError
        On a shape, symmetry, definiteness or finiteness violation, or when no stabilizing
        solution exists (e.g. an unstabilizable mode).
    """
    a, b, q, r, nn = _check_problem(A, B, Q, R, N)
    try:
        S = scipy.linalg.solve_continuous_are(a, b, q, r, s=nn)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LqrError(f"no stabilizing Riccati solution: {exc}") from exc
    K = np.linalg.solve(r, b.T @ S + nn.T)
    return LqrSolution(K=K, S=S, poles=np.linalg.eigvals(a - b @ K))


def dlqr(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike | None = None
) -> LqrSolution:
    """Discrete-time LQR gain for ``x[k+1] = A x[k] + B u[k]``; arguments as in :func:`lqr`."""
    a, b, q, r, nn = _check_problem(A, B, Q, R, N)
    try:
        S = scipy.linalg.solve_discrete_are(a, b, q, r, s=nn)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LqrError(f"no stabilizing Riccati solution: {exc}") from exc
    K = np.linalg.solve(r + b.T @ S @ b, b.T @ S @ a + nn.T)
    return LqrSolution(K=K, S=S, poles=np.linalg.eigvals(a - b @ K))


def augment_integral(A: ArrayLike, B: ArrayLike, C: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Append the integral of the output ``y = C x`` to the state (thesis eq 28).

    Returns ``A_aug, B_aug`` for the state ``[x; integral of C x dt]``::

        A_aug = [[A, 0], [C, 0]],   B_aug = [[B], [0]]

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    C : array_like, shape (p, n)

    Returns
    -------
    A_aug : ndarray, shape (n + p, n + p)
    B_aug : ndarray, shape (n + p, m)
    """
    a = np.atleast_2d(np.asarray(A, dtype=np.float64))
    n = a.shape[0]
    a = _check_matrix(a, n, n, "A")
    b_in = np.atleast_2d(np.asarray(B, dtype=np.float64))
    b = _check_matrix(b_in, n, b_in.shape[1] if b_in.ndim == 2 else -1, "B")
    c_in = np.atleast_2d(np.asarray(C, dtype=np.float64))
    c = _check_matrix(c_in, c_in.shape[0], n, "C")
    p, m = c.shape[0], b.shape[1]
    A_aug = np.zeros((n + p, n + p))
    A_aug[:n, :n] = a
    A_aug[n:, :n] = c
    B_aug = np.zeros((n + p, m))
    B_aug[:n] = b
    return A_aug, B_aug


def discretize(A: ArrayLike, B: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order-hold discretization: ``Ad = expm(A dt)``, ``Bd = int_0^dt expm(A s) ds B``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    dt : float, s, > 0
    """
    if not (np.isfinite(dt) and dt > 0.0):
        raise LqrError(f"dt must be a positive finite time step in s; got {dt!r}")
    a = np.atleast_2d(np.asarray(A, dtype=np.float64))
    n = a.shape[0]
    a = _check_matrix(a, n, n, "A")
    b_in = np.atleast_2d(np.asarray(B, dtype=np.float64))
    b = _check_matrix(b_in, n, b_in.shape[1], "B")
    m = b.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = a * dt
    M[:n, n:] = b * dt
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def linearize(
    f: Callable[[FloatArray, FloatArray], ArrayLike],
    x0: ArrayLike,
    u0: ArrayLike,
    dx: ArrayLike,
    du: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Jacobians of ``xdot = f(x, u)`` about ``(x0, u0)`` by central finite differences.

    ``A[:, j] = (f(x0 + dx_j e_j, u0) - f(x0 - dx_j e_j, u0)) / (2 dx_j)`` and likewise for
    ``B`` with ``du``; the truncation error is O(dx^2).

    Parameters
    ----------
    f : callable ``f(x, u) -> xdot``
        State-derivative function; ``x`` shape (n,), ``u`` shape (m,), result shape (n,).
    x0 : array_like, shape (n,)
    u0 : array_like, shape (m,)
    dx : array_like, shape (n,), > 0
        Perturbation step per state, in that state's units.
    du : array_like, shape (m,), > 0
        Perturbation step per input.

    Returns
    -------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    """
    x = np.asarray(x0, dtype=np.float64).reshape(-1)
    u = np.asarray(u0, dtype=np.float64).reshape(-1)
    hx = np.broadcast_to(np.asarray(dx, dtype=np.float64), x.shape)
    hu = np.broadcast_to(np.asarray(du, dtype=np.float64), u.shape)
    for name, v in (("x0", x), ("u0", u)):
        if not np.all(np.isfinite(v)):
            raise LqrError(f"{name} must be finite; got {v.tolist()}")
    for name, h in (("dx", hx), ("du", hu)):
        if not np.all(np.isfinite(h) & (h > 0.0)):
            raise LqrError(f"{name} must be positive and finite; got {h.tolist()}")
    n, m = x.size, u.size

    def call(xx: FloatArray, uu: FloatArray) -> FloatArray:
        out = np.asarray(f(xx, uu), dtype=np.float64).reshape(-1)
        if out.shape != (n,):
            raise LqrError(f"f(x, u) must return shape ({n},); got {out.shape}")
        return out

    A = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = hx[j]
        A[:, j] = (call(x + e, u) - call(x - e, u)) / (2.0 * hx[j])
    B = np.empty((n, m))
    for j in range(m):
        e = np.zeros(m)
        e[j] = hu[j]
        B[:, j] = (call(x, u + e) - call(x, u - e)) / (2.0 * hu[j])
    return A, B


def linearize_aircraft(
    aircraft: Aircraft,
    trim: TrimResult,
    controls_of: Callable[[FloatArray], Mapping[str, float]],
    v0: ArrayLike,
    dv: ArrayLike,
    dx: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Linearize a JSBSim aircraft about a trim through :meth:`sitl.fdm.Aircraft.derivatives`.

    Central finite differences (:func:`linearize`) of the thesis eq 2 state derivative,
    with the inputs ``v`` mapped to the aircraft's named controls by ``controls_of`` (a
    mixer: virtual inputs such as "differential elevon" to per-surface commands). The
    position rows are turned from the ERF into the PRF of the trim heading psi0,
    ``x_P = R_z(psi0)^T x_E`` (eq 27), so the model does not depend on the heading.
    The aircraft is re-trimmed at ``trim``'s condition afterwards, ready to be stepped.

    Parameters
    ----------
    aircraft : sitl.fdm.Aircraft
    trim : sitl.fdm.TrimResult
        The trim point (state ``x0`` = ``trim.state.thesis_vector()``).
    controls_of : callable ``v -> {control name: normalized command}``
    v0 : array_like, shape (m,)
        Inputs at the trim.
    dv : array_like, shape (m,)
        Input perturbation steps.
    dx : array_like, shape (12,), optional
        State perturbation steps (default 0.1 m/s, 1e-4 rad and rad/s, 1 m).

    Returns
    -------
    A : ndarray, shape (12, 12)
        On ``[V, alpha, beta, p, q, r, psi, theta, phi, x_P, y_P, z_P]``.
    B : ndarray, shape (12, m)
    """
    x0 = trim.state.thesis_vector()
    hx = np.array([0.1] + [1e-4] * 8 + [1.0] * 3) if dx is None else np.asarray(dx, float)
    R_p_e = np.eye(12)
    R_p_e[9:, 9:] = rotation_z(float(x0[6])).T
    R_e_p = R_p_e.T

    def f(x: FloatArray, v: FloatArray) -> FloatArray:
        xe = R_e_p @ x
        return np.asarray(R_p_e @ aircraft.derivatives(xe, controls_of(v)), dtype=np.float64)

    try:
        A, B = linearize(f, R_p_e @ x0, v0, hx, dv)
    finally:
        aircraft.trim(trim.mach, trim.altitude_m, trim.heading_rad, trim.state.position_ned_m[:2])
    return A, B


def linearize_gust(
    aircraft: Aircraft,
    trim: TrimResult,
    controls: Mapping[str, float],
    dw_mps: float = 0.05,
) -> FloatArray:
    """Gust input matrix of the thesis eq 2 model about a trim, per body-axis wind.

    ``B_w[:, j] = d xdot / d w_j`` by central differences of
    :meth:`sitl.fdm.Aircraft.derivatives` with a steady wind ``+-dw_mps`` along body axis
    ``j`` (rotated into E with the trim attitude), the state (earth-relative, as in
    :func:`linearize_aircraft`) and the controls held: the aerodynamic forces and moments
    of an air mass moving at ``w`` (m/s, body axes x fwd, y right, z down) relative to
    the earth. The position rows are in the PRF of the trim heading (zero: a wind moves
    the air, not the aircraft, at the instant it appears). The aircraft is re-trimmed
    afterwards.

    Parameters
    ----------
    aircraft : sitl.fdm.Aircraft
    trim : sitl.fdm.TrimResult
    controls : mapping
        The trimmed normalized commands, by name.
    dw_mps : float, m/s
        Wind perturbation step (> 0).

    Returns
    -------
    B_w : ndarray, shape (12, 3)
        Rows ``[V, alpha, beta, p, q, r, psi, theta, phi, x_P, y_P, z_P]`` rates per m/s.
    """
    if not (np.isfinite(dw_mps) and dw_mps > 0.0):
        raise LqrError(f"dw_mps must be positive and finite; got {dw_mps!r}")
    x0 = trim.state.thesis_vector()
    R_e_b = trim.state.R_e_b()
    R_p_e = np.eye(12)
    R_p_e[9:, 9:] = rotation_z(float(x0[6])).T
    B_w = np.empty((12, 3))
    try:
        for j in range(3):
            w_e = R_e_b[:, j] * dw_mps
            up = aircraft.derivatives(x0, controls, w_e)
            dn = aircraft.derivatives(x0, controls, -w_e)
            B_w[:, j] = R_p_e @ (up - dn) / (2.0 * dw_mps)
    finally:
        aircraft.trim(trim.mach, trim.altitude_m, trim.heading_rad, trim.state.position_ned_m[:2])
    return B_w
