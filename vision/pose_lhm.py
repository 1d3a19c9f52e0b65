"""LHM pose estimation: orthogonal iteration on the object-space collinearity error.

Thesis 2.6.2, eq 19-22, after Lu, Hager and Mjolsness (2000), "Fast and globally convergent
pose estimation from video images". In the camera frame C of this project (x along the
optical axis) the line of sight of image point j is ``h_j = [f, u_j, v_j]`` and

    V_j = h_j h_j^T / (h_j^T h_j)                                     (eq 21)
    e_j = (I - V_j) (R p_j + t)                                       (eq 20)
    E(R, t) = sum_j ||e_j||^2                                         (eq 22)

Given R the optimal translation is linear in R,
``t(R) = (1/n) (I - mean_j V_j)^-1 sum_j (V_j - I) R p_j``, and the next rotation solves the
absolute-orientation problem between the model points ``p_j`` and their projections
``q_j = V_j (R p_j + t(R))`` on the lines of sight (one 3x3 SVD): the orthogonal iteration
(OI). Because ``q_j`` and ``t(R)`` are linear in R, the cross-covariance
``M = sum_j (q_j - q_mean)(p_j - p_mean)^T`` is ``vec(M) = G vec(R)`` with a 9x9 matrix G
built once per call, and ``E(R, t(R)) = vec(R)^T H vec(R)`` with a 9x9 H: an OI step is
one 9x9 product and one 3x3 SVD, with no per-point work.

What this implementation adds to the paper, each documented where it lives:

* OI converges globally but linearly. Once its step is below 0.01 rad (and from the start
  when warm-started) the remaining steps are Newton steps on the same E over SO(3) (exact
  Hessian, a 3x3 solve each: quadratic convergence, two steps from a warm start); a step
  that does not contract, or a Hessian that is not positive definite, hands back to OI.
  Same minimum, a few iterations instead of tens.
* Cold start: the weak-perspective rotation refined by POS iterations
  (``vision.pose_common.weak_perspective_pose``).
* Restarts: E has other local minima (with five or six points, or from a start half a turn
  away), and the mirror image of the pose has the same lines of sight. A solution with a
  point behind the camera or a large reprojection residual triggers restarts from the cold
  start and from rotations derived from the eigenvectors of H; the best is kept.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Iterator

import cv2
import numpy as np
from numpy.typing import ArrayLike

from vision.camera import PinholeCamera
from vision.geometry import FloatArray, rotation_from_euler
from vision.pose_common import (
    Initial,
    covariance_from_jacobian,
    det3,
    euler_321,
    initial_pose,
    insufficient,
    jacobian_at,
    prepare_correspondences,
    weak_perspective_pose,
)
from vision.pose_lhm_jit import lhm_sums
from vision.pose_result import PoseResult

__all__ = ["LHM_MIN_POINTS", "lhm_pose", "load_kernels"]

LHM_MIN_POINTS = 5
"""Minimum number of matched points for LHM (thesis 2.11.2)."""

_EYE3 = np.eye(3)
# Below this rotation step (rad) the orthogonal iteration hands over to Newton steps.
_NEWTON_SWITCH = 1e-2
# vec([e_k]x R) = _SKEW[k] @ vec(R) (row-major vec): the tangent directions of SO(3) at R.
_SKEW = np.stack([np.kron(np.cross(e, _EYE3).T, _EYE3) for e in _EYE3])  # (3, 9, 9)


def _outer_maps() -> FloatArray:
    """``vec(e_l e_k^T R) = M[3 l + k] @ vec(R)`` (9, 9, 9): the row k of R moved to row l.

    So ``(H vec(R)) . vec(e_l e_k^T R) = (Q R^T)[l, k]`` with ``Q = mat(H vec(R))``.
    """
    M = np.zeros((9, 9, 9))
    for l_, k, b in itertools.product(range(3), repeat=3):
        M[3 * l_ + k, 3 * l_ + b, 3 * k + b] = 1.0
    return M


# [J^T; vec(R)^T; vec(e_l e_k^T R)^T for the 9 (l, k)] = (_JR vec(R)).reshape(13, 9)
_JR = np.concatenate([_SKEW.reshape(27, 9), np.eye(9), _outer_maps().reshape(81, 9)])
_SQRT_HALF = float(np.sqrt(0.5))
_ZERO = 0.0


def _nearest_rotation(M: FloatArray) -> FloatArray:
    """The rotation maximising ``trace(R^T M)`` (absolute orientation, via one 3x3 SVD).

    ``cv2.SVDecomp`` is used: for 3x3 it is about 4x faster than ``np.linalg.svd``.
    """
    _, U, Vt = cv2.SVDecomp(M)
    R = U.dot(Vt)
    if det3(R) < 0.0:  # a reflection: flip the axis of the smallest singular value
        R -= 2.0 * np.outer(U[:, 2], Vt[2])
    rotation: FloatArray = R
    return rotation


class _LhmSystem:
    """The per-call sums of LHM: everything an iteration needs is a fixed small matrix.

    With the model points centred (``Pc``; E and the rotation update do not depend on the
    model origin) and vec(R) row-major (``R[d, b] -> 3 d + b``):

    * ``t'(R) = -mQ vec(R)``: the optimal translation of the centred model,
      ``mQ = (sum_j U_j)^-1 [sum_j U_j[e, d] Pc_j[b]]`` with ``U_j = I - V_j``;
    * ``vec(M) = G vec(R)``: the cross-covariance of the absolute-orientation step,
      ``M[c, a] = sum_j (V_j (R Pc_j + t'))[c] Pc_j[a]``;
    * ``E(R) = vec(R)^T H vec(R)``: the object-space error of eq 22 at ``t'(R)``.
    """

    def __init__(self, Pc: FloatArray, uv: FloatArray, f: float) -> None:
        # The lines of sight h_j (eq 19, C axes), the complements U_j = I - V_j of their
        # projections V_j = h_j h_j^T / |h_j|^2 (eq 21) and the sums over j of U_j times
        # Pc_j's products: one compiled loop over the points (vision.pose_lhm_jit).
        self.mQ, self.UP, self.KU, self.H = lhm_sums(Pc, uv, f)  # t'(R) = -mQ vec(R)
        self.Pc = Pc
        self._G: FloatArray | None = None

    @property
    def G(self) -> FloatArray:
        """vec(M) = G vec(R) (built on first use: warm starts often never need it)."""
        if self._G is None:
            # S[(c, a), e] = sum_j V_j[c, e] Pc_j[a] = -UP[c, (e, a)]
            S = self.UP.reshape(3, 3, 3).transpose(0, 2, 1).reshape(9, 3)
            # G = K + S Q with K = sum_j V_j[c, d] Pc_j[a] Pc_j[b] = kron(I, Pc^T Pc) - KU
            G = S.dot(self.mQ)
            G -= self.KU
            PtP = self.Pc.T.dot(self.Pc)
            G[0:3, 0:3] += PtP
            G[3:6, 3:6] += PtP
            G[6:9, 6:9] += PtP
            self._G = G
        return self._G

    def translation(self, R: FloatArray) -> FloatArray:
        """The optimal translation of the centred model for R (metres, CRF)."""
        t: FloatArray = -self.mQ.dot(R.reshape(9))
        return t

    def eigen_seeds(self) -> Iterator[FloatArray]:
        """Restart rotations: the nearest rotations to +-vec^-1 of the eigenvectors of H
        with the three least eigenvalues (where E is small whatever the constraint
        R in SO(3); the idea of Terzakis and Lourakis' SQPnP initialisation)."""
        _, vecs = np.linalg.eigh(self.H)
        for k in range(3):
            M = vecs[:, k].reshape(3, 3)
            yield _nearest_rotation(M)
            yield _nearest_rotation(-M)

    def energy(self, R: FloatArray) -> float:
        """The object-space error E of eq 22 (m^2) at R and its optimal translation."""
        r = R.reshape(9)
        return float(r.dot(self.H.dot(r)))

    def oi_step(self, R: FloatArray) -> FloatArray:
        """One orthogonal-iteration step (LHM): absolute orientation onto the sight lines."""
        return _nearest_rotation(self.G.dot(R.reshape(9)).reshape(3, 3))

    def newton_step(self, R: FloatArray) -> tuple[FloatArray, float] | None:
        """One Newton step of E on SO(3), ``R <- exp([w]x) R``: (R, |w|), or None when the
        Hessian is not positive definite (not near a minimum).

        With ``r = vec(R)``, ``J = [vec([e_k]x R)]_k`` and ``Q = mat(H r)``, half the
        gradient of ``E(exp([w]x) R)`` at ``w = 0`` is ``J^T H r`` and half its Hessian is
        ``J^T H J + sym(Q R^T) - trace(Q R^T) I`` (from ``[a]x [b]x = b a^T - (a.b) I``).
        The second term, dropped by Gauss-Newton, is what makes the convergence quadratic
        when E is not zero at the minimum (noisy pixels). Plain floats for the 3x3 algebra.
        """
        JR = _JR.dot(R.reshape(9)).reshape(13, 9)  # [J^T; r^T; vec(e_l e_k^T R)^T]
        # [J^T H J | J^T H r | -] and [r^T H J | E | vec(Q R^T)^T] (H is symmetric)
        (n00, n01, n02, g0, *_), (_, n11, n12, g1, *_), (_, _, n22, g2, *_), QRt = (
            JR[:4].dot(self.H).dot(JR.T).tolist()
        )
        a, b, c, d, e, f, g, h, i = QRt[4:]
        tr = a + e + i
        n00 += a - tr
        n11 += e - tr
        n22 += i - tr
        n01 += 0.5 * (b + d)
        n02 += 0.5 * (c + g)
        n12 += 0.5 * (f + h)
        # w = -N^-1 grad by the adjugate; Sylvester's criterion for N positive definite.
        c00 = n11 * n22 - n12 * n12
        c01 = n02 * n12 - n01 * n22
        c02 = n01 * n12 - n02 * n11
        det = n00 * c00 + n01 * c01 + n02 * c02
        if not (n00 > 0.0 and n00 * n11 - n01 * n01 > 0.0 and det > 0.0):
            return None
        c11 = n00 * n22 - n02 * n02
        c12 = n01 * n02 - n00 * n12
        c22 = n00 * n11 - n01 * n01
        k = -1.0 / det
        w0 = (c00 * g0 + c01 * g1 + c02 * g2) * k
        w1 = (c01 * g0 + c11 * g1 + c12 * g2) * k
        w2 = (c02 * g0 + c12 * g1 + c22 * g2) * k
        dR, _ = cv2.Rodrigues(np.array((w0, w1, w2)))  # exp([w]x)
        return dR.dot(R), math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)


class _Solution:
    """One LHM solution scored: cheirality, reprojection (eq 12) and its RMS residual."""

    def __init__(
        self, R: FloatArray, t_c: FloatArray, Pc: FloatArray, uv: FloatArray, f: float, conv: bool
    ) -> None:
        self.R, self.t_c, self.E = R, t_c, math.inf
        self.pc = Pc.dot(R.T) + t_c  # centred model in C (the same points as the TRF model)
        x = self.pc[:, 0]
        # 0 < x_j for every point (plain floats: cheaper than numpy for a few); NaN is behind
        self.front = all(map(_ZERO.__lt__, x.tolist()))
        self.converged = conv and self.front
        if self.front:
            self.k = f / x
            self.uv_hat = self.pc[:, 1:] * self.k[:, None]
            self.r_px = (uv - self.uv_hat).reshape(-1)
            self.residual = math.sqrt(float(self.r_px.dot(self.r_px)) / self.r_px.shape[0])
        else:
            self.residual = math.inf


def _minimise(
    system: _LhmSystem,
    R: FloatArray,
    max_iterations: int,
    tol: float,
    newton: bool,
    polish: bool = True,
) -> tuple[FloatArray, int, bool]:
    """Minimise eq 22 over R from ``R``: ``(R, iterations, converged)``.

    Orthogonal iteration converges globally but only linearly; once its rotation step is
    below ``_NEWTON_SWITCH`` (or from the start when ``newton``: a warm start) the
    remaining steps are Newton steps on the same objective. A Newton step that does not
    contract (larger than the previous one), or a Hessian that is not positive definite,
    hands back to orthogonal iteration. Converged: the rotation step (rad) is at most
    ``tol``, or the next Newton step predicted by quadratic convergence from the last two,
    ``step^3 / prev^2``, is. ``polish=False`` runs the plain orthogonal iteration of the
    paper throughout.
    """
    newton = newton and polish
    prev = np.inf
    for it in range(1, max_iterations + 1):
        if newton:
            out = system.newton_step(R)
            if out is None or out[1] > prev:
                newton, prev = False, np.inf
                continue
            R, step = out
            # Quadratic convergence: the next step is about step * (step / prev)^2.
            if step <= tol or (prev < np.inf and step * step * step <= tol * prev * prev):
                return R, it, True
            prev = step
        else:
            R_new = system.oi_step(R)
            d = (R_new - R).reshape(9)
            R = R_new
            step = math.sqrt(float(d.dot(d))) * _SQRT_HALF  # ~ the rotation angle of the step
            if step <= tol:
                return R, it, True
            if polish and step <= _NEWTON_SWITCH:
                newton, prev = True, np.inf
    return R, max_iterations, False


def lhm_pose(
    points_t: ArrayLike,
    pixels: ArrayLike,
    camera: PinholeCamera,
    initial: Initial = None,
    *,
    max_iterations: int = 50,
    tol: float = 1e-9,
    restart_px: float = 2.0,
    polish: bool = True,
) -> PoseResult:
    """Camera-to-tanker pose ``C_T_T`` by LHM (thesis eq 19-22, Lu-Hager-Mjolsness).

    Parameters
    ----------
    points_t : array_like, shape (N, 3), metres, TRF
        Model points ``T_P(j)``.
    pixels : array_like, shape (N, 2), pixels (col, row)
        Matched corners; rows with NaN (unmatched, as MNP marks them) are dropped, so the
        number of points may vary from frame to frame.
    camera : PinholeCamera
        Thesis eq 58 camera.
    initial : PoseResult or (R_c_t, t_c) or None
        Previous estimate. Its rotation starts the iteration (LHM's translation is a
        function of the rotation, so ``t_c`` is not used); None starts from the
        weak-perspective rotation refined by POS iterations
        (:func:`vision.pose_common.weak_perspective_pose`, deterministic).
    max_iterations : int
        Iteration limit per start.
    tol : float, rad
        Stop when the rotation step (or the next one, predicted) is at most ``tol``.
    restart_px : float, pixels
        A solution with a point behind the camera, or with an RMS reprojection residual above
        ``restart_px``, is taken for a wrong local minimum of eq 22 (or the mirror image of
        the pose, which has the same lines of sight); one that did not converge within
        ``max_iterations`` is suspect too. The iteration is then restarted from
        the weak-perspective rotation (if the first start was warm) and from six rotations
        derived from the eigenvectors of the quadratic form of E (see
        ``_LhmSystem.eigen_seeds``), and the best solution is kept: all points in front
        first, then the least object-space error E. With ``inf`` only a solution behind
        the camera triggers the restarts.
    polish : bool
        Speed up the linear convergence of the orthogonal iteration with Newton steps on
        the same E (see the module docstring): the same minimum in a few iterations. A
        warm start begins with them. False runs the paper's plain orthogonal iteration
        (it may need hundreds of iterations to reach ``tol``).

    Returns
    -------
    PoseResult
        ``R_c_t``, ``t_c`` (metres, CRF), iterations (summed over the starts), RMS
        reprojection residual (pixels, over the 2N coordinates) and the 6x6 covariance of
        ``[x, y, z, psi, theta, phi]`` (``vision.pose_common``; computed when
        ``covariance`` is first read). ``converged`` is False when
        the iteration limit was hit or a point lies behind the camera (then the covariance is
        NaN). Coplanar model points are fine for LHM. With fewer than 5 points the previous
        estimate is returned flagged ``updated=False``.

    Raises
    ------
    InsufficientPointsError
        Fewer than 5 matched points and no ``initial``.
    PoseInputError
        Malformed input (shapes, NaN model points, duplicate or collinear model points).
    """
    method = "lhm_pose"
    if max_iterations < 1:
        raise ValueError(f"{method}: max_iterations must be >= 1; got {max_iterations}")
    if not tol > 0:
        raise ValueError(f"{method}: tol must be > 0; got {tol}")
    if not restart_px > 0:
        raise ValueError(f"{method}: restart_px must be > 0; got {restart_px}")
    P, uv, pbar, Pc, _ = prepare_correspondences(points_t, pixels, camera, method, LHM_MIN_POINTS)
    n = P.shape[0]
    if n < LHM_MIN_POINTS:
        return insufficient(initial, n, LHM_MIN_POINTS, method)
    prior = initial_pose(initial, method)
    f = camera.f
    system = _LhmSystem(Pc, uv, f)

    # First start: the previous rotation (warm) or the weak-perspective one (cold).
    R0 = prior[0] if prior is not None else weak_perspective_pose(Pc, uv, f)[0]
    R, total, conv = _minimise(system, R0, max_iterations, tol, prior is not None, polish)
    best = _Solution(R, system.translation(R), Pc, uv, f, conv)
    if not (best.converged and best.residual <= restart_px):
        # A wrong local minimum, the mirror image or a start in a flat region where the
        # iteration crawls: try every restart, keep the best.
        best.E = system.energy(R)
        restarts = [weak_perspective_pose(Pc, uv, f)[0]] if prior is not None else []
        for R0 in itertools.chain(restarts, system.eigen_seeds()):
            R, its, conv = _minimise(system, R0, max_iterations, tol, False, polish)
            total += its
            cand = _Solution(R, system.translation(R), Pc, uv, f, conv)
            cand.E = system.energy(R)
            if (not cand.front, cand.E) < (not best.front, best.E):
                best = cand
    R = best.R
    t = best.t_c - R.dot(pbar)  # back from the centred model to the TRF origin
    if not best.front:
        return PoseResult(R, t, total, math.nan, np.full((6, 6), np.nan), True, False, n)

    def covariance() -> FloatArray:
        """Eq 18 at the solution and the covariance of X: computed when first read (a caller
        that drops this estimate, e.g. for an outlier rematch, never pays for it)."""
        psi, theta, _ = euler_321(R)
        A = jacobian_at(best.pc - t, best.uv_hat * (1.0 / f), best.k, psi, theta)
        return covariance_from_jacobian(A, best.r_px, rWr=best.residual**2 * (2 * n))

    return PoseResult(R, t, total, best.residual, covariance, True, best.converged, n)


@functools.cache  # once a process: every chain built calls it
def load_kernels() -> None:
    """Compile LHM's kernel (:mod:`vision.pose_lhm_jit`), or load it from numba's cache,
    now rather than in the first frame (see :func:`vision.corners.load_kernels`): one
    solve of a synthetic view of six points."""
    points = np.array(
        [[0, 0, 0], [4, 1, 0], [1, 5, 0], [-3, 2, 1], [2, -4, 1], [-1, -2, 3]], dtype=np.float64
    )
    camera = PinholeCamera(500.0, 640, 480)
    R, t = rotation_from_euler(0.1, -0.2, 0.05), np.array([30.0, 0.5, -1.0])
    pixels = camera.project(points @ R.T + t)
    if not lhm_pose(points, pixels, camera, (R, t)).converged:  # pragma: no cover
        raise RuntimeError("load_kernels: LHM did not converge on its synthetic view")
