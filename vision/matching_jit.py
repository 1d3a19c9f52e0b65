"""MNP's gated cost matrix and selection (thesis 2.5.1, eq 9), compiled.

:func:`gated_sq` is the squared ``Err`` matrix of :func:`vision.matching.gated_distance_matrix`
and :func:`mnp_index` MNP's mutual-nearest selection on it
(:func:`vision.matching.mutual_nearest_point`): loops over the n x m pairs instead of some
40 numpy calls on (n, m) arrays, the chain's matching cost (two to a dozen matchings a
frame). The arithmetic is numpy's, operation for operation, so the matrix is the same bit
for bit.
"""

from __future__ import annotations

import numpy as np

from vision.jit import compiled

__all__ = ["gated_sq", "mnp_index"]


@compiled
def gated_sq(det: np.ndarray, proj: np.ndarray, r: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Squared weighted normalized distances (n, m), inf outside the hypercube gate.

    ``det`` (m, k) and ``proj`` (n, k), k = 2 (u, v) or 4 (u, v, area, hue); ``r`` and
    ``w`` the 4 gate half-widths and weights. u and v are scaled by ``1 / r`` and gated at
    1 (Chebyshev); area by ``|delta| <= r[2]`` and hue circularly by ``r[3]``, each gate
    on when finite (area) or below 0.5 (hue) or weighted. A row with a NaN is outside."""
    m, k = det.shape
    n = proj.shape[0]
    su, sv = 1.0 / r[0], 1.0 / r[1]
    use_a = k == 4 and (r[2] < np.inf or w[2] != 0.0)
    use_h = k == 4 and (r[3] < 0.5 or w[3] != 0.0)
    bad_d = np.zeros(m, np.bool_)
    for j in range(m):
        for c in range(k):
            if not np.isfinite(det[j, c]):
                bad_d[j] = True
    out = np.empty((n, m))
    for i in range(n):
        bad_p = False
        for c in range(k):
            if not np.isfinite(proj[i, c]):
                bad_p = True
        pu = (0.0 if bad_p else proj[i, 0]) * su
        pv = (0.0 if bad_p else proj[i, 1]) * sv
        for j in range(m):
            if bad_p or bad_d[j]:
                out[i, j] = np.inf
                continue
            du = pu - det[j, 0] * su
            dv = pv - det[j, 1] * sv
            uu, vv = du * du, dv * dv
            outside = max(uu, vv) > 1.0
            sq = uu if w[0] == 1.0 else uu * w[0]
            sq += vv if w[1] == 1.0 else vv * w[1]
            if use_a:
                a = abs(proj[i, 2] - det[j, 2])
                outside |= a > r[2]
                if w[2] != 0.0:
                    q = a / r[2]
                    sq += w[2] * (q * q)
            if use_h:
                h = abs(abs(proj[i, 3] % 1.0 - det[j, 3] % 1.0) - 0.5)  # 0.5 - circular diff
                outside |= h < 0.5 - r[3]
                if w[3] != 0.0:
                    q = (0.5 - h) / r[3]
                    sq += w[3] * (q * q)
            out[i, j] = np.inf if outside else sq
    return out


@compiled
def mnp_index(err: np.ndarray) -> np.ndarray:
    """Eq 9 from the rows of ``err`` (n, m): for each projected corner i its nearest
    detected corner ``j_i`` (first on ties), kept when i is the first row of ``j_i``'s
    column minimum and the distance is finite; else -1. (n,) int64."""
    n, m = err.shape
    index = np.full(n, -1, np.int64)
    if m == 0:
        return index
    for i in range(n):
        j = 0
        for q in range(1, m):
            if err[i, q] < err[i, j]:
                j = q
        if not err[i, j] < np.inf:
            continue
        first = 0
        for p in range(1, n):
            if err[p, j] < err[first, j]:
                first = p
        if first == i:
            index[i] = j
    return index
