"""Point matching (thesis 2.5): detected image corners to projected model corners.

The matchers -- :func:`mutual_nearest_point` (MNP, 2.5.1),
:func:`vision.matching_mcd.maximum_clique_matching` (MCD, 2.5.2) and the reference
:func:`gated_assignment` -- take the same inputs and return the same :class:`MatchResult`:

* ``detected`` : ndarray, shape (m, 4) rows ``[u, v, area, hue]`` or (m, 2) rows ``[u, v]``
  -- the corners found in the current image (pixels; area = count of ones in the binarized
  5x5 window, 0..25; hue = mean HSV hue in [0, 1), circular, taken modulo 1).
* ``projected`` : ndarray, shape (n, 4) or (n, 2) -- the model corners projected with the
  previous pose estimate, with the model's nominal area and hue (thesis 2.5.1).

Both arrays must have the same number of columns; with 2 columns the area and hue gates are
off. Any pixel convention works ((u, v) from the principal point or (col, row)) as long as
both sets use the same one.

Non-finite rows (NaN or inf anywhere in a row) are never matched: a non-finite projected
corner (e.g. behind the camera, see :func:`vision.feature_model.project_features`) gets
index -1, and a non-finite detected corner is left out; indices still refer to the rows of
the arrays as passed. Duplicated detected rows are legal; ties go to the lowest index, so
every result is one-to-one.

This module holds the shared result type and input checks, MNP (its gated matrix and eq 9
selection compiled in :mod:`vision.matching_jit`), and the gated assignment (SciPy's
``linear_sum_assignment`` on MNP's cost matrix); MCD lives in :mod:`vision.matching_mcd`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from vision import matching_jit
from vision.geometry import FloatArray

__all__ = [
    "DEFAULT_WEIGHTS",
    "MatchResult",
    "MatchingError",
    "check_points",
    "gated_assignment",
    "gated_distance_matrix",
    "load_kernels",
    "mutual_nearest_point",
    "thesis_ranges",
]

IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]
Quad = tuple[float, float, float, float]

DEFAULT_WEIGHTS = (1.0, 1.0, 0.0, 0.0)
"""Thesis 2.5.1: only u and v, equally weighted; area and hue only gate."""


class MatchingError(ValueError):
    """Bad input to a matcher; the message names the argument and carries its value."""


@dataclass(frozen=True)
class MatchResult:
    """Correspondences from projected model corners to detected corners.

    Attributes
    ----------
    index : ndarray, shape (n,), int
        For each projected corner, the row of its detected corner, or -1 when unmatched
        (unmatched corners are marked, not guessed; the thesis enters an overflow value).
    G_PM : ndarray, shape (n, 2), pixels
        The matched detected ``(u, v)`` for each projected corner, NaN where unmatched;
        row ``k`` holds the thesis' ``G_PM[2k], G_PM[2k+1]`` (2.5.1, eq 15 ordering).
    """

    index: IntArray
    G_PM: FloatArray

    def __post_init__(self) -> None:
        n = len(self.index)
        if self.index.shape != (n,) or self.G_PM.shape != (n, 2):
            raise ValueError(
                f"MatchResult needs index (n,) and G_PM (n, 2); got {self.index.shape}, "
                f"{self.G_PM.shape}"
            )

    @classmethod
    def from_index(cls, index: ArrayLike, detected: ArrayLike) -> MatchResult:
        """Result for ``index`` (n,) into the rows of ``detected`` (m, >= 2)."""
        idx = np.asarray(index, dtype=np.intp).reshape(-1)
        det = np.asarray(detected, dtype=np.float64)
        if len(det) == 0:
            return cls(idx, np.full((len(idx), 2), np.nan))
        g = det[:, :2].take(np.maximum(idx, 0), axis=0)
        g[idx < 0] = np.nan
        return cls(idx, g)

    @property
    def matched(self) -> BoolArray:
        """Mask (n,) of projected corners that have a detected corner."""
        return np.asarray(self.index >= 0)

    @property
    def n_matched(self) -> int:
        """Number of matched projected corners."""
        return int(np.count_nonzero(self.index >= 0))

    @property
    def pairs(self) -> IntArray:
        """Matched pairs, shape (k, 2): rows ``[projected i, detected j]``, i ascending."""
        i = np.flatnonzero(self.index >= 0)
        return np.column_stack([i, self.index[i]]).astype(np.intp)

    @property
    def G_PM_flat(self) -> FloatArray:
        """The thesis vector ``[u_1, v_1, ..., u_n, v_n]`` (2n,), NaN as the overflow value."""
        return self.G_PM.reshape(-1)


def check_points(points: ArrayLike, name: str) -> FloatArray:
    """Validate a corner set: float64 array (k, 2) or (k, 4); empty input gives (0, 0).

    Raises
    ------
    MatchingError
        Wrong shape or not numeric; the message names ``name`` and the shape.
    """
    try:
        a = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MatchingError(f"{name} must be a numeric array; got {points!r:.80}") from exc
    if a.size == 0:
        return np.zeros((0, a.shape[1] if a.ndim == 2 else 0))
    if a.ndim != 2 or a.shape[1] not in (2, 4):
        raise MatchingError(
            f"{name} must have shape (k, 4) [u, v, area, hue] or (k, 2) [u, v]; got {a.shape}"
        )
    return a


def _check_pair(detected: ArrayLike, projected: ArrayLike) -> tuple[FloatArray, FloatArray]:
    det = check_points(detected, "detected")
    proj = check_points(projected, "projected")
    if len(det) and len(proj) and det.shape[1] != proj.shape[1]:
        raise MatchingError(
            f"detected and projected must have the same columns; got {det.shape} and {proj.shape}"
        )
    return det, proj


def thesis_ranges(
    image_size: tuple[float, float], fraction: float = 0.05, area: float = 5.0, hue: float = 0.1
) -> tuple[float, float, float, float]:
    """The thesis' virtual-image hypercube (2.10.2): 5% of the image size in u and v, 5, 0.1.

    Parameters
    ----------
    image_size : (width, height), pixels
    fraction : float
        Half-width of the gate in u and v as a fraction of the width and height (the real
        image tuning of 2.10.3 used 0.10, area 10, hue 0.3).

    Returns
    -------
    (du, dv, da, dh) : half-widths in pixels, pixels, area counts and hue.
    """
    try:
        w, h = (float(x) for x in image_size)
    except (TypeError, ValueError) as exc:
        raise MatchingError(f"image_size must be (width, height); got {image_size!r}") from exc
    if not (w > 0 and h > 0 and np.isfinite(w) and np.isfinite(h)):
        raise MatchingError(f"image_size must be positive and finite; got {image_size!r}")
    return (fraction * w, fraction * h, float(area), float(hue))


def _four_floats(value: Any, name: str, what: str) -> tuple[float, float, float, float]:
    try:
        a, b, c, d = (float(x) for x in value)
    except (TypeError, ValueError) as exc:
        raise MatchingError(f"{name} must be {what}; got {value!r}") from exc
    return a, b, c, d


def _check_ranges(ranges: Any, image_size: Any) -> tuple[float, float, float, float]:
    if ranges is None:
        if image_size is None:
            raise MatchingError("give ranges=(du, dv, da, dh) or image_size=(width, height)")
        ranges = thesis_ranges(image_size)
    elif image_size is not None:
        raise MatchingError(f"give ranges or image_size, not both; got ranges={ranges!r}")
    what = "4 positive half-widths (du, dv, da, dh), du and dv finite (inf turns off da, dh)"
    r = _four_floats(ranges, "ranges", what)
    # "not x > 0" also rejects NaN
    if not (all(x > 0 for x in r) and np.isfinite(r[0]) and np.isfinite(r[1])):
        raise MatchingError(f"ranges must be {what}; got {ranges!r}")
    return r


def _check_weights(weights: Any) -> tuple[float, float, float, float]:
    what = "4 finite non-negative numbers, not all zero"
    w = _four_floats(weights, "weights", what)
    if not (all(0 <= x < np.inf for x in w) and sum(w) > 0):
        raise MatchingError(f"weights must be {what}; got {weights!r}")
    return w


def _check_inputs(
    detected: ArrayLike, projected: ArrayLike, ranges: Any, image_size: Any, weights: Any
) -> tuple[FloatArray, FloatArray, Quad, Quad]:
    """Checked ``(det, proj, ranges, weights)`` of the gated matchers (MNP, its ``Err``)."""
    det, proj = _check_pair(detected, projected)
    return det, proj, _check_ranges(ranges, image_size), _check_weights(weights)


def _finite_rows(a: FloatArray) -> BoolArray:
    """Mask of the rows of ``a`` (k, c) with only finite values."""
    return np.asarray(np.isfinite(a).all(axis=1), dtype=bool)


def _gated_sq(
    det: FloatArray,
    proj: FloatArray,
    r: tuple[float, float, float, float],
    w: tuple[float, float, float, float],
) -> FloatArray:
    """Squared weighted normalized distance (n, m), inf outside the hypercube gate
    (compiled: :func:`vision.matching_jit.gated_sq`); this is MNP's cost."""
    return cast(
        FloatArray,
        matching_jit.gated_sq(
            np.ascontiguousarray(det), np.ascontiguousarray(proj), np.array(r), np.array(w)
        ),
    )


