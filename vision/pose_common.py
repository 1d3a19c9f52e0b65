"""Helpers shared by the pose estimators of thesis 2.6 (GLSDC, LHM).

* Input checks (:func:`prepare_correspondences`): shapes, NaN rows (unmatched corners, as
  MNP marks them) dropped, duplicate / collinear model points rejected.
* The pose vector of thesis eq 11, ``X = [x, y, z, psi, theta, phi]`` of ``C_T_T``:
  ``(x, y, z) = t_c`` is the tanker origin in the camera frame (metres, CRF, x along the
  optical axis) and ``(psi, theta, phi)`` are the aerospace 3-2-1 Euler angles of the
  tanker frame T relative to the camera frame C, so that
  ``R_c_t = rotation_from_euler(psi, theta, phi)`` (``vision.geometry``).
* Reprojection (eq 12-13), its analytic Jacobian (eq 18) and the covariance
  ``sigma^2 (A^T W A)^-1`` of X, with ``sigma^2`` the residual variance factor.
* The closed-form weak-perspective (POS) start used by both estimators' cold starts.
* Plain-float versions of ``vision.geometry``'s Euler conversions (same conventions,
  tested equal) for the per-frame paths, where the numpy-scalar versions cost several us.
"""

from __future__ import annotations

import math
import operator
from typing import Any, NamedTuple

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision.camera import PinholeCamera
from vision.geometry import FloatArray, euler_from_rotation, rotation_from_euler
from vision.pose_result import InsufficientPointsError, PoseResult

__all__ = [
    "Correspondences",
    "Initial",
    "PoseInputError",
    "covariance_from_jacobian",
    "det3",
    "euler_321",
    "initial_pose",
    "insufficient",
    "jacobian_at",
    "ones_row",
    "pose_from_vector",
    "pose_vector",
    "prepare_correspondences",
    "reprojection_jacobian",
    "reprojection_uv",
    "rms_residual",
    "rotation_321",
    "weak_perspective_pose",
]

Initial = PoseResult | tuple[ArrayLike, ArrayLike] | None
"""A previous estimate: a :class:`PoseResult`, a tuple ``(R_c_t, t_c)``, or None."""

# Two model points closer than this (metres) are treated as the same point.
_DUPLICATE_M = 1e-9
# Relative singular-value threshold for collinear / coplanar point sets (eigenvalue ratios of
# the scatter matrix are compared with its square).
_RANK_TOL = 1e-6
_EYE3 = np.eye(3)
_EYE2 = np.eye(2)
_ONES3 = np.ones(3)
_GENERIC_DIRECTION = np.array([0.5773502691896258, 0.6405126152203485, 0.5066618865936341])
_GENERIC_DIRECTION /= np.linalg.norm(_GENERIC_DIRECTION)


_ONES64 = np.ones(64)


def ones_row(n: int) -> FloatArray:
    """``np.ones(n)`` without the allocation for the usual few points (read-only use)."""
    return _ONES64[:n] if n <= 64 else np.ones(n)


class PoseInputError(ValueError):
    """Malformed pose-estimation input; the message carries the offending value."""


class Correspondences(NamedTuple):
    """Checked correspondences (the matched rows only)."""

    points: FloatArray
    """(M, 3) metres, TRF: model points of the matched rows."""
    uv: FloatArray
    """(M, 2) pixels from the principal point: image coordinates (u, v) of eq 58."""
    centroid: FloatArray
    """(3,) metres, TRF: mean of ``points``."""
    centred: FloatArray
    """(M, 3) metres: ``points - centroid``."""
    planar: bool
    """True when the model points are coplanar (rank 2 after centring)."""


