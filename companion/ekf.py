"""EKF sensor fusion of GPS/INS and machine vision (thesis 2.12.2), on filterpy.

State (thesis eq 2), SI units, E = NED::

    x = [V, alpha, beta, p, q, r, psi, theta, phi, x, y, z]       (12,)

Measurement vector (thesis eq 56), split into groups that arrive asynchronously::

    y = [V, alpha, beta | p, q, r | psi, theta, phi | x_GPS, y_GPS, z_GPS | x_MV, y_MV, z_MV]

with the variances of Table 12, the GPS variances 0.014 / 0.013 / 0.022 m^2 and the MV
standard deviations of Table 11 (given in CRF, rotated to E per measurement); the MV
covariance is multiplied by 1000 when fewer than 6 corners are matched (2.12.2.2).

Process model. The thesis' EKF propagates the UAV's own aerodynamic model driven by its
control inputs; the companion does not know the UAV's aero model, and the autopilot does not
send its surface deflections in a usable form. What it does send is the IMU: HIGHRES_IMU
(``xacc, yacc, zacc`` specific force, ``xgyro, ygyro, zgyro`` body rates) at 50 Hz and
ATTITUDE. So the model is the strapdown kinematics driven by the IMU (inputs
``u = [f_b (3), omega_b (3)]``):

* body velocity ``v_b = V [cos a cos b, sin b, sin a cos b]`` with
  ``dv_b/dt = f_b + R_b_e g_e - omega_b x v_b``, turned into ``dV, d alpha, d beta``;
  V, alpha, beta are the velocity relative to the air mass, taken at rest (no wind model),
* 3-2-1 Euler kinematics driven by ``omega_b``; the position integrates ``R_e_b v_b``,
* the rate states are the latest gyro sample (``p, q, r := omega_b``), so their covariance
  is the gyro noise.

It is integrated with Euler steps of at most ``max_step_s``; the transition Jacobian ``F``
and the input Jacobian ``G`` are central differences of that step (one batched numpy call).
``Q = G diag(sigma_u^2) G^T + diag(q_psd) dt``: the IMU noise per sample, plus a small
random walk for what the kinematics leave out (IMU biases, sampling).

Asynchronous fusion: :func:`predict` runs to each measurement's autopilot time stamp; a
measurement up to ``max_lag_s`` older than the filter time is applied with the position
moved back along the velocity (the position groups' ``h`` includes the lag); older ones are
rejected as out of order. Each update is gated on its normalized innovation squared
(chi-square, per group). Without IMU for more than ``imu_timeout_s`` the filter coasts
(unaccelerated flight) with a large random walk, so the covariance grows. Nothing non-finite
ever enters the state: bad inputs are rejected, counted and logged.

The plain-function core is :func:`predict` and :func:`update` (arrays in, arrays out); the
thin stateful :class:`RefuelEkf` does the time keeping and runs the update through
``filterpy.kalman.ExtendedKalmanFilter``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import ArrayLike
from scipy import linalg
from scipy.stats import chi2

from companion.telemetry import RateLimitedLog
from vision.geometry import (
    FloatArray,
    euler_from_rotation,
    invert_transform,
    rotation_from_euler,
    transform_points,
)

__all__ = [
    "GPS_VARIANCE",
    "GROUPS",
    "MEASUREMENT_NAMES",
    "MV_FEW_CORNERS_FACTOR",
    "MV_MIN_CORNERS",
    "STATE_NAMES",
    "TABLE11_MV_SIGMA_C",
    "TABLE12_VARIANCE",
    "TABLE13_INITIAL_STATE",
    "EkfInputError",
    "EkfNoise",
    "RefuelEkf",
    "UpdateOutcome",
    "discrete_step",
    "measurement_model",
    "mv_covariance_e",
    "mv_pose_covariance_e",
    "mv_position_e",
    "predict",
    "process_jacobians",
    "residual",
    "update",
]

log = logging.getLogger(__name__)

STATE_NAMES = ("V", "alpha", "beta", "p", "q", "r", "psi", "theta", "phi", "x", "y", "z")
MEASUREMENT_NAMES = STATE_NAMES[:9] + ("x_gps", "y_gps", "z_gps", "x_mv", "y_mv", "z_mv")

# Thesis Table 12: (m/s)^2, rad^2, rad^2, (rad/s)^2 x3, rad^2 x3.
TABLE12_VARIANCE = np.array([2e-1, 2e-3, 2e-3, 2e-2, 2e-2, 2e-2, 2e-3, 2e-3, 2e-3])
# Thesis Table 13: typical initial state (altitude H = 6068 m is z = -6068 m in NED).
TABLE13_INITIAL_STATE = np.array([205.0, 0.077, 0, 0, 0, 0, 0, 0.077, 0, -58.8, 0, -6068.0])
GPS_VARIANCE = np.array([0.014, 0.013, 0.022])  # m^2, thesis 2.12.2.2
TABLE11_MV_SIGMA_C = np.array([0.056, 0.060, 0.065])  # m, CRF x, y, z (means taken as 0)
MV_MIN_CORNERS = 6  # thesis 2.12.2.2
MV_FEW_CORNERS_FACTOR = 1000.0

# Measurement groups: indices into eq 56 and the state entries they observe.
GROUPS: dict[str, tuple[int, ...]] = {
    "air": (0, 1, 2),
    "airspeed": (0,),
    "rates": (3, 4, 5),
    "attitude": (6, 7, 8),
    "gps": (9, 10, 11),
    "mv": (12, 13, 14),
}
_POSITION_GROUPS = ("gps", "mv")
_ANGLE_STATES = (6, 8)  # psi and phi wrap; theta stays in [-pi/2, pi/2]
_G0 = 9.80665  # m/s^2
_V_MIN = 1.0  # m/s: the flow angles are undefined at rest
_MEAS_VARIANCE = np.concatenate([TABLE12_VARIANCE, GPS_VARIANCE, TABLE11_MV_SIGMA_C**2])


class EkfInputError(ValueError):
    """Malformed filter input (shape, unknown group); the message carries the value."""


# -- kinematics ------------------------------------------------------------------------------
def _xdot(x: FloatArray, u: FloatArray) -> FloatArray:
    """Time derivative of the state, batched: ``x`` (B, 12), ``u`` (B, 6) -> (B, 12).

    The rate rows are zero: the step sets them from the gyro (:func:`discrete_step`).
    """
    V, a, b = x[:, 0], x[:, 1], x[:, 2]
    psi, th, ph = x[:, 6], x[:, 7], x[:, 8]
    f, w = u[:, :3], u[:, 3:]
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    vb = V[:, None] * np.stack([ca * cb, sb, sa * cb], axis=1)
    cps, sps, cth, sth, cph, sph = (
        np.cos(psi),
        np.sin(psi),
        np.cos(th),
        np.sin(th),
        np.cos(ph),
        np.sin(ph),
    )
    # Gravity in body axes: third row of R_e_b, times g.
    g_b = _G0 * np.stack([-sth, cth * sph, cth * cph], axis=1)
    vdot = f + g_b - np.cross(w, vb)
    uu, vv, ww = vb[:, 0], vb[:, 1], vb[:, 2]
    Vs = np.maximum(V, _V_MIN)
    Vdot = np.einsum("ij,ij->i", vb, vdot) / Vs
    uw2 = np.maximum(uu * uu + ww * ww, _V_MIN**2)
    adot = (uu * vdot[:, 2] - ww * vdot[:, 0]) / uw2
    bdot = (vdot[:, 1] * Vs - vv * Vdot) / (Vs * np.sqrt(uw2))
    p, q, r = w[:, 0], w[:, 1], w[:, 2]
    cth_s = np.where(np.abs(cth) < 1e-6, np.copysign(1e-6, cth), cth)
    qr = q * sph + r * cph
    phdot = p + qr * sth / cth_s
    thdot = q * cph - r * sph
    psdot = qr / cth_s
    # Position: R_e_b v_b, R_e_b = Rz(psi) Ry(theta) Rx(phi).
    y1 = vv * cph - ww * sph
    z1 = vv * sph + ww * cph
    x2 = uu * cth + z1 * sth
    z2 = -uu * sth + z1 * cth
    n = x2 * cps - y1 * sps
    e = x2 * sps + y1 * cps
    zeros = np.zeros_like(V)
    return np.stack([Vdot, adot, bdot, zeros, zeros, zeros, psdot, thdot, phdot, n, e, z2], axis=1)


def discrete_step(x: ArrayLike, u: ArrayLike, dt: float) -> FloatArray:
    """One Euler step of the kinematics, batched over leading rows.

    Parameters
    ----------
    x : ndarray, shape (12,) or (B, 12)
        State (eq 2), SI units.
    u : ndarray, shape (6,) or (B, 6)
        ``[f_b (m/s^2, URF), omega_b (rad/s, URF)]``: HIGHRES_IMU specific force and gyros.
    dt : float, s

    Returns
    -------
    ndarray, same shape as ``x``
        The state at ``t + dt``; ``p, q, r`` equal the gyro input.
    """
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    X = np.atleast_2d(xa)
    U = np.broadcast_to(np.atleast_2d(ua), (X.shape[0], 6))
    out = X + dt * _xdot(X, U)
    out[:, 3:6] = U[:, 3:6]
    return out.reshape(xa.shape)


def process_jacobians(x: FloatArray, u: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """``F = d step / d x`` (12, 12) and ``G = d step / d u`` (12, 6), central differences."""
    hx = 1e-6 * np.maximum(1.0, np.abs(x))
    hu = 1e-6 * np.maximum(1.0, np.abs(u))
    X = np.repeat(x[None, :], 24 + 12, axis=0)
    U = np.repeat(u[None, :], 24 + 12, axis=0)
    i = np.arange(12)
    X[i, i] += hx
    X[12 + i, i] -= hx
    k = np.arange(6)
    U[24 + k, k] += hu
    U[30 + k, k] -= hu
    S = discrete_step(X, U, dt)
    F = ((S[:12] - S[12:24]) / (2.0 * hx[:, None])).T
    G = ((S[24:30] - S[30:36]) / (2.0 * hu[:, None])).T
    return F, G


# -- plain-function core ---------------------------------------------------------------------
def predict(
    x: FloatArray,
    P: FloatArray,
    u: FloatArray,
    dt: float,
    input_variance: FloatArray,
    q_psd: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """EKF propagation, thesis eq 51-52: ``x+ = f(x, u)``, ``P+ = F P F^T + Q``.

    Parameters
    ----------
    x : ndarray, shape (12,)
    P : ndarray, shape (12, 12)
    u : ndarray, shape (6,)
        IMU sample held over the step: specific force (m/s^2) and body rates (rad/s), URF.
    dt : float, s
        Step (one Euler step; :class:`RefuelEkf` splits long intervals).
    input_variance : ndarray, shape (6,)
        Noise variance of one IMU sample ((m/s^2)^2, (rad/s)^2).
    q_psd : ndarray, shape (12,)
        Random-walk density added as ``diag(q_psd) dt`` (state units^2 / s).
    """
    F, G = process_jacobians(x, u, dt)
    x_new = discrete_step(x, u, dt)
    Q = (G * input_variance) @ G.T + np.diag(q_psd * dt)
    P_new = F @ P @ F.T + Q
    return x_new, 0.5 * (P_new + P_new.T)


def residual(z: FloatArray, hx: FloatArray, group: str) -> FloatArray:
    """``z - h(x)`` for ``group``, with yaw and roll differences wrapped to [-pi, pi)."""
    y = np.asarray(z, dtype=np.float64) - hx
    if group == "attitude":
        y[0] = (y[0] + np.pi) % (2.0 * np.pi) - np.pi  # psi
        y[2] = (y[2] + np.pi) % (2.0 * np.pi) - np.pi  # phi
    return y


def measurement_model(
    group: str, x: FloatArray, lag_s: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """``h(x)`` and its Jacobian ``H`` for a measurement group (eq 56 rows).

    For the position groups (``gps``, ``mv``) a measurement taken ``lag_s`` seconds before
    the state's time is compared with the position moved back along the velocity:
    ``h = p_e - lag_s R_e_b v_b``; ``H`` then includes the velocity and attitude columns.
    Every other group observes its state entries directly (``H`` is a selection).
    """
    if group not in GROUPS:
        raise EkfInputError(f"unknown measurement group {group!r}; known: {sorted(GROUPS)}")
    idx = GROUPS[group]
    if group in _POSITION_GROUPS:
        pos = x[9:12].copy()
        H = np.zeros((3, 12))
        H[:, 9:12] = np.eye(3)
        if lag_s:
            zero_u = np.zeros((1, 6))
            h = 1e-6 * np.maximum(1.0, np.abs(x[:9]))
            X = np.repeat(x[None, :], 19, axis=0)
            X[1 + np.arange(9), np.arange(9)] += h
            X[10 + np.arange(9), np.arange(9)] -= h
            vel = _xdot(X, np.repeat(zero_u, 19, axis=0))[:, 9:12]
            pos = pos - lag_s * vel[0]
            H[:, :9] = -lag_s * ((vel[1:10] - vel[10:19]) / (2.0 * h[:, None])).T
        return pos, H
    H = np.zeros((len(idx), 12))
    H[np.arange(len(idx)), list(idx)] = 1.0
    return x[list(idx)].copy(), H


def update(
    x: FloatArray,
    P: FloatArray,
    z: FloatArray,
    R: FloatArray,
    hx: FloatArray,
    H: FloatArray,
    residual_fn: Callable[[FloatArray, FloatArray], FloatArray] = np.subtract,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """EKF correction, thesis eq 53-55, with the Joseph-form covariance.

    Returns ``(x, P, y, S)``: posterior state and covariance, innovation and its covariance.
    The arithmetic is filterpy's ``ExtendedKalmanFilter.update``, operation for operation.
    """
    PHT = P @ H.T
    S = H @ PHT + R
    K = PHT @ linalg.inv(S)
    y = residual_fn(z, hx)
    x_new = x + K @ y
    I_KH = np.eye(len(x)) - K @ H
    # Joseph form: stays symmetric positive semi-definite under rounding and for any gain.
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    return x_new, P_new, y, S


# -- the MV measurement ----------------------------------------------------------------------
def mv_position_e(E_T_T: ArrayLike, C_T_T: ArrayLike, C_T_U: ArrayLike) -> FloatArray:
    """UAV CG in E implied by the MV pose: ``E_T_T (C_T_T)^-1 C_T_U`` applied to ``0_U``.

    Parameters
    ----------
    E_T_T : (4, 4)
        Tanker pose broadcast on the datalink (its position and attitude in E).
    C_T_T : (4, 4)
        Machine-vision pose of the tanker in the camera frame.
    C_T_U : (4, 4)
        Camera mount.

    Returns
    -------
    ndarray, shape (3,), metres, E
    """
    E_T_U = np.asarray(E_T_T) @ invert_transform(C_T_T) @ np.asarray(C_T_U)
    return transform_points(E_T_U, np.zeros(3))[0]


def mv_covariance_e(
    E_T_T: ArrayLike,
    C_T_T: ArrayLike,
    n_matched: int,
    sigma_c: ArrayLike = TABLE11_MV_SIGMA_C,
) -> FloatArray:
    """Covariance (3, 3), m^2, E of :func:`mv_position_e` from the Table 11 CRF sigmas.

    The error of the relative position is given along the CRF axes; rotated to E with
    ``R_e_c = R_e_t R_c_t^T``. Times 1000 with fewer than 6 matched corners (2.12.2.2).
    """
    R_e_c = np.asarray(E_T_T)[:3, :3] @ np.asarray(C_T_T)[:3, :3].T
    cov = (R_e_c * np.square(np.asarray(sigma_c, dtype=np.float64))) @ R_e_c.T
    if n_matched < MV_MIN_CORNERS:
        cov = cov * MV_FEW_CORNERS_FACTOR
    return np.asarray(0.5 * (cov + cov.T), dtype=np.float64)


def mv_pose_covariance_e(
    E_T_T: ArrayLike,
    C_T_T: ArrayLike,
    C_T_U: ArrayLike,
    pose_covariance: ArrayLike,
    residual_px: float,
    n_matched: int,
    min_sigma_px: float = 0.5,
) -> FloatArray | None:
    """Covariance (3, 3), m^2, E of :func:`mv_position_e` from the pose estimator's own.

    ``pose_covariance`` is the (6, 6) covariance of ``[x, y, z, psi, theta, phi]`` of
    ``C_T_T`` that LHM and GLSDC return (their normal matrix scaled by the residual
    variance, :class:`vision.pose_result.PoseResult`); it is rescaled so the pixel sigma is
    at least ``min_sigma_px`` (the residual of a dozen well-placed corners can be a tenth of
    a pixel, which says more about the fit than about the corners' bias), then carried
    through ``mv_position_e`` with its Jacobian (central differences). It reflects what the
    Table 11 figures cannot: the geometry of the corners actually matched, so a few far
    corners weigh little and a dozen near ones a lot. Times 1000 with fewer than 6 matched
    corners (2.12.2.2). None when the pose covariance is not finite.
    """
    S = np.asarray(pose_covariance, dtype=np.float64)
    if S.shape != (6, 6) or not np.all(np.isfinite(S)) or not math.isfinite(residual_px):
        return None
    if residual_px < min_sigma_px:
        S = S * (min_sigma_px / max(residual_px, 1e-9)) ** 2
    # mv_position_e is p_T + R_e_t R_c_t^T (c_u - t_c), c_u the UAV origin in C: linear
    # in t_c; the angle columns by central differences of R_c_t^T (c_u - t_c)
    T = np.asarray(C_T_T, dtype=np.float64)
    R_e_t = np.asarray(E_T_T, dtype=np.float64)[:3, :3]
    c_u = np.asarray(C_T_U, dtype=np.float64)[:3, 3]
    t_c = T[:3, 3]
    psi, theta, phi = euler_from_rotation(T[:3, :3])
    angles = np.array([psi, theta, phi])
    J = np.zeros((3, 6))
    J[:, :3] = -R_e_t @ T[:3, :3].T
    h = 1e-6
    for k in range(3):
        a, b = angles.copy(), angles.copy()
        a[k] += h
        b[k] -= h
        d = (rotation_from_euler(*a) - rotation_from_euler(*b)).T @ (c_u - t_c) / (2.0 * h)
        J[:, 3 + k] = R_e_t @ d
    cov = J @ S @ J.T
    if n_matched < MV_MIN_CORNERS:
        cov = cov * MV_FEW_CORNERS_FACTOR
    return np.asarray(0.5 * (cov + cov.T), dtype=np.float64)


# -- the stateful filter ---------------------------------------------------------------------
@dataclass(frozen=True)
class EkfNoise:
    """Noise figures and policies of :class:`RefuelEkf` (SI units).

    Attributes
    ----------
    imu_variance : (6,)
        One IMU sample: specific force (m/s^2)^2 (a tactical-grade 0.05 m/s^2) and gyro
        (rad/s)^2 (Table 12's p, q, r).
    q_psd : (12,)
        Random-walk density per state (units^2 / s) for what the kinematics leave out.
    coast_psd : (12,)
        Random-walk density used instead while coasting without IMU.
    measurement_variance : (15,)
        Eq 56 diagonal: Table 12, GPS 0.014/0.013/0.022 m^2, Table 11 MV (CRF sigmas^2;
        the MV block is rotated per measurement by :func:`mv_covariance_e`).
    gate_probability : float
        Chi-square gate on the normalized innovation squared, per group.
    max_consecutive_rejections : int
        After this many gated-out updates in a row a group is accepted again (a filter
        that has drifted away must be able to come back), with a log line.
    max_step_s, max_lag_s, imu_timeout_s : float, s
        Longest Euler step; oldest measurement accepted behind the filter time; IMU age
        after which the filter coasts.
    """

    imu_variance: FloatArray = field(
        default_factory=lambda: np.array([2.5e-3, 2.5e-3, 2.5e-3, 2e-2, 2e-2, 2e-2])
    )
    q_psd: FloatArray = field(
        default_factory=lambda: np.array(
            [1e-2, 1e-5, 1e-5, 0, 0, 0, 1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4], dtype=np.float64
        )
    )
    coast_psd: FloatArray = field(
        default_factory=lambda: np.array(
            [4.0, 1e-2, 1e-2, 1e-1, 1e-1, 1e-1, 1e-2, 1e-2, 1e-2, 1.0, 1.0, 1.0]
        )
    )
    measurement_variance: FloatArray = field(default_factory=lambda: _MEAS_VARIANCE.copy())
    gate_probability: float = 0.9999
    max_consecutive_rejections: int = 20
    max_step_s: float = 0.02
    max_lag_s: float = 0.25
    imu_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        shapes = {"imu_variance": 6, "q_psd": 12, "coast_psd": 12, "measurement_variance": 15}
        for name, n in shapes.items():
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0):
                raise EkfInputError(f"{name} must be {n} finite values >= 0; got {a}")
        if not 0.5 < self.gate_probability < 1.0:
            raise EkfInputError(
                f"gate_probability must be in (0.5, 1); got {self.gate_probability}"
            )
        for name in ("max_step_s", "max_lag_s", "imu_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise EkfInputError(f"{name} must be > 0; got {v}")


@dataclass(frozen=True)
class UpdateOutcome:
    """What happened to one measurement: ``accepted``, or why not (``reason``), and its
    normalized innovation squared ``nis`` (NaN when it was not evaluated)."""

    group: str
    accepted: bool
    reason: str = ""
    nis: float = math.nan


def _finite(a: ArrayLike, n: int, name: str) -> FloatArray | None:
    arr = np.asarray(a, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise EkfInputError(f"{name} must have {n} values; got shape {np.shape(a)}")
    return arr if np.all(np.isfinite(arr)) else None


class RefuelEkf:
    """Thin stateful EKF over :func:`predict` / :func:`update` (filterpy does the update).

    Parameters
    ----------
    x0 : (12,)
        Initial state (eq 2); the thesis sets it to the UAV state at switch-on (Table 13).
    P0 : (12, 12)
        Initial covariance (the thesis uses 0; anything symmetric PSD).
    t0_s : float, s
        Autopilot time of ``x0``.
    noise : EkfNoise
    """

    def __init__(
        self, x0: ArrayLike, P0: ArrayLike, t0_s: float, noise: EkfNoise | None = None
    ) -> None:
        x = _finite(x0, 12, "x0")
        P = np.asarray(P0, dtype=np.float64)
        if x is None or P.shape != (12, 12) or not np.all(np.isfinite(P)):
            raise EkfInputError(f"x0 (12,) and P0 (12, 12) must be finite; got {x0!r}, {P.shape}")
        if not math.isfinite(t0_s):
            raise EkfInputError(f"t0_s must be finite; got {t0_s}")
        self.noise = noise or EkfNoise()
        self._kf = ExtendedKalmanFilter(dim_x=12, dim_z=3)
        self._kf.x = x.copy()
        self._kf.P = P.copy()
        self.t_s = float(t0_s)
        self._u: FloatArray | None = None
        self._u_t_s = -math.inf
        self._coasting = False
        self.counts: Counter[str] = Counter()
        self._streak: Counter[str] = Counter()
        self._rlog = RateLimitedLog(log)
        self._thresholds = {
            g: float(chi2.ppf(self.noise.gate_probability, len(i))) for g, i in GROUPS.items()
        }

    def reset(self, x0: ArrayLike, P0: ArrayLike, t0_s: float) -> None:
        """Restart from ``x0``, ``P0`` at ``t0_s`` (e.g. after the autopilot rebooted and its
        clock went back: every later sample would otherwise be out of order)."""
        fresh = RefuelEkf(x0, P0, t0_s, self.noise)
        self._kf.x, self._kf.P, self.t_s = fresh._kf.x, fresh._kf.P, fresh.t_s
        self._u, self._u_t_s, self._coasting = None, -math.inf, False
        self._streak.clear()
        self.counts["resets"] += 1
        log.warning("EKF: reset at t=%.3f s", t0_s)

    @property
    def x(self) -> FloatArray:
        """State (12,), a copy."""
        return np.asarray(self._kf.x, dtype=np.float64).copy()

    @property
    def P(self) -> FloatArray:
        """Covariance (12, 12), a copy."""
        return np.asarray(self._kf.P, dtype=np.float64).copy()

    @property
    def position_e(self) -> FloatArray:
        """Fused UAV position (3,), metres, E."""
        return self.x[9:12]

    # -- propagation ---------------------------------------------------------------------
    def _propagate(self, t_s: float) -> None:
        """Predict from ``self.t_s`` to ``t_s`` with the held IMU sample (or coasting)."""
        dt_total = t_s - self.t_s
        if dt_total <= 0:
            return
        nz = self.noise
        imu_age = t_s - self._u_t_s
        coast = self._u is None or imu_age > nz.imu_timeout_s
        if coast and not self._coasting:
            log.warning(
                "EKF: no valid IMU sample for %.2f s (timeout %.2f s): coasting on "
                "unaccelerated flight, covariance growing",
                imu_age,
                nz.imu_timeout_s,
            )
        self._coasting = coast
        x, P = self.x, self.P
        if coast or self._u is None:
            R_e_b = rotation_from_euler(float(x[6]), float(x[7]), float(x[8]))
            u = np.concatenate([-R_e_b.T @ np.array([0.0, 0.0, _G0]), np.zeros(3)])
            q = nz.coast_psd
            self.counts["coast_steps"] += 1
        else:
            u, q = self._u, nz.q_psd
        # Capped so that a jump of the clock cannot stall the loop (coasting is linear anyway).
        n = min(max(1, math.ceil(dt_total / nz.max_step_s - 1e-9)), 250)
        dt = dt_total / n
        for _ in range(n):
            x_new, P_new = predict(x, P, u, dt, nz.imu_variance, q)
            if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(P_new))):
                self.counts["predict_nonfinite"] += 1
                self._rlog.warning(
                    "nonfinite", "EKF: prediction became non-finite; state kept, covariance grown"
                )
                P_new = P + np.diag(q * dt + 1e-9)
                x_new = x
            x, P = x_new, P_new
            x[0] = max(x[0], _V_MIN)
            for i in _ANGLE_STATES:
                x[i] = math.remainder(x[i], 2.0 * math.pi)
        self._kf.x, self._kf.P = x, P
        self.t_s = t_s

    def imu(self, t_s: float, specific_force_b: ArrayLike, gyro_b: ArrayLike) -> bool:
        """Feed one HIGHRES_IMU sample (autopilot time ``t_s``): predict to it, hold it.

        Returns False (counted, logged) for a non-finite sample or an out-of-order time.
        """
        f = _finite(specific_force_b, 3, "specific_force_b")
        w = _finite(gyro_b, 3, "gyro_b")
        if f is None or w is None or not math.isfinite(t_s):
            self.counts["imu_nonfinite"] += 1
            self._rlog.warning(
                "imu_nan",
                "EKF: IMU sample at t=%s has NaN/inf (f=%s, gyro=%s): ignored",
                t_s,
                specific_force_b,
                gyro_b,
            )
            return False
        if t_s < self.t_s:
            self.counts["imu_out_of_order"] += 1
            self._rlog.warning(
                "imu_order",
                "EKF: IMU sample at t=%.3f s is older than the filter (t=%.3f s): ignored",
                t_s,
                self.t_s,
            )
            return False
        self._propagate(t_s)
        self._u = np.concatenate([f, w])
        self._u_t_s = t_s
        if self._coasting:
            log.info("EKF: IMU back at t=%.3f s: coasting ended", t_s)
            self._coasting = False
        return True

    def predict_to(self, t_s: float) -> None:
        """Predict to ``t_s`` (no-op for a time at or before the filter's)."""
        if math.isfinite(t_s):
            self._propagate(t_s)

    # -- measurements --------------------------------------------------------------------
    def update_group(
        self,
        group: str,
        t_s: float,
        z: ArrayLike,
        R: ArrayLike | None = None,
        max_nis: float | None = None,
    ) -> UpdateOutcome:
        """Fuse one measurement group (a key of :data:`GROUPS`) stamped ``t_s``.

        ``R`` defaults to the group's diagonal of ``noise.measurement_variance``. With
        ``max_nis``, a measurement whose NIS exceeds it is rejected as ``dropped`` (counted,
        not logged: the caller says why; no recovery after repeated rejections): a gate for
        a source whose outliers are wrong data (a mismatched MV pose), not a drifted filter.
        """
        if group not in GROUPS:
            raise EkfInputError(f"unknown measurement group {group!r}; known: {sorted(GROUPS)}")
        idx = GROUPS[group]
        zz = _finite(z, len(idx), f"{group} measurement")
        if R is None:
            RR = np.diag(self.noise.measurement_variance[list(idx)])
        else:
            RR = np.asarray(R, dtype=np.float64)
            if RR.shape != (len(idx), len(idx)):
                raise EkfInputError(f"R for {group} must be {len(idx)}x{len(idx)}; got {RR.shape}")
        if zz is None or not math.isfinite(t_s) or not np.all(np.isfinite(RR)):
            return self._reject(group, "nonfinite", f"NaN/inf in z={z!r} or t={t_s} or R")
        lag = self.t_s - t_s
        if lag > self.noise.max_lag_s:
            return self._reject(
                group, "out_of_order", f"stamped t={t_s:.3f} s, {lag:.3f} s behind the filter"
            )
        if lag < 0:
            self._propagate(t_s)
            lag = 0.0
        lag = lag if group in _POSITION_GROUPS else 0.0
        x = self.x
        hx, H = measurement_model(group, x, lag)
        S = H @ self.P @ H.T + RR
        y = residual(zz, hx, group)
        try:
            nis = float(y @ np.linalg.solve(S, y))
        except np.linalg.LinAlgError:
            return self._reject(group, "singular", "innovation covariance is singular")
        if max_nis is not None and not nis <= max_nis:
            self.counts[f"{group}_dropped"] += 1
            why = f"NIS {nis:.1f} > {max_nis:.1f} (innovation {np.round(y, 2)})"
            return UpdateOutcome(group, False, f"dropped: {why}", nis)
        if not nis <= self._thresholds[group]:
            self._streak[group] += 1
            if self._streak[group] <= self.noise.max_consecutive_rejections:
                return self._reject(
                    group,
                    "gated",
                    f"NIS {nis:.1f} > {self._thresholds[group]:.1f} (innovation {y})",
                    nis,
                )
            log.warning(
                "EKF: %s gated out %d times in a row; accepting NIS %.1f to recover",
                group,
                self._streak[group] - 1,
                nis,
            )
            self.counts[f"{group}_forced"] += 1
        self._streak[group] = 0
        self._kf.update(
            zz,
            lambda _x: H,
            lambda _x: hx,
            R=RR,
            residual=lambda a, b: residual(a, b, group),
        )
        xk = np.asarray(self._kf.x, dtype=np.float64)
        if not (np.all(np.isfinite(xk)) and np.all(np.isfinite(self._kf.P))):
            self._kf.x, self._kf.P = x, self.P  # pragma: no cover (guarded by the checks)
            return self._reject(group, "nonfinite", "update produced NaN")
        for i in _ANGLE_STATES:
            xk[i] = math.remainder(xk[i], 2.0 * math.pi)
        xk[0] = max(xk[0], _V_MIN)
        self._kf.x = xk
        self.counts[f"{group}_accepted"] += 1
        return UpdateOutcome(group, True, "", nis)

    def _reject(self, group: str, kind: str, why: str, nis: float = math.nan) -> UpdateOutcome:
        self.counts[f"{group}_{kind}"] += 1
        self._rlog.warning(
            f"{group}_{kind}", "EKF: %s measurement rejected (%s): %s", group, kind, why
        )
        return UpdateOutcome(group, False, f"{kind}: {why}", nis)

    def mv(
        self,
        t_s: float,
        E_T_T: ArrayLike,
        C_T_T: ArrayLike,
        C_T_U: ArrayLike,
        n_matched: int,
    ) -> UpdateOutcome:
        """Fuse a machine-vision pose: the UAV CG in E (:func:`mv_position_e`) with the
        Table 11 covariance (x1000 below 6 matched corners, :func:`mv_covariance_e`)."""
        ET, CT, CU = (np.asarray(a, dtype=np.float64) for a in (E_T_T, C_T_T, C_T_U))
        if not all(a.shape == (4, 4) and np.all(np.isfinite(a)) for a in (ET, CT, CU)):
            return self._reject("mv", "nonfinite", "NaN/inf or bad shape in E_T_T/C_T_T/C_T_U")
        z = mv_position_e(ET, CT, CU)
        R = mv_covariance_e(ET, CT, n_matched, np.sqrt(self.noise.measurement_variance[12:15]))
        return self.update_group("mv", t_s, z, R)
