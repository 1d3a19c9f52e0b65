r"""Docking guidance: ``P_BR`` (eq 1), the reference path (eq 37-42) and an LQR law with
the structure of eq 36, turned into SET_POSITION_TARGET_LOCAL_NED setpoints.

Design model
------------
The UAV's autopilot tracks position, velocity and acceleration setpoints with its own
inner loops (``DESIGN.md``, MAVLink contract), so the outer loop designed here sees the
fuel receptacle R moving relative to the window centre B as a double integrator per axis
of the PRF (P, earth-fixed, x along the tanker's track):

.. math::

    {}^P\ddot{BR} = -a_R, \qquad
    e = {}^P BR - {}^P BR_{des}, \qquad
    z = \left[\textstyle\int e\,dt,\ e,\ \dot e\right]^T, \qquad
    \dot z = A z + B v,\quad v = \ddot e,

with ``A = kron([[0, 1, 0], [0, 0, 1], [0, 0, 0]], I_3)`` and ``B = kron([0, 0, 1]^T, I_3)``
(nine states, three inputs). ``a_R`` is the receptacle's acceleration relative to the
tanker, which flies straight and level (eq 29), so it is also the UAV's acceleration in E.
The LQR (eq 32-34) minimises

.. math::

    J = \int_0^\infty \left( z^T Q z + v^T R v \right) dt, \qquad
    Q = \mathrm{diag}(q_i I_3, q_p I_3, q_d I_3), \quad R = r I_3,

whose solution ``v = -K z`` with ``K = R^{-1} B^T S`` (``S`` from
:func:`scipy.linalg.solve_continuous_are`) splits as eq 36:
``v = -K_i \int e - K_p e - K_d \dot e``. The commanded receptacle acceleration adds the
reference path's own acceleration as feed-forward: ``a_R = -(\ddot{BR}_{des} + v)``
(with :func:`path_reference`'s ``hold_s``, the path's mean acceleration over the coming
setpoint period, which the zero-order hold then follows exactly). On this model, at 10 Hz,
``q = (0.1, 1, 1)`` and ``r = 1`` (the acceleration mode's tuning) give
``K = (0.32, 1.51, 2.00)`` per axis (closed-loop poles -0.33 and -0.83 +- 0.50j rad/s) and
track the eq 40 path from pre-contact to within 0.01 mm (``tests/test_guidance.py``); the
default ``r = 300`` gives ``K = (0.018, 0.154, 0.558)`` (poles -0.23, -0.16 +- 0.23j).

Setpoint
--------
Two modes (``[guidance] setpoint_mode``); both are built on the UAV position and velocity
as the autopilot itself knows them (its LOCAL_POSITION_NED, or the fused estimate when that
is not given), so that an absolute GPS bias between the companion's estimate and the
autopilot's never enters the command: only the relative vector ``P_BR`` does.

``"acceleration"``
    Position and velocity are the current ones and the acceleration is ``a_R`` rotated to
    E. The autopilot extrapolates ``p + v dt + a dt^2 / 2`` until the next setpoint, which
    is exactly the zero-order-hold double integrator above: the law as designed, for
    autopilots that follow acceleration commands.
``"target"`` (default)
    Position and velocity are where the centre of gravity would be if the receptacle were
    on the path, ``p + R_e_p (P_BR - P_BR_des)`` and ``v + R_e_p (P_BR_dot -
    P_BR_dot_des)``, and the acceleration is ``a_R``: for autopilots that close their own
    position loops (the SITL's eq 28-36 autopilot, ArduPilot or PX4 guided modes), whose
    loops then track the path while the companion's LQR adds a low-authority correction
    (hence the default ``lqr_r = 300``; ``lqr_r = 1`` suits the acceleration mode).

Yaw and yaw rate are ignored (``type_mask`` 3072).

Measured against the SITL (JSBSim ICE-101 under :mod:`sitl.autopilot_uav`, KC-135 under its
autopilot, true states in, 10 Hz, docking from 1.7 m off pre-contact, 30 s path, seed 0),
RMS of ``P_BR - P_BR_des`` (x, y, z): target mode, ``lqr_r = 300``: light turbulence
(0.043, 0.053, 0.194) m, moderate (0.085, 0.113, 0.440) m; target mode without the LQR
term: light (0.042, 0.106, 0.240), moderate (0.088, 0.200, 0.530); acceleration mode,
``lqr_r = 1``: calm (0.002, 0.000, 0.001), light (0.052, 0.067, 0.447), moderate
(0.139, 0.146, 0.864). The target mode with ``lqr_r`` <= 30 diverged in moderate
turbulence.

Rotation terms: :func:`relative_state` can add ``omega x r`` of both bodies to ``P_BR_dot``
(``rotation_terms=True``); guidance leaves them out: gust-driven body rates times the lever
arms (4 m to the receptacle, 28 m to the window) made both modes diverge in moderate
turbulence on the SITL. The CG acceleration is taken equal to the receptacle's.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from aircraft import load_tanker_features
from companion.config import GuidanceSection
from vision.geometry import (
    FloatArray,
    rotation_from_euler,
    rotation_z,
    transform_from_pose,
)
from vision.reference_path import docking_path

__all__ = [
    "MAV_FRAME_LOCAL_NED",
    "SETPOINT_MODES",
    "TYPE_MASK_POS_VEL_ACC",
    "BodyState",
    "DockingGuidance",
    "DockingLqr",
    "GuidanceError",
    "GuidanceInput",
    "GuidanceOutput",
    "GuidanceState",
    "LqrError",
    "LqrSolution",
    "PositionTarget",
    "Reference",
    "advance_setpoint",
    "design_docking_lqr",
    "guidance_step",
    "lqr",
    "pack_setpoint",
    "path_reference",
    "relative_state",
    "riccati_residual",
    "track_heading",
]

#: POSITION_TARGET_TYPEMASK with yaw and yaw rate ignored: position + velocity + acceleration.
TYPE_MASK_POS_VEL_ACC = 3072
MAV_FRAME_LOCAL_NED = int(mavlink2.MAV_FRAME_LOCAL_NED)
SETPOINT_MODES = ("target", "acceleration")
_UINT32_MAX = 2**32 - 1
_MAX_DT_S = 1.0  # a longer gap between two steps is not integrated (the estimate was stale)


class GuidanceError(ValueError):
    """Bad guidance input (shape, type, range); the message carries the value."""


class LqrError(ValueError):
    """Bad LQR problem data; the message names the matrix and the problem."""


def _all_finite(*vectors: FloatArray) -> bool:
    """Whether every entry of the (short) vectors is finite: Python floats, a fraction of
    the numpy calls' overhead per frame."""
    return all(map(math.isfinite, itertools.chain.from_iterable(v.tolist() for v in vectors)))