def gated_distance_matrix(
    detected: ArrayLike,
    projected: ArrayLike,
    *,
    ranges: ArrayLike | None = None,
    image_size: tuple[float, float] | None = None,
    weights: ArrayLike = DEFAULT_WEIGHTS,
) -> FloatArray:
    """The thesis' ``Err`` matrix (Table 2): gated, weighted, normalized distances.

    ``Err[i, j] = sqrt(sum_k w_k (delta_k / r_k)^2)`` for projected corner i and detected
    corner j when ``|delta_k| <= r_k`` for every coordinate k in (u, v, area, hue) (the 4-D
    hypercube around the projected corner), else inf. ``delta_hue`` is circular (0.98 and
    0.01 differ by 0.03). Dividing by the ranges is the thesis' normalization.

    Parameters
    ----------
    detected : ndarray, shape (m, 4) or (m, 2)
    projected : ndarray, shape (n, 4) or (n, 2)
    ranges : (du, dv, da, dh), optional
        Gate half-widths: pixels, pixels, area counts, hue; an infinite ``da`` or ``dh``
        turns that gate off (and its term of the distance to 0). Give
        either ``ranges`` or ``image_size`` (then :func:`thesis_ranges` is used).
    image_size : (width, height), pixels, optional
    weights : (w_u, w_v, w_a, w_h)
        Non-negative; default (1, 1, 0, 0), the thesis' best (2.5.1).

    Returns
    -------
    Err : ndarray, shape (n, m), dimensionless (inf outside the gate)
    """
    det, proj, r, w = _check_inputs(detected, projected, ranges, image_size, weights)
    if len(det) == 0 or len(proj) == 0:
        return np.full((len(proj), len(det)), np.inf)
    return np.sqrt(_gated_sq(det, proj, r, w))


