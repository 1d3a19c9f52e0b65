"""The per-call sums of LHM (thesis eq 19-22), compiled: :func:`lhm_sums`.

:class:`vision.pose_lhm._LhmSystem` needs, for the centred model points ``Pc_j`` and their
lines of sight ``h_j = (f, u_j, v_j)``, the sums over j of ``U_j = I - h_j h_j^T / |h_j|^2``
times products of ``Pc_j``'s coordinates, and two small products of them. numpy builds
them with about 15 calls on (n, 9) arrays; here they are one loop over the points
(the pose is solved up to a dozen times a frame, so this is per-frame cost). The sums are
the same to rounding (another order of additions).
"""

from __future__ import annotations

import numpy as np

from vision.jit import compiled

__all__ = ["lhm_sums"]


@compiled
def lhm_sums(
    Pc: np.ndarray, uv: np.ndarray, f: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(mQ, UP, KU, H)`` of LHM for centred points ``Pc`` (n, 3) and image points ``uv``
    (n, 2) from the principal point, focal length ``f`` (pixels); ``sum_j U_j`` must be
    invertible (two distinct lines of sight do).

    With row-major vec(R) (``R[d, b] -> 3 d + b``):

    * ``UP[e, 3 d + b] = sum_j U_j[e, d] Pc_j[b]`` (3, 9);
    * ``KU[3 c + a, 3 d + b] = sum_j U_j[c, d] Pc_j[a] Pc_j[b]`` (9, 9);
    * ``mQ = (sum_j U_j)^-1 UP`` (3, 9): ``t'(R) = -mQ vec(R)``;
    * ``H = KU - UP^T mQ`` (9, 9): ``E(R) = vec(R)^T H vec(R)``.
    """
    n = Pc.shape[0]
    UP = np.zeros((3, 9))
    KU = np.zeros((9, 9))
    S = np.zeros((3, 3))
    U = np.empty((3, 3))
    h = np.empty(3)
    for j in range(n):
        h[0], h[1], h[2] = f, uv[j, 0], uv[j, 1]
        hh = h[0] * h[0] + h[1] * h[1] + h[2] * h[2]
        for c in range(3):
            for d in range(3):
                U[c, d] = (1.0 if c == d else 0.0) - h[c] * h[d] / hh
                S[c, d] += U[c, d]
        for e in range(3):
            for d in range(3):
                for b in range(3):
                    UP[e, 3 * d + b] += U[e, d] * Pc[j, b]
        for c in range(3):
            for a in range(3):
                for d in range(3):
                    ucd = U[c, d] * Pc[j, a]
                    for b in range(3):
                        KU[3 * c + a, 3 * d + b] += ucd * Pc[j, b]
    # (sum_j U_j)^-1 by the adjugate: the sum is symmetric positive definite for two or
    # more distinct lines of sight; otherwise NaN (the iteration then does not converge)
    c00 = S[1, 1] * S[2, 2] - S[1, 2] * S[2, 1]
    c01 = S[0, 2] * S[2, 1] - S[0, 1] * S[2, 2]
    c02 = S[0, 1] * S[1, 2] - S[0, 2] * S[1, 1]
    det = S[0, 0] * c00 + S[1, 0] * c01 + S[2, 0] * c02
    Tf = np.full((3, 3), np.nan)
    if det > 1e-12 * (S[0, 0] + S[1, 1] + S[2, 2]) ** 3:
        Tf[0, 0], Tf[0, 1], Tf[0, 2] = c00, c01, c02
        Tf[1, 0] = S[1, 2] * S[2, 0] - S[1, 0] * S[2, 2]
        Tf[1, 1] = S[0, 0] * S[2, 2] - S[0, 2] * S[2, 0]
        Tf[1, 2] = S[0, 2] * S[1, 0] - S[0, 0] * S[1, 2]
        Tf[2, 0] = S[1, 0] * S[2, 1] - S[1, 1] * S[2, 0]
        Tf[2, 1] = S[0, 1] * S[2, 0] - S[0, 0] * S[2, 1]
        Tf[2, 2] = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        Tf /= det
    mQ = Tf @ UP
    H = KU - UP.T @ mQ
    return mQ, UP, KU, H