def _vec3(value: ArrayLike, name: str) -> FloatArray:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise GuidanceError(f"{name} must be 3 numbers; got {value!r}") from exc
    if v.shape != (3,):
        raise GuidanceError(f"{name} must have 3 components; got {value!r}")
    return v


# -- LQR front end ---------------------------------------------------------------------------
def _check_matrix(
    M: ArrayLike, rows: int, cols: int, name: str, symmetric: bool = False
) -> FloatArray:
    a = np.asarray(M, dtype=np.float64)
    if a.ndim == 0 and rows == cols == 1:
        a = a.reshape(1, 1)
    if a.shape != (rows, cols):
        raise LqrError(f"{name} must have shape ({rows}, {cols}); got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise LqrError(f"{name} must be finite; got {a.tolist()}")
    if symmetric and not np.allclose(a, a.T, rtol=1e-10, atol=1e-12):
        raise LqrError(f"{name} must be symmetric; got {a.tolist()}")
    return a


@dataclass(frozen=True)
class LqrSolution:
    """Continuous LQR answer: gain ``K`` (m, n), Riccati solution ``S`` (n, n), poles (n,)."""

    K: FloatArray
    S: FloatArray
    poles: np.ndarray


def lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> LqrSolution:
    r"""Continuous-time LQR: ``u = -K x`` minimising :math:`\int (x^T Q x + u^T R u)\,dt`
    for :math:`\dot x = A x + B u`.

    ``S`` solves :math:`A^T S + S A - S B R^{-1} B^T S + Q = 0`
    (:func:`scipy.linalg.solve_continuous_are`) and :math:`K = R^{-1} B^T S`.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    Q : array_like, shape (n, n), symmetric positive semi-definite
    R : array_like, shape (m, m), symmetric positive definite

    Raises
    ------
    LqrError
        A shape, symmetry or definiteness problem, naming the matrix; or no stabilising
        solution (the pair is not stabilisable or the weights leave a mode unobservable).
    """
    A_ = np.asarray(A, dtype=np.float64)
    if A_.ndim != 2 or A_.shape[0] != A_.shape[1]:
        raise LqrError(f"A must be square; got shape {A_.shape}")
    n = A_.shape[0]
    A_ = _check_matrix(A_, n, n, "A")
    B_ = np.asarray(B, dtype=np.float64)
    if B_.ndim == 1:
        B_ = B_.reshape(n, 1) if B_.size == n else B_
    if B_.ndim != 2 or B_.shape[0] != n:
        raise LqrError(f"B must have shape ({n}, m); got {B_.shape}")
    m = B_.shape[1]
    B_ = _check_matrix(B_, n, m, "B")
    Q_ = _check_matrix(Q, n, n, "Q", symmetric=True)
    R_ = _check_matrix(R, m, m, "R", symmetric=True)
    if np.min(np.linalg.eigvalsh(Q_)) < -1e-12 * max(1.0, float(np.abs(Q_).max())):
        raise LqrError(f"Q must be positive semi-definite; eigenvalues {np.linalg.eigvalsh(Q_)}")
    if np.min(np.linalg.eigvalsh(R_)) <= 0.0:
        raise LqrError(f"R must be positive definite; eigenvalues {np.linalg.eigvalsh(R_)}")
    try:
        S = scipy.linalg.solve_continuous_are(A_, B_, Q_, R_)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LqrError(f"no stabilising Riccati solution: {exc}") from exc
    K = np.linalg.solve(R_, B_.T @ S)
    poles = np.linalg.eigvals(A_ - B_ @ K)
    if not np.all(poles.real < 0.0):
        raise LqrError(f"closed loop not stable; poles {poles.tolist()}")
    return LqrSolution(K=K, S=S, poles=poles)


def riccati_residual(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, S: ArrayLike) -> float:
    """Largest absolute entry of ``A^T S + S A - S B R^-1 B^T S + Q`` (0 for the answer)."""
    A_, B_, Q_, R_, S_ = (np.asarray(M, dtype=np.float64) for M in (A, B, Q, R, S))
    res = A_.T @ S_ + S_ @ A_ - S_ @ B_ @ np.linalg.solve(R_, B_.T @ S_) + Q_
    return float(np.abs(res).max())


@dataclass(frozen=True)
class DockingLqr:
    """The docking law's design: model, weights and the eq 36 gains.

    State ``z = [int e (3), e (3), e_dot (3)]`` (m s, m, m/s; PRF), input ``v = e_ddot``
    (m/s^2). ``K = [K_i, K_p, K_d]``, each (3, 3).
    """

    A: FloatArray
    B: FloatArray
    Q: FloatArray
    R: FloatArray
    solution: LqrSolution

    @property
    def K(self) -> FloatArray:
        """Full gain, shape (3, 9)."""
        return self.solution.K

    @property
    def K_i(self) -> FloatArray:
        """Integral gain (1/s^3), shape (3, 3)."""
        return self.solution.K[:, 0:3]

    @property
    def K_p(self) -> FloatArray:
        """Proportional gain (1/s^2), shape (3, 3)."""
        return self.solution.K[:, 3:6]

    @property
    def K_d(self) -> FloatArray:
        """Rate gain (1/s), shape (3, 3)."""
        return self.solution.K[:, 6:9]


def design_docking_lqr(q: tuple[float, float, float], r: float) -> DockingLqr:
    """LQR for the per-axis double integrator with integral action (module docstring).

    Parameters
    ----------
    q : (q_i, q_p, q_d)
        Weights on the error integral (1/(m s)^2), the error (1/m^2) and its rate
        (s^2/m^2); each > 0.
    r : float
        Weight on the commanded error acceleration (s^4/m^2), > 0.
    """
    qq = np.asarray(q, dtype=np.float64).reshape(-1)
    if qq.shape != (3,) or not np.all(np.isfinite(qq)) or np.any(qq <= 0.0):
        raise LqrError(f"q must be 3 positive weights (q_i, q_p, q_d); got {q!r}")
    if not (math.isfinite(r) and r > 0.0):
        raise LqrError(f"r must be a positive weight; got {r!r}")
    chain = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    I3 = np.eye(3)
    A = np.kron(chain, I3)
    B = np.kron(np.array([[0.0], [0.0], [1.0]]), I3)
    Q = np.asarray(np.kron(np.diag(qq), I3), dtype=np.float64)
    R = r * I3
    return DockingLqr(A=A, B=B, Q=Q, R=R, solution=lqr(A, B, Q, R))


# -- states, reference and setpoints ---------------------------------------------------------
@dataclass(frozen=True)
class BodyState:
    """An aircraft's state in E.

    Attributes
    ----------
    position_e : ndarray, shape (3,), metres, ERF (NED)
        Centre of gravity.
    velocity_e : ndarray, shape (3,), m/s, ERF
    euler : ndarray, shape (3,), rad
        3-2-1 angles (psi, theta, phi) of the body frame relative to E.
    rates_b : ndarray, shape (3,), rad/s, body frame
        Body rates (p, q, r); zero when unknown.

    Non-finite values are accepted (they arrive from the wire) and flagged by
    :attr:`finite`.
    """

    position_e: FloatArray
    velocity_e: FloatArray
    euler: FloatArray
    rates_b: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("position_e", "velocity_e", "euler", "rates_b"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))

    @property
    def finite(self) -> bool:
        """True when every component is finite."""
        return _all_finite(self.position_e, self.velocity_e, self.euler, self.rates_b)

    @property
    def R_e_b(self) -> FloatArray:
        """Rotation taking body coordinates to E, shape (3, 3)."""
        psi, theta, phi = self.euler.tolist()
        return rotation_from_euler(psi, theta, phi)

    @property
    def E_T_B(self) -> FloatArray:
        """Homogeneous ``E_T_B`` (4, 4)."""
        psi, theta, phi = self.euler.tolist()
        return transform_from_pose(self.position_e, psi, theta, phi)