def mutual_nearest_point(
    detected: ArrayLike,
    projected: ArrayLike,
    *,
    ranges: ArrayLike | None = None,
    image_size: tuple[float, float] | None = None,
    weights: ArrayLike = DEFAULT_WEIGHTS,
) -> MatchResult:
    """Mutual Nearest Point matching (MNP), thesis 2.5.1, O(m n).

    On the gated matrix ``Err`` (n, m) of :func:`gated_distance_matrix`: ``MinC[j]`` is the
    minimum of column j, ``Index[j]`` its row, ``MinR[i]`` the minimum of row i. Detected
    corner j is valid iff ``MinC[j] == MinR[Index[j]]`` (eq 9) and finite, and a valid j is
    assigned to its nearest projected corner ``Index[j]``: of all detected corners nearest
    to one projected corner, only the nearest is kept and the others are discarded. The
    result is one-to-one. Exact ties go to the lowest index: ``Index[j]`` is the first row
    of column j's minimum, and a projected corner whose row minimum is tied keeps its
    lowest-index nearest detected corner (when that one belongs to an earlier projected
    corner, it stays unmatched).

    Parameters
    ----------
    detected, projected, ranges, image_size, weights
        As for :func:`gated_distance_matrix`. ``ranges=None`` with ``image_size`` gives the
        thesis' virtual-image tuning ``(0.05 W, 0.05 H, 5, 0.1)`` (2.10.2).

    Returns
    -------
    MatchResult
        ``index[i]`` = detected row matched to projected corner i, or -1.
    """
    det, proj, r, w = _check_inputs(detected, projected, ranges, image_size, weights)
    n, m = len(proj), len(det)
    index = np.full(n, -1, dtype=np.intp)
    if n == 0 or m == 0:
        return MatchResult.from_index(index, det)
    err = _gated_sq(det, proj, r, w)  # squared distances: same minima, no sqrt needed
    # Eq 9 evaluated from the rows: the nearest detected corner j_i of each projected
    # corner i (MinR[i] = Err[i, j_i]) is valid and assigned to i iff i = Index[j_i], the
    # row of j_i's column minimum MinC[j_i]. A detected corner that is no row's minimum
    # cannot satisfy eq 9, so only these n columns are examined: O(n m + n^2).
    return MatchResult.from_index(matching_jit.mnp_index(err), det)


@functools.cache  # once a process: every chain built calls it
def load_kernels() -> None:
    """Compile MNP's kernels (:mod:`vision.matching_jit`), or load them from numba's
    cache, now rather than in the first frame (see :func:`vision.corners.load_kernels`)."""
    corners = np.array([[10.0, 10.0, 5.0, 0.2], [30.0, 12.0, 9.0, 0.6]])
    if mutual_nearest_point(corners, corners, ranges=(5.0, 5.0, 2.0, 0.1)).n_matched != 2:
        raise RuntimeError("load_kernels: MNP did not match two corners to themselves")


def gated_assignment(
    detected: ArrayLike,
    projected: ArrayLike,
    *,
    ranges: ArrayLike | None = None,
    image_size: tuple[float, float] | None = None,
    weights: ArrayLike = DEFAULT_WEIGHTS,
) -> MatchResult:
    """Reference matcher: optimal assignment on MNP's gated cost matrix.

    ``scipy.optimize.linear_sum_assignment`` minimises the summed ``Err`` of
    :func:`gated_distance_matrix` with the gated-out (inf) entries replaced by a cost larger
    than any sum of finite ones, so it first maximises the number of in-gate pairs; pairs
    left at that cost are unmatched. Same arguments and result as
    :func:`mutual_nearest_point`.
    """
    err = gated_distance_matrix(
        detected, projected, ranges=ranges, image_size=image_size, weights=weights
    )
    n, m = err.shape
    index = np.full(n, -1, dtype=np.intp)
    finite = np.isfinite(err)
    if finite.any():
        big = 1.0 + min(n, m) * (1.0 + float(err[finite].max()))
        rows, cols = linear_sum_assignment(np.where(finite, err, big))
        keep = finite[rows, cols]
        index[rows[keep]] = cols[keep]
    return MatchResult.from_index(index, check_points(detected, "detected"))