def prepare_correspondences(
    points_t: ArrayLike, pixels: ArrayLike, camera: PinholeCamera, method: str, minimum: int
) -> Correspondences:
    """Check the correspondences and drop the unmatched rows.

    Parameters
    ----------
    points_t : array_like, shape (N, 3), metres, TRF
        Model points ``T_P(j)``; must be finite.
    pixels : array_like, shape (N, 2), pixels (col, row)
        Detected corners; a row with a NaN marks an unmatched corner and is dropped.
    camera : PinholeCamera
    method : str
        Estimator name, used in error messages.
    minimum : int
        The estimator's minimum number of points; with fewer matched rows the degeneracy
        checks are skipped (the estimator falls back on its previous estimate instead).

    Returns
    -------
    Correspondences
        The matched rows (M of them), centred copies and the planarity flag.

    Raises
    ------
    PoseInputError
        Wrong shapes, mismatched N, non-finite model points, infinite pixels, duplicate
        model points, or a collinear point set (pose undetermined).
    """
    if not isinstance(camera, PinholeCamera):
        raise PoseInputError(f"{method}: camera must be a PinholeCamera; got {type(camera)}")
    P = np.asarray(points_t, dtype=np.float64)
    px = np.asarray(pixels, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise PoseInputError(f"{method}: points_t must have shape (N, 3); got {P.shape}")
    if px.ndim != 2 or px.shape[1] != 2:
        raise PoseInputError(f"{method}: pixels must have shape (N, 2); got {px.shape}")
    if P.shape[0] != px.shape[0]:
        raise PoseInputError(
            f"{method}: points_t and pixels need the same N; got {P.shape[0]} and {px.shape[0]}"
        )
    flat = px.ravel()
    keep: NDArray[np.bool_] | None = None
    if not math.isfinite(float(flat.dot(flat))):  # some NaN (unmatched) or infinite pixels
        keep = np.asarray(~np.isnan(px).any(axis=1), dtype=np.bool_)
    # The model side (the matched model points, their centring and checks) is the same for
    # the same matched rows of the same model: the chain solves many times a frame with
    # one model (each outlier dropped, each start and pass), so it is kept.
    # the minimum is part of it: below it the duplicate and collinear checks are skipped
    key = (P.tobytes(), None if keep is None else keep.tobytes(), minimum)
    model = _MODELS.get(key)
    if model is None:
        model = _checked_model(P, keep, minimum, method)
        if len(_MODELS) >= _MODELS_MAX:
            _MODELS.clear()
        _MODELS[key] = model
    if keep is not None:
        if np.isinf(px).any():
            bad = np.flatnonzero(np.isinf(px).any(axis=1))
            raise PoseInputError(f"{method}: pixels has infinite rows {bad.tolist()}: {px[bad]}")
        px = px[keep]
    uv = px - np.array([camera.cx, camera.cy])
    return Correspondences(model[0], uv, *model[1:])


_MODELS: dict[tuple[bytes, bytes | None, int], tuple[FloatArray, FloatArray, FloatArray, bool]] = {}
_MODELS_MAX = 512  # matched subsets kept (a few dozen a flight phase), then started again


def _checked_model(
    P: FloatArray, keep: NDArray[np.bool_] | None, minimum: int, method: str
) -> tuple[FloatArray, FloatArray, FloatArray, bool]:
    """The model side of :func:`prepare_correspondences`: ``(points, centroid, centred,
    planar)`` of the rows ``keep`` (all for None) of ``P``, read-only; raises for
    non-finite, duplicate or collinear model points."""
    # Projections onto a generic direction: finite iff the points are (the cheap test first;
    # the slow one names rows), and their sorted gaps screen for duplicates below.
    proj = P.dot(_GENERIC_DIRECTION).tolist()
    if not math.isfinite(sum(proj)):
        bad = np.flatnonzero(~np.isfinite(P).all(axis=1))
        raise PoseInputError(f"{method}: points_t has non-finite rows {bad.tolist()}: {P[bad]}")
    if keep is not None:
        P = P[keep]
        proj = P.dot(_GENERIC_DIRECTION).tolist()
    else:
        P = P.copy()  # the caller's array may change; the kept one must not
    n = P.shape[0]
    if n < minimum or n < 3:
        centroid = P.mean(axis=0) if n else np.zeros(3)
        return _read_only(P, centroid, P - centroid, False)
    # Duplicates: two points within _DUPLICATE_M project onto a unit direction within it,
    # so only a small gap between sorted projections calls for the pairwise check.
    proj.sort()  # plain floats: cheaper than numpy's calls for a few points
    if min(map(operator.sub, proj[1:], proj[:-1])) <= _DUPLICATE_M:
        diff = P[:, None, :] - P[None, :, :]
        d2 = (diff * diff).dot(_ONES3)
        d2.flat[:: n + 1] = np.inf
        i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
        if d2[i, j] <= _DUPLICATE_M**2:
            raise PoseInputError(
                f"{method}: duplicate model points: rows {min(i, j)} and {max(i, j)} "
                f"(of the matched rows) are both at {P[i]}"
            )
    centroid = ones_row(n).dot(P)  # the mean (a dot is cheaper than a reduction)
    centroid *= 1.0 / n
    Pc = P - centroid
    lam2, lam3 = _scatter_ratios(Pc.T.dot(Pc))
    if lam2 <= _RANK_TOL**2:
        raise PoseInputError(
            f"{method}: the {n} matched model points are collinear (second/first scatter "
            f"eigenvalue ratio {lam2:.3g}); the rotation about their line is undetermined: "
            f"{P.tolist()}"
        )
    return _read_only(P, centroid, Pc, lam3 <= _RANK_TOL**2)


def _read_only(
    P: FloatArray, centroid: FloatArray, Pc: FloatArray, planar: bool
) -> tuple[FloatArray, FloatArray, FloatArray, bool]:
    for a in (P, centroid, Pc):
        a.flags.writeable = False
    return P, centroid, Pc, planar


def det3(M: NDArray[np.floating[Any]]) -> float:
    """Determinant of a 3x3 matrix in plain floats (much cheaper than ``np.linalg.det``)."""
    a = M.tolist()
    return float(
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    )


def _scatter_ratios(S: FloatArray) -> tuple[float, float]:
    """Approximate ``lambda_2 / lambda_1`` and ``lambda_3 / lambda_1`` of a 3x3 scatter matrix.

    From its invariants (trace, sum of principal 2x2 minors, determinant): cheap and exact
    enough to detect rank deficiency. Returns (0, 0) for an all-zero matrix.
    """
    a = S.tolist()
    tr = a[0][0] + a[1][1] + a[2][2]
    if tr <= 0.0:
        return 0.0, 0.0
    m2 = (
        a[0][0] * a[1][1]
        - a[0][1] * a[1][0]
        + a[0][0] * a[2][2]
        - a[0][2] * a[2][0]
        + a[1][1] * a[2][2]
        - a[1][2] * a[2][1]
    )
    det = (
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    )
    # m2 ~ l1 l2 and det = l1 l2 l3 when l1 >= l2 >= l3.
    lam2 = max(m2, 0.0) / (tr * tr)
    lam3 = max(det, 0.0) / (tr * max(m2, 1e-300))
    return lam2, lam3


def initial_pose(initial: Initial, method: str) -> tuple[FloatArray, FloatArray] | None:
    """``(R_c_t, t_c)`` from ``initial`` (None, a PoseResult or a tuple), checked."""
    if initial is None:
        return None
    R_raw: ArrayLike
    t_raw: ArrayLike
    if isinstance(initial, PoseResult):
        R_raw, t_raw = initial.R_c_t, initial.t_c
    elif isinstance(initial, tuple) and len(initial) == 2:
        R_raw, t_raw = initial
    else:
        raise PoseInputError(
            f"{method}: initial must be None, a PoseResult or (R_c_t, t_c); got {initial!r}"
        )
    R = np.asarray(R_raw, dtype=np.float64)
    t = np.asarray(t_raw, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise PoseInputError(
            f"{method}: initial needs R_c_t (3, 3) and t_c (3,); got {R.shape} and {t.shape}"
        )
    (a, b, c), (d, e, g), (h, i, j) = R.tolist()
    x, y, z = t.tolist()
    # |R^T R - I| over one triangle (R^T R is symmetric); NaN propagates into err.
    d0, d4, d8 = (
        a * a + d * d + h * h - 1.0,
        b * b + e * e + i * i - 1.0,
        c * c + g * g + j * j - 1.0,
    )
    d1, d2, d5 = a * b + d * e + h * i, a * c + d * g + h * j, b * c + e * g + i * j
    err = math.sqrt(d0 * d0 + d4 * d4 + d8 * d8 + d1 * d1 + d2 * d2 + d5 * d5)
    if not (math.isfinite(err) and math.isfinite(x + y + z)):
        raise PoseInputError(f"{method}: initial pose is not finite: R={R}, t={t}")
    det = a * (e * j - g * i) - b * (d * j - g * h) + c * (d * i - e * h)
    if err > 1e-6 or det < 0:
        raise PoseInputError(
            f"{method}: initial R_c_t is not a rotation (|R^T R - I| = {err:.3g}, det = {det:.3g})"
        )
    return R, t


def insufficient(initial: Initial, n: int, minimum: int, method: str) -> PoseResult:
    """Thesis 2.10.4: fewer than ``minimum`` points, return the previous estimate flagged.

    Raises
    ------
    InsufficientPointsError
        When there is no previous estimate to return.
    """
    if isinstance(initial, PoseResult):
        return initial.stale()
    prior = initial_pose(initial, method)
    if prior is None:
        raise InsufficientPointsError(
            f"{method} needs at least {minimum} matched points; got {n} and no previous estimate"
        )
    R, t = prior
    return PoseResult(R, t, 0, float("nan"), updated=False, converged=False, n_points=0)


# The per-frame estimators call these by their historical names.
euler_321 = euler_from_rotation
rotation_321 = rotation_from_euler


def pose_vector(R_c_t: ArrayLike, t_c: ArrayLike) -> FloatArray:
    """Eq 11: ``X = [x, y, z, psi, theta, phi]`` from ``R_c_t`` and ``t_c`` (m, rad)."""
    R = np.asarray(R_c_t, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"rotation must be 3x3; got shape {R.shape}")
    x, y, z = np.asarray(t_c, dtype=np.float64).reshape(3).tolist()
    return np.array([x, y, z, *euler_321(R)])


def pose_from_vector(X: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`pose_vector`: ``(R_c_t, t_c)`` from ``X`` of eq 11."""
    x = np.asarray(X, dtype=np.float64).reshape(6)
    psi, theta, phi = x[3:].tolist()
    return rotation_321(psi, theta, phi), x[:3].copy()


def reprojection_uv(R_c_t: FloatArray, t_c: FloatArray, points: FloatArray, f: float) -> FloatArray:
    """Eq 12: image coordinates ``(N, 2)`` (u, v) of model points ``(N, 3)`` (TRF)."""
    pc = points @ R_c_t.T + t_c
    return np.asarray(f * pc[:, 1:] / pc[:, :1], dtype=np.float64)


def rms_residual(uv_hat: FloatArray, uv: FloatArray) -> float:
    """RMS reprojection error (pixels) over the 2N image coordinates."""
    return float(np.sqrt(np.mean((uv_hat - uv) ** 2)))


def reprojection_jacobian(X: FloatArray, points: FloatArray, f: float) -> FloatArray:
    """Eq 18: ``A = dG/dX``, shape (2N, 6), rows ordered ``u_1, v_1, ..., u_N, v_N`` (eq 13).

    ``X`` is the eq 11 vector (see the module docstring); ``points`` (N, 3) metres, TRF.
    """
    R, t = pose_from_vector(X)
    w = points @ R.T
    pc = w + t
    k = f / pc[:, 0]
    return jacobian_at(w, pc[:, 1:] * (k / f)[:, None], k, float(X[3]), float(X[4]))


# The constant columns of eq 18 (d(u, v)/d(y, z) before the f/x factor), for up to 64 points.
_A_TEMPLATE = np.zeros((64, 2, 6))
_A_TEMPLATE[:, :, 1:3] = np.eye(2)


def jacobian_at(
    w: FloatArray, yz_x: FloatArray, k: FloatArray, psi: float, theta: float
) -> FloatArray:
    """Eq 18 at a pose given its parts: ``A`` (2N, 6), rows ``u_1, v_1, ..., u_N, v_N``.

    Parameters
    ----------
    w : ndarray, shape (N, 3), metres, CRF
        Rotated model points ``R p`` (``p_c = w + t``).
    yz_x : ndarray, shape (N, 2)
        ``(y / x, z / x)`` of ``p_c`` (the normalised image coordinates).
    k : ndarray, shape (N,), pixels / metre
        ``f / x`` of ``p_c``.
    psi, theta : float, rad
        Yaw and pitch of X (eq 11).

    Notes
    -----
    With ``R = Rz(psi) Ry(theta) Rx(phi)`` the angle derivatives of ``w`` are ``a_k x w``
    with the axes ``a_psi = e_z``, ``a_theta = Rz e_y`` and ``a_phi = Rz Ry e_x``, so
    ``du/d(angle_k) = (w x grad_u) . a_k`` with ``grad_u = (f/x) (e_y - (y/x) e_x)`` and
    ``grad_v = (f/x) (e_z - (z/x) e_x)`` (eq 12); the translation columns are the grads.
    """
    cps, sps = math.cos(psi), math.sin(psi)
    cth, sth = math.cos(theta), math.sin(theta)
    # (w x e) . a = w . (e x a): the columns e_m x a_k, m = (y, z, x), k = (psi, theta, phi),
    # with a_psi = (0, 0, 1), a_theta = (-s_psi, c_psi, 0), a_phi = c_theta (c_psi, s_psi, 0)
    # + (0, 0, -s_theta).
    px_, py_, pz_ = cps * cth, sps * cth, -sth
    M = np.array(
        [
            [1.0, 0.0, pz_, 0.0, -cps, -py_, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, -sps, px_, -1.0, 0.0, -pz_],
            [0.0, sps, -px_, 0.0, 0.0, 0.0, 0.0, cps, py_],
        ]
    )
    n = w.shape[0]
    c = w.dot(M).reshape(n, 3, 3)  # c[:, m, k] = (w x e_m) . a_k
    if n <= _A_TEMPLATE.shape[0]:
        A = _A_TEMPLATE[:n].copy()
    else:
        A = np.empty((n, 2, 6))
        A[:, :, 1:3] = _EYE2
    np.negative(yz_x, out=A[:, :, 0])
    # (w x grad) / (f/x) = w x e_{y,z} - (y/x, z/x) (w x e_x)
    np.subtract(c[:, :2], yz_x[:, :, None] * c[:, 2:], out=A[:, :, 3:])
    A *= k[:, None, None]
    return A.reshape(2 * n, 6)


def weak_perspective_pose(
    Pc: FloatArray, uv: FloatArray, f: float, steps: int = 5
) -> tuple[FloatArray, FloatArray]:
    """Closed-form cold start: weak-perspective pose refined by POS iterations.

    Under weak (scaled-orthographic) perspective about the model centroid,
    ``uv_j (1 + eps_j) - mean = B Pc_j`` with ``B = s [r_y; r_z]``, the last two rows of
    ``R_c_t`` scaled by ``s = f / x0`` (x0 the depth of the centroid) and ``eps_j = 0``. B is
    the least-squares fit (minimum norm for a planar target), its rows are orthonormalised
    (the polar factor of B) and ``r_x = r_y x r_z`` completes the rotation. The perspective
    corrections ``eps_j = r_x . Pc_j / x0`` are then put back and B refitted, ``steps``
    times in all (DeMenthon and Davis' POSIT idea). Deterministic; no random restarts.

    Parameters
    ----------
    Pc : ndarray, shape (N, 3), metres
        Model points minus their centroid (TRF axes).
    uv : ndarray, shape (N, 2), pixels from the principal point
    f : float, pixels
    steps : int
        Number of fits (1 = plain weak perspective).

    Returns
    -------
    R_c_t : ndarray, shape (3, 3)
    centroid_c : ndarray, shape (3,), metres, CRF
        The model centroid in the camera frame (so ``t_c = centroid_c - R_c_t @ centroid``).
    """
    _, Pinv = cv2.invert(Pc, flags=cv2.DECOMP_SVD)  # (3, N) pseudo-inverse
    # Pinv maps a constant column to zero (the rows of Pc sum to zero), so the fit of B
    # needs no mean subtraction: Pinv (w - mean) = Pinv w.
    R = np.empty((3, 3))
    w = fitted = uv
    s = 1.0
    for _ in range(steps):
        sv, U, Vt = cv2.SVDecomp(Pinv.dot(w))  # B^T (3, 2) = U S Vt
        ryz = U.dot(Vt).T  # rows r_y, r_z: the polar factor
        R[1:] = ryz
        (ay, by, cy), (az, bz, cz) = ryz.tolist()
        rx = (by * cz - cy * bz, cy * az - ay * cz, ay * bz - by * az)  # r_y x r_z
        R[0] = rx
        fitted = w
        (s1,), (s2,) = sv.tolist()
        s = 0.5 * (s1 + s2)
        q = s / f
        scale = Pc.dot(np.array((rx[0] * q, rx[1] * q, rx[2] * q)))
        scale += 1.0
        if not (s > 0.0 and min(scale.tolist()) > 0.0):
            break  # perspective correction out of its range: keep the last fit
        w = uv * scale[:, None]
    mu, mv = (ones_row(fitted.shape[0]).dot(fitted) * (1.0 / fitted.shape[0])).tolist()
    x0 = f / s if s > 0.0 else f
    return R, np.array([x0, mu * x0 / f, mv * x0 / f])


def covariance_from_jacobian(
    A: FloatArray, r: FloatArray, W: FloatArray | None = None, rWr: float | None = None
) -> FloatArray:
    """Covariance of X, ``sigma^2 (A^T W A)^-1`` (6, 6), m^2 and rad^2.

    ``sigma^2 = r^T W r / (2N - 6)`` is the a-posteriori variance factor from the
    reprojection residual ``r`` (2N,) (degrees-of-freedom corrected). ``W`` is the weight of
    eq 16 as a (2N,) diagonal or a (2N, 2N) matrix (None: identity). With exactly 2N = 6
    there is no redundancy and the result is NaN; a singular normal matrix gives NaN too.
    ``rWr`` may pass ``r^T W r`` when the caller has it already.
    """
    m = A.shape[0]
    if W is None:
        N = A.T.dot(A)
        rWr = float(r.dot(r)) if rWr is None else rWr
    elif W.ndim == 1:
        N = (A.T * W) @ A
        rWr = float(r @ (W * r))
    else:
        N = A.T @ W @ A
        rWr = float(r @ W @ r)
    dof = m - 6
    if dof <= 0:
        return np.full((6, 6), np.nan)
    ok, Ninv = cv2.invert(N, flags=cv2.DECOMP_CHOLESKY)  # fails unless positive definite
    if not ok:
        return np.full((6, 6), np.nan)
    cov = Ninv + Ninv.T  # symmetric to the last bit
    cov *= 0.5 * rWr / dof
    return np.asarray(cov, dtype=np.float64)