@dataclass(frozen=True)
class GuidanceInput:
    """What guidance needs at one step.

    Attributes
    ----------
    time_boot_ms : int
        Autopilot time of the estimate (ms since the autopilot booted).
    uav : BodyState
        Fused UAV estimate (EKF).
    tanker : BodyState
        The tanker's broadcast state (datalink).
    autopilot_position_e, autopilot_velocity_e : ndarray, shape (3,), optional
        The autopilot's own LOCAL_POSITION_NED (m, m/s); the setpoint is built on it so that
        the autopilot sees no jump from a bias between its estimate and the fused one.
        ``None``: use the fused estimate.
    """

    time_boot_ms: int
    uav: BodyState
    tanker: BodyState
    autopilot_position_e: FloatArray | None = None
    autopilot_velocity_e: FloatArray | None = None

    def __post_init__(self) -> None:
        t = self.time_boot_ms
        if isinstance(t, bool) or not isinstance(t, int | np.integer) or not 0 <= t <= _UINT32_MAX:
            raise GuidanceError(f"time_boot_ms must be an integer in 0..2^32-1 ms; got {t!r}")
        for name in ("autopilot_position_e", "autopilot_velocity_e"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _vec3(v, name))

    @property
    def finite(self) -> bool:
        """True when every used value is finite."""
        extra = [v for v in (self.autopilot_position_e, self.autopilot_velocity_e) if v is not None]
        return self.uav.finite and self.tanker.finite and _all_finite(*extra)


@dataclass(frozen=True)
class Reference:
    """Desired ``P_BR`` and its derivatives at one time (PRF; m, m/s, m/s^2), each (3,)."""

    BR_des: FloatArray
    BR_dot_des: FloatArray
    BR_ddot_des: FloatArray


def path_reference(
    t: float, start: ArrayLike, goal: ArrayLike, duration: float, hold_s: float = 0.0
) -> Reference:
    """The eq 40 path from ``P_BR = start`` to ``P_BR = goal`` in ``duration`` seconds.

    ``goal = 0`` is the docking path of eq 37-42 (:func:`vision.reference_path.docking_path`
    with ``BR0 = start``); another goal shifts it (used for pre-contact and breakaway).
    ``t`` is the time since the path started (s); before 0 it holds ``start``, after
    ``duration`` it holds ``goal``.

    ``hold_s`` > 0 (the setpoint period): the autopilot holds a setpoint's acceleration
    until the next one arrives (zero-order hold), so ``BR_ddot_des`` is then the path's
    mean acceleration over ``[t, t + hold_s]``,
    ``(BR_dot(t + hold_s) - BR_dot(t)) / hold_s``; with it the held acceleration reaches
    the path's velocity exactly at the next sample.
    """
    s = _vec3(start, "start")
    g = _vec3(goal, "goal")
    if not (math.isfinite(hold_s) and hold_s >= 0.0):
        raise GuidanceError(f"hold_s must be a finite period >= 0 s; got {hold_s!r}")
    br, br_dot, br_ddot = docking_path(t, s - g, duration)
    acc = br_ddot[0]
    if hold_s > 0.0:
        _, br_dot_next, _ = docking_path(t + hold_s, s - g, duration)
        acc = (br_dot_next[0] - br_dot[0]) / hold_s
    return Reference(BR_des=br[0] + g, BR_dot_des=br_dot[0], BR_ddot_des=acc)


@dataclass(frozen=True)
class PositionTarget:
    """The content of one SET_POSITION_TARGET_LOCAL_NED (UAV centre of gravity).

    Attributes
    ----------
    time_boot_ms : int
        Autopilot time, ms.
    position_e : ndarray, shape (3,), metres, LOCAL_NED (x, y, z)
    velocity_e : ndarray, shape (3,), m/s (vx, vy, vz)
    acceleration_e : ndarray, shape (3,), m/s^2 (afx, afy, afz)
    type_mask : int
        3072: position, velocity and acceleration used; yaw and yaw rate ignored.
    coordinate_frame : int
        MAV_FRAME_LOCAL_NED.
    """

    time_boot_ms: int
    position_e: FloatArray
    velocity_e: FloatArray
    acceleration_e: FloatArray
    type_mask: int = TYPE_MASK_POS_VEL_ACC
    coordinate_frame: int = MAV_FRAME_LOCAL_NED

    def __post_init__(self) -> None:
        for name in ("position_e", "velocity_e", "acceleration_e"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        t = self.time_boot_ms
        if isinstance(t, bool) or not isinstance(t, int | np.integer) or not 0 <= t <= _UINT32_MAX:
            raise GuidanceError(f"time_boot_ms must be an integer in 0..2^32-1 ms; got {t!r}")
        object.__setattr__(self, "time_boot_ms", int(t))

    @property
    def finite(self) -> bool:
        """True when position, velocity and acceleration are all finite."""
        return _all_finite(self.position_e, self.velocity_e, self.acceleration_e)


def advance_setpoint(sp: PositionTarget, time_boot_ms: int) -> PositionTarget:
    """``sp`` extrapolated to ``time_boot_ms`` the way the autopilot extrapolates it:
    ``p + v dt + a dt^2 / 2``, ``v + a dt``, ``a`` (``dt`` may be negative).

    Use it to stamp a setpoint with the time it is actually sent (an autopilot that stamps
    on receipt, like the SITL's, would otherwise lag by the tanker-speed times the latency:
    2 m per 10 ms at 200 m/s), and to re-send the last setpoint when no new frame arrived
    in time for the >= 10 Hz stream.
    """
    t = time_boot_ms
    if isinstance(t, bool) or not isinstance(t, int | np.integer) or not 0 <= t <= _UINT32_MAX:
        raise GuidanceError(f"time_boot_ms must be an integer in 0..2^32-1 ms; got {t!r}")
    dt = (int(t) - sp.time_boot_ms) / 1000.0
    a = sp.acceleration_e
    return dataclasses.replace(
        sp,
        time_boot_ms=int(t),
        position_e=sp.position_e + sp.velocity_e * dt + 0.5 * a * dt * dt,
        velocity_e=sp.velocity_e + a * dt,
    )


def pack_setpoint(
    sp: PositionTarget, target_system: int, target_component: int
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """The pymavlink message for ``sp`` (no I/O: the link's writer sends it)."""
    for name, v in (("target_system", target_system), ("target_component", target_component)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
            raise GuidanceError(f"{name} must be an integer 0..255; got {v!r}")
    if not sp.finite:
        raise GuidanceError(
            f"refusing to pack a non-finite setpoint: position {sp.position_e.tolist()}, "
            f"velocity {sp.velocity_e.tolist()}, acceleration {sp.acceleration_e.tolist()}"
        )
    x, y, z = sp.position_e.tolist()
    vx, vy, vz = sp.velocity_e.tolist()
    ax, ay, az = sp.acceleration_e.tolist()
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        sp.time_boot_ms,
        target_system,
        target_component,
        sp.coordinate_frame,
        sp.type_mask,
        x,
        y,
        z,
        vx,
        vy,
        vz,
        ax,
        ay,
        az,
        0.0,
        0.0,
    )


# -- the law ---------------------------------------------------------------------------------
def track_heading(tanker: BodyState, min_speed_mps: float = 1.0) -> float:
    """Heading psi0 of the PRF (rad): the tanker's planar track, or its yaw when slower than
    ``min_speed_mps`` (DESIGN.md: P has x along the tanker's planar velocity)."""
    vn, ve = float(tanker.velocity_e[0]), float(tanker.velocity_e[1])
    if math.hypot(vn, ve) >= min_speed_mps:
        return math.atan2(ve, vn)
    return float(tanker.euler[0])


def relative_state(
    uav: BodyState,
    tanker: BodyState,
    window_center_t: ArrayLike,
    receptacle_u: ArrayLike,
    rotation_terms: bool = False,
) -> tuple[FloatArray, FloatArray, float]:
    """``P_BR`` (eq 1) and its rate from the two states.

    Returns
    -------
    BR_p : ndarray, shape (3,), metres, PRF
        Window centre B (fixed in T) minus receptacle R (fixed in U).
    BR_dot_p : ndarray, shape (3,), m/s, PRF
        ``v_B - v_R``: the CG velocities, plus ``R_e_b (omega_b x X_b)`` of each body when
        ``rotation_terms`` (see the module docstring for why guidance leaves them out).
    psi0 : float, rad
        PRF heading used (:func:`track_heading`).
    """
    B_t = _vec3(window_center_t, "window_center_t")
    R_u = _vec3(receptacle_u, "receptacle_u")
    psi0 = track_heading(tanker)
    R_e_t, R_e_u = tanker.R_e_b, uav.R_e_b
    # Eq 1 with C = U (vision.geometry.P_BR_indirect, C_T_U = I): both points in E, their
    # difference rotated into P; the same vector without the 4x4 products and inverse.
    BR_e = tanker.position_e + R_e_t @ B_t - uav.position_e - R_e_u @ R_u
    v_B, v_R = tanker.velocity_e, uav.velocity_e
    if rotation_terms:
        v_B = v_B + R_e_t @ np.cross(tanker.rates_b, B_t)
        v_R = v_R + R_e_u @ np.cross(uav.rates_b, R_u)
    R_p_e = rotation_z(psi0).T
    return R_p_e @ BR_e, R_p_e @ (v_B - v_R), psi0


@dataclass(frozen=True)
class GuidanceState:
    """What the law remembers between steps: the error integral (m s, PRF), last time."""

    integral_p: FloatArray = field(default_factory=lambda: np.zeros(3))
    last_time_ms: int | None = None


@dataclass(frozen=True)
class GuidanceOutput:
    """One step's result.

    Attributes
    ----------
    setpoint : PositionTarget or None
        ``None`` when the input was not finite (``reason`` says which); the safety envelope
        then holds the last safe setpoint.
    BR_p, BR_dot_p : ndarray, shape (3,), PRF
        Estimated ``P_BR`` (m) and its rate (m/s).
    error_p : ndarray, shape (3,), m
        ``P_BR - P_BR_des``.
    accel_cmd_p : ndarray, shape (3,), m/s^2, PRF
        Commanded receptacle acceleration ``a_R``.
    psi0 : float, rad
    reason : str
        Empty, or why no setpoint was produced.
    """

    setpoint: PositionTarget | None
    BR_p: FloatArray
    BR_dot_p: FloatArray
    error_p: FloatArray
    accel_cmd_p: FloatArray
    psi0: float
    reason: str = ""


def guidance_step(
    state: GuidanceState,
    inp: GuidanceInput,
    ref: Reference,
    law: DockingLqr,
    window_center_t: ArrayLike,
    receptacle_u: ArrayLike,
    integrate: bool = True,
    integral_limit_m_s: float = 5.0,
    mode: str = "target",
) -> tuple[GuidanceState, GuidanceOutput]:
    """One step of the eq 36 law (pure: the new state is returned).

    Parameters
    ----------
    state : GuidanceState
    inp : GuidanceInput
    ref : Reference
        Desired ``P_BR`` at this time (:func:`path_reference`).
    law : DockingLqr
    window_center_t : array_like, shape (3,), metres, TRF
    receptacle_u : array_like, shape (3,), metres, URF
    integrate : bool
        Accumulate the error integral (off outside the tracking phases).
    integral_limit_m_s : float
        Clamp of each integral component (anti-windup), m s.
    mode : {'target', 'acceleration'}
        How the law becomes a setpoint (module docstring).
    """
    if mode not in SETPOINT_MODES:
        raise GuidanceError(f"mode must be one of {SETPOINT_MODES}; got {mode!r}")
    nan3 = np.full(3, np.nan)
    if not inp.finite:
        out = GuidanceOutput(None, nan3, nan3, nan3, nan3, math.nan, "non-finite estimate")
        return state, out
    BR_p, BR_dot_p, psi0 = relative_state(inp.uav, inp.tanker, window_center_t, receptacle_u)
    e = BR_p - ref.BR_des
    e_dot = BR_dot_p - ref.BR_dot_des
    integral = state.integral_p
    if integrate and state.last_time_ms is not None:
        dt = (inp.time_boot_ms - state.last_time_ms) / 1000.0
        if 0.0 < dt <= _MAX_DT_S:
            integral = np.clip(integral + e * dt, -integral_limit_m_s, integral_limit_m_s)
    z = np.concatenate([integral, e, e_dot])
    v = -law.K @ z  # commanded error acceleration, eq 36
    a_R_p = -(ref.BR_ddot_des + v)
    R_e_p = rotation_z(psi0)
    base_p = inp.uav.position_e if inp.autopilot_position_e is None else inp.autopilot_position_e
    base_v = inp.uav.velocity_e if inp.autopilot_velocity_e is None else inp.autopilot_velocity_e
    if mode == "target":
        base_p = base_p + R_e_p @ e
        base_v = base_v + R_e_p @ e_dot
    sp = PositionTarget(
        time_boot_ms=int(inp.time_boot_ms),
        position_e=base_p.copy(),
        velocity_e=base_v.copy(),
        acceleration_e=R_e_p @ a_R_p,
    )
    new_state = GuidanceState(integral_p=integral, last_time_ms=int(inp.time_boot_ms))
    return new_state, GuidanceOutput(sp, BR_p, BR_dot_p, e, a_R_p, psi0)


class DockingGuidance:
    """A thin stateful wrapper of :func:`guidance_step` built from ``[guidance]``.

    Parameters
    ----------
    config : GuidanceSection
    window_center_t : array_like, shape (3,), metres, TRF
        Window centre B; from :func:`aircraft.load_tanker_features` when ``None``.
    """

    def __init__(self, config: GuidanceSection, window_center_t: ArrayLike | None = None) -> None:
        if window_center_t is None:
            window_center_t = load_tanker_features().window_center_t
        self.config = config
        self.window_center_t = _vec3(window_center_t, "window_center_t")
        self.receptacle_u = _vec3(config.receptacle_u_m, "receptacle_u_m")
        self.law = design_docking_lqr(config.lqr_q, config.lqr_r)
        self.state = GuidanceState()

    def reset(self) -> None:
        """Forget the error integral (on a phase change that restarts tracking)."""
        self.state = GuidanceState()

    def relative(self, uav: BodyState, tanker: BodyState) -> tuple[FloatArray, FloatArray, float]:
        """:func:`relative_state` with this guidance's B and R."""
        return relative_state(uav, tanker, self.window_center_t, self.receptacle_u)

    def step(self, inp: GuidanceInput, ref: Reference, integrate: bool = True) -> GuidanceOutput:
        """One law step; see :func:`guidance_step`."""
        self.state, out = guidance_step(
            self.state,
            inp,
            ref,
            self.law,
            self.window_center_t,
            self.receptacle_u,
            integrate=integrate,
            integral_limit_m_s=self.config.integral_limit_m_s,
            mode=self.config.setpoint_mode,
        )
        return out
