"""Harris and Noble corner detectors with the thesis' corner "area" and hue (thesis 2.4, 2.5.1).

Both detectors build the auto-correlation ("Plessey") matrix of eq 6 from Gaussian-derivative
image gradients (scale ``sigma_d``) smoothed by a Gaussian window (scale ``sigma_i``):

.. math::

    M = G_{\\sigma_i} * \\begin{bmatrix} I_x^2 & I_x I_y \\\\ I_x I_y & I_y^2 \\end{bmatrix}

and score every pixel with a cornerness C:

* Harris (eq 7): ``C = det(M) - k Tr(M)^2``, k = 0.04. The thesis prints ``k * Tr(M)``; that
  form mixes units (det is intensity^4, Tr is intensity^2), so its ranking changes with the
  image contrast. Harris and Stephens (thesis ref [27]) square the trace, as does OpenCV's
  ``cornerHarris``; we follow them.
* Noble (eq 8): ``C = det(M) / (Tr(M) + eps)``, no k to tune.

Corners are the local maxima of C above a threshold (thesis 2.4, final step), refined to
sub-pixel precision by a parabola through the 3x3 neighbourhood. Each corner carries the
thesis 2.5.1 descriptors used by the matcher: its "area" (5x5 grey window binarized at half
its max-min range, count of ones) and its mean hue (5x5 window, Matlab ``rgb2hsv`` scale).

Images are grey ``(H, W)`` or BGR ``(H, W, 3)`` (OpenCV's channel order), uint8, uint16,
float32 or float64; intensities are used in the units given (0..255 for uint8). Pixel
coordinates are ``(col, row)`` with the centre of the top-left pixel at ``(0, 0)``.

The pixel work of a uint8 image at the default scales (a camera frame) is compiled
(:mod:`vision.corners_jit`: the cornerness in one pass, the same as OpenCV's separable
filters to float32 rounding); other images go through those filters. The maxima, the
descriptors and the parabola are compiled for every image. :func:`load_kernels` compiles
them at start-up.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache, lru_cache
from typing import Any, Literal, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vision import corners_jit

__all__ = [
    "CornerInputError",
    "CornerMethod",
    "Corners",
    "Refine",
    "corner_area",
    "corner_hue",
    "detect_corners",
    "harris_response",
    "load_kernels",
    "noble_response",
]

CornerMethod = Literal["harris", "noble"]
Refine = Literal["parabola", "vertex", "none"]
F32Array = NDArray[np.float32]
F64Array = NDArray[np.float64]

_METHODS = ("harris", "noble")
_REFINES = ("parabola", "vertex", "none")
_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
_BORDER = cv2.BORDER_REFLECT_101
_TRUNCATE = 3.0  # Gaussian kernels are cut at 3 sigma
_BLOCK_PIXELS = 80_000  # about the pixels per block of rows shared among threads (4 at 640x480)
# Responses below (_FLOOR_REL * peak intensity)^p (p = 4 Harris, 2 Noble) are float32
# rounding noise of the filters (about 1e-6 grey levels per pixel), never corners.
_FLOOR_REL = 1e-5
_MAX_INTENSITY = 1e8  # |I| above this overflows float32 det(M) (~ I^4 / pixel^4)


class CornerInputError(ValueError):
    """Bad input to a corner function; the message names the argument and its value."""


@dataclass(frozen=True)
class Corners:
    """Detected corners, strongest first.

    Attributes
    ----------
    points : ndarray, shape (N, 2), float64, pixels
        Corner positions (col, row), sub-pixel when refined.
    response : ndarray, shape (N,), float64
        Cornerness C at the corner pixel (eq 7 or eq 8, intensity^4 or intensity^2).
    area : ndarray, shape (N,), float64
        Thesis 2.5.1 "area": ones in the 5x5 grey window binarized at min + (max - min)/2,
        0..25.
    hue : ndarray, shape (N,), float64
        Circular mean HSV hue of the 5x5 window in [0, 1) (Matlab ``rgb2hsv`` scale);
        0 for grey images.
    """

    points: F64Array
    response: F64Array
    area: F64Array
    hue: F64Array

    def __post_init__(self) -> None:
        n = len(self.points)
        shapes = (self.points.shape, self.response.shape, self.area.shape, self.hue.shape)
        if shapes != ((n, 2), (n,), (n,), (n,)):
            raise ValueError(f"Corners needs points (N, 2), response, area, hue (N,); got {shapes}")

    def __len__(self) -> int:
        return len(self.points)


# ---------------------------------------------------------------------------- input checks


def _check_image(image: ArrayLike, name: str = "image") -> np.ndarray:
    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise CornerInputError(
            f"{name} must be grey (H, W) or BGR (H, W, 3); got shape {img.shape}"
        )
    if img.size == 0:
        raise CornerInputError(f"{name} is empty; got shape {img.shape}")
    if img.dtype.type not in _DTYPES:
        raise CornerInputError(
            f"{name} dtype must be uint8, uint16, float32 or float64; got {img.dtype}"
        )
    if img.dtype.kind == "f" and not np.all(np.isfinite(img)):
        bad = int(np.count_nonzero(~np.isfinite(img)))
        raise CornerInputError(f"{name} has {bad} non-finite (NaN/inf) pixel(s)")
    return img


def _to_gray(img: np.ndarray) -> np.ndarray:
    """Grey image for the response: uint8/uint16/float32 as is (OpenCV filters take them)."""
    if img.dtype == np.float64:
        img = img.astype(np.float32)
    if img.ndim == 3:  # a region's rows may be strided: OpenCV reads them without a copy
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    return np.ascontiguousarray(img)


def _positive(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise CornerInputError(f"{name} must be a finite number > 0; got {value!r}")
    return v


def _finite(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise CornerInputError(f"{name} must be finite; got {value!r}")
    return v


def _check_points(points: ArrayLike, shape: tuple[int, ...]) -> NDArray[np.intp]:
    """Round (N, 2) (col, row) points to pixel indices; they must lie inside the image."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise CornerInputError(f"points must have shape (N, 2) (col, row); got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise CornerInputError("points has non-finite (NaN/inf) coordinates")
    idx = np.floor(p + 0.5).astype(np.intp)  # round half up, the same way on every axis
    h, w = shape[:2]
    outside = (idx[:, 0] < 0) | (idx[:, 0] >= w) | (idx[:, 1] < 0) | (idx[:, 1] >= h)
    if np.any(outside):
        first = p[np.argmax(outside)]
        raise CornerInputError(
            f"{int(outside.sum())} point(s) outside the {w}x{h} image, e.g. (col, row) = "
            f"({first[0]:g}, {first[1]:g})"
        )
    return idx


# ---------------------------------------------------------------------------- response


@lru_cache(maxsize=32)
def _gaussian_kernels(sigma: float) -> tuple[F32Array, F32Array]:
    """Sampled Gaussian (sum 1) and its derivative as a correlation kernel (sum i*k_i = 1).

    OpenCV filters correlate, so the derivative kernel is the flipped ``dG/dx``, i.e.
    ``+x G(x)``, scaled so that a unit ramp has derivative exactly 1.
    """
    r = max(1, int(np.ceil(_TRUNCATE * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    g /= g.sum()
    dg = x * g
    dg /= np.dot(x, dg)
    g32, dg32 = g.astype(np.float32), dg.astype(np.float32)
    g32.flags.writeable = False
    dg32.flags.writeable = False
    return g32, dg32


def _structure_tensor(
    gray: np.ndarray, sigma_d: float, sigma_i: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed M entries (eq 6) and one scratch buffer: ``(Sxx, Syy, Sxy, scratch)``.

    Four float32 buffers in all, reused in place by every later step.
    """
    g_d, dg_d = _gaussian_kernels(sigma_d)
    g_i, _ = _gaussian_kernels(sigma_i)
    ix = cv2.sepFilter2D(gray, cv2.CV_32F, dg_d, g_d, borderType=_BORDER)  # d/dcol
    iy = cv2.sepFilter2D(gray, cv2.CV_32F, g_d, dg_d, borderType=_BORDER)  # d/drow
    ixx = cv2.multiply(ix, ix)
    iyy = cv2.multiply(iy, iy)
    cv2.multiply(ix, iy, dst=ix)  # ix now holds Ix*Iy
    sxx = cv2.sepFilter2D(ixx, -1, g_i, g_i, dst=iy, borderType=_BORDER)
    syy = cv2.sepFilter2D(iyy, -1, g_i, g_i, dst=ixx, borderType=_BORDER)
    sxy = cv2.sepFilter2D(ix, -1, g_i, g_i, dst=iyy, borderType=_BORDER)
    return sxx, syy, sxy, ix


def _harris_factors(k: float) -> tuple[float, float] | None:
    """``(alpha, sqrt(beta))`` with ``det M - k Tr(M)^2 = beta (a - alpha c)(c - alpha a) - b^2``.

    For ``M = [[a, b], [b, c]]``, expanding the right side gives ``beta (1 + alpha^2) a c -
    beta alpha (a^2 + c^2) - b^2``; matching ``(1 - 2k) a c - k (a^2 + c^2) - b^2`` needs
    ``alpha + 1/alpha = (1 - 2k) / k`` and ``beta = k / alpha``, real for 0 < k <= 1/4
    (None otherwise). The product form costs four passes over the image instead of six.
    """
    if not 0.0 < k <= 0.25:
        return None
    r = (1.0 - 2.0 * k) / k
    alpha = 0.5 * (r - np.sqrt(max(r * r - 4.0, 0.0)))
    return float(alpha), float(np.sqrt(k / alpha))


def _cornerness(
    gray: np.ndarray, method: str, sigma_d: float, sigma_i: float, k: float, eps: float
) -> np.ndarray:
    """Eq 7 or eq 8 on one image block, float32, computed in the tensor's buffers."""
    sxx, syy, sxy, scratch = _structure_tensor(gray, sigma_d, sigma_i)
    c = cv2.multiply(sxy, sxy, dst=sxy, scale=-1.0)  # -b^2
    factors = _harris_factors(k) if method == "harris" else None
    if factors is not None:  # eq 7 (squared trace, module docstring) in product form
        alpha, s = factors
        p = cv2.addWeighted(sxx, s, syy, -alpha * s, 0.0, dst=scratch)
        q = cv2.addWeighted(syy, s, sxx, -alpha * s, 0.0, dst=syy)
        cv2.accumulateProduct(p, q, c)
        return c
    cv2.accumulateProduct(sxx, syy, c)  # det M
    if method == "harris":  # eq 7 for k outside (0, 1/4]
        tr = cv2.add(sxx, syy, dst=scratch)
        cv2.multiply(tr, tr, dst=tr)
        cv2.scaleAdd(tr, -k, c, dst=c)
    else:
        tr = cv2.addWeighted(sxx, 1.0, syy, 1.0, eps, dst=scratch)  # Tr M + eps
        cv2.divide(c, tr, dst=c)  # eq 8
    return c


def _rows_of_cornerness(
    gray: np.ndarray, method: str, sigma_d: float, sigma_i: float, k: float, eps: float
) -> Callable[[int, int, F32Array], None]:
    """``rows(a, b, dst)``: rows ``a..b-1`` of the whole image's cornerness (eq 7 or eq 8)
    written to ``dst`` (float32, ``(b - a, W)``).

    A uint8 image at the default scales goes through the compiled single-pass kernel
    (:mod:`vision.corners_jit`, to float32 rounding the same as the filters, 2-3x
    faster); any other through OpenCV's filters (:func:`_cornerness`) on the rows grown by
    the halo, so that they are exactly the whole-frame computation's."""
    g_d, dg_d = _gaussian_kernels(sigma_d)
    g_i, _ = _gaussian_kernels(sigma_i)
    if corners_jit.supported(gray, len(g_d), len(g_i)):
        factors = _harris_factors(k) if method == "harris" else None
        if method == "noble":
            mode, p1, p2 = corners_jit.NOBLE, eps, 0.0
        elif factors is not None:
            mode, (p1, p2) = corners_jit.HARRIS_PRODUCT, factors
        else:
            mode, p1, p2 = corners_jit.HARRIS, k, 0.0

        def compiled_rows(a: int, b: int, dst: F32Array) -> None:
            corners_jit.cornerness_rows(gray, g_d, dg_d, g_i, mode, p1, p2, a, b, dst)

        return compiled_rows
    h, halo = gray.shape[0], _halo(sigma_d, sigma_i)

    def filtered_rows(a: int, b: int, dst: F32Array) -> None:
        top, bottom = max(0, a - halo), min(h, b + halo)
        block = _cornerness(gray[top:bottom], method, sigma_d, sigma_i, k, eps)
        dst[:] = block[a - top : b - top]

    return filtered_rows


@cache  # once a process: every chain built calls it
def load_kernels() -> None:
    """Compile the kernels of :mod:`vision.corners_jit` for a camera frame's types (BGR
    uint8), or load them from numba's cache, now rather than in the first frame: about
    10 s uncached, 0.4 s cached. A process that must answer its first frame in time calls
    it at start-up."""
    bgr = np.zeros((96, 96, 3), np.uint8)
    bgr[32:64, 32:64] = (40, 160, 220)  # a square: four corners, so every kernel runs
    # the whole frame, and a region of it (a strided view: another compiled signature)
    for roi in (None, (28, 28, 68, 68)):
        if len(detect_corners(bgr, roi=roi)) != 4:  # pragma: no cover (a square has four)
            raise RuntimeError("load_kernels: not the four corners of its test square")


class _Blocks:
    """Row-block indices handed to whichever thread asks first; the caller waits for all.

    A helper thread that the OS schedules late simply finds no block left, so a busy
    machine costs no waiting (the calling thread does the work itself).
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.error: BaseException | None = None
        self._taken = 0
        self._done = 0
        self._cond = threading.Condition()

    def take(self) -> int | None:
        with self._cond:
            if self._taken >= self.n or self.error is not None:
                return None
            self._taken += 1
            return self._taken - 1

    def finish(self, error: BaseException | None = None) -> None:
        with self._cond:
            self._done += 1
            if error is not None and self.error is None:
                self.error = error
            self._cond.notify_all()

    def wait(self) -> None:
        with self._cond:
            self._cond.wait_for(
                lambda: (
                    self._done == self._taken and (self._taken == self.n or self.error is not None)
                )
            )


_pools: dict[int, ThreadPoolExecutor] = {}  # by worker count, created on first use
_pools_lock = threading.Lock()


def _helper_pool(workers: int) -> ThreadPoolExecutor:
    with _pools_lock:
        if workers not in _pools:
            _pools[workers] = ThreadPoolExecutor(workers, thread_name_prefix="corners")
        return _pools[workers]


def _local_maxima(c: F32Array, size: int, level: float = -np.inf) -> NDArray[np.uint8]:
    """255 where ``c`` is the maximum of its ``size`` x ``size`` window (edges replicated)
    and at least ``level`` (compared in float32, as numpy compares ``c >= level``).

    The level is folded into the window maximum: ``c == max(window max, level)`` holds
    exactly where both conditions do, so it costs one in-place pass, not two."""
    local_max = cv2.dilate(c, np.ones((size, size), np.uint8), borderType=cv2.BORDER_REPLICATE)
    if level > -np.inf:
        cv2.max(local_max, float(np.float32(level)), dst=local_max)
    return cast(NDArray[np.uint8], cv2.compare(c, local_max, cv2.CMP_EQ))


def _blockwise(
    gray: np.ndarray,
    method: str,
    sigma_d: float,
    sigma_i: float,
    k: float,
    eps: float,
    lo_hi: tuple[float, float] | None = None,
) -> tuple[F32Array, float]:
    """Cornerness of the whole image and its maximum, on ``cv2.getNumThreads()`` threads.

    The frame is cut into blocks of rows that the calling thread and helper threads take in
    turn (the compiled kernel and OpenCV's separable filters each run on one thread).
    Each block's rows are exactly those of the whole-frame computation, borders included
    (:func:`_rows_of_cornerness`). Blocks are handed out first come, first served, so a
    helper the OS schedules late just takes fewer (or none: the calling thread does them
    all). ``lo_hi`` (the grey image's min and max) is computed unless the caller has it.
    """
    lo, hi = cv2.minMaxLoc(gray)[:2] if lo_hi is None else lo_hi
    if max(abs(lo), abs(hi)) > _MAX_INTENSITY:
        raise CornerInputError(
            f"image intensities reach {max(abs(lo), abs(hi)):g}; above {_MAX_INTENSITY:g} the "
            "float32 cornerness (intensity^4) overflows: scale the image down"
        )
    if lo == hi:  # M = 0 exactly (the filters would leave 1e-6 rounding)
        return np.zeros(gray.shape, dtype=np.float32), 0.0
    h, w = gray.shape
    halo = _halo(sigma_d, sigma_i)
    cornerness = _rows_of_cornerness(gray, method, sigma_d, sigma_i, k, eps)
    out = np.empty(gray.shape, dtype=np.float32)
    threads = cv2.getNumThreads()
    # a multiple of the thread count, so that the threads finish together (3 blocks on 2
    # threads put 2/3 of the work on one of them)
    per_thread = max(1, round(h * w / (threads * _BLOCK_PIXELS)))
    n = max(1, min(threads * per_thread, h // (2 * halo))) if threads > 1 else 1
    if n == 1:
        cornerness(0, h, out)
        return out, float(cv2.minMaxLoc(out)[1])
    blocks = _Blocks(n)
    peaks = [-np.inf] * n

    def work() -> None:
        while (i := blocks.take()) is not None:
            try:
                a, b = h * i // n, h * (i + 1) // n
                cornerness(a, b, out[a:b])
                peaks[i] = cv2.minMaxLoc(out[a:b])[1]
            except BaseException as exc:  # handed to the calling thread, re-raised there
                blocks.finish(exc)
                return
            blocks.finish()

    helpers = min(threads, n) - 1
    try:
        for _ in range(helpers):
            _helper_pool(helpers).submit(work)
    except RuntimeError:  # interpreter shutting down: no new threads; this one does it all
        pass
    work()
    blocks.wait()
    if blocks.error is not None:
        raise blocks.error
    return out, float(max(peaks))


def harris_response(
    image: ArrayLike, *, sigma_d: float = 1.0, sigma_i: float = 2.0, k: float = 0.04
) -> F32Array:
    """Harris cornerness ``C = det(M) - k Tr(M)^2`` for every pixel (thesis eq 6-7).

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3) BGR
        uint8, uint16, float32 or float64; colour is converted to grey.
    sigma_d : float, pixels
        Scale of the Gaussian-derivative kernels giving I_x, I_y.
    sigma_i : float, pixels
        Scale of the Gaussian window integrating the products into M.
    k : float
        Harris sensitivity (thesis: 0.04). The trace is squared, unlike the thesis'
        printed eq 7, so that C scales as intensity^4 throughout (see module docstring).

    Returns
    -------
    ndarray, shape (H, W), float32, intensity^4 / pixel^4
        Zero everywhere for a constant image.
    """
    img = _check_image(image)
    sd, si = _positive(sigma_d, "sigma_d"), _positive(sigma_i, "sigma_i")
    return _blockwise(_to_gray(img), "harris", sd, si, _finite(k, "k"), 0.0)[0]


def noble_response(
    image: ArrayLike, *, sigma_d: float = 1.0, sigma_i: float = 2.0, eps: float = 1e-6
) -> F32Array:
    """Noble cornerness ``C = det(M) / (Tr(M) + eps)`` for every pixel (thesis eq 8).

    Parameters are as for :func:`harris_response`; ``eps`` (> 0, intensity^2) keeps the
    denominator non-zero where M has rank zero.

    Returns
    -------
    ndarray, shape (H, W), float32, intensity^2 / pixel^2
        Zero everywhere for a constant image.
    """
    img = _check_image(image)
    sd, si = _positive(sigma_d, "sigma_d"), _positive(sigma_i, "sigma_i")
    return _blockwise(_to_gray(img), "noble", sd, si, 0.0, _positive(eps, "eps"))[0]


# ---------------------------------------------------------------------------- descriptors


def _area(gray: np.ndarray, idx: NDArray[np.intp]) -> F64Array:
    return cast(F64Array, corners_jit.area(gray, idx[:, 0], idx[:, 1]))


def _hue(bgr: np.ndarray, idx: NDArray[np.intp]) -> F64Array:
    return cast(F64Array, corners_jit.hue(bgr, idx[:, 0], idx[:, 1]))


def corner_area(gray: ArrayLike, points: ArrayLike) -> F64Array:
    """Thesis 2.5.1 corner "area" at each point.

    The 5x5 window around the (rounded) point is binarized at ``min + (max - min) / 2``
    (half the max-min range); the area is the number of pixels above that level.

    Parameters
    ----------
    gray : ndarray, shape (H, W) or (H, W, 3) BGR
        Colour is converted to grey first.
    points : ndarray, shape (N, 2), pixels (col, row)
        Must lie inside the image; windows at the border repeat the edge pixels.

    Returns
    -------
    ndarray, shape (N,), float64
        Counts 0..25 (0 for a flat window).
    """
    img = _check_image(gray, "gray")
    g = _to_gray(img)
    return _area(g, _check_points(points, g.shape))


def corner_hue(bgr: ArrayLike, points: ArrayLike) -> F64Array:
    """Mean HSV hue of the 5x5 window around each point (thesis 2.5.1).

    Hue follows Matlab ``rgb2hsv`` (the thesis' function): [0, 1), red 0, green 1/3,
    blue 2/3, achromatic pixels 0. Hue is an angle, so the mean is circular (a window half
    red at 0.02 and half at 0.98 averages to 0, not 0.5).

    Parameters
    ----------
    bgr : ndarray, shape (H, W, 3) BGR, or (H, W) grey (hue 0)
    points : ndarray, shape (N, 2), pixels (col, row)

    Returns
    -------
    ndarray, shape (N,), float64, in [0, 1)
    """
    img = _check_image(bgr, "bgr")
    idx = _check_points(points, img.shape)
    if img.ndim == 2:
        return np.zeros(len(idx))
    return _hue(img, idx)


# ---------------------------------------------------------------------------- detection


def _vertex(gray: np.ndarray, points: F64Array, sigma_i: float) -> F64Array:
    """Move corners to where the edges of their window meet (``cv2.cornerSubPix``)."""
    h, w = gray.shape
    half = min(max(2, int(round(2.0 * sigma_i))), (min(h, w) - 5) // 2)  # OpenCV's limit
    if half < 1:
        return points  # frame too small for a window: keep the parabola positions
    img = gray if gray.dtype in (np.uint8, np.float32) else gray.astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    start = points.astype(np.float32).reshape(-1, 1, 2)
    moved = cv2.cornerSubPix(img, start.copy(), (half, half), (-1, -1), criteria)
    out = moved.reshape(-1, 2).astype(np.float64)
    bad = (
        (np.hypot(*(out - points).T) > 2.0 * sigma_i)
        | ~np.isfinite(out).all(axis=1)
        | (out[:, 0] < 0)
        | (out[:, 0] > w - 1)
        | (out[:, 1] < 0)
        | (out[:, 1] > h - 1)
    )
    out[bad] = points[bad]
    return out


def detect_corners(
    image: ArrayLike,
    *,
    method: CornerMethod = "harris",
    threshold: float | None = None,
    relative_threshold: float = 0.01,
    min_distance: int = 3,
    max_corners: int | None = None,
    refine: Refine = "parabola",
    sigma_d: float = 1.0,
    sigma_i: float = 2.0,
    k: float = 0.04,
    eps: float = 1e-6,
    roi: tuple[int, int, int, int] | None = None,
) -> Corners:
    """Harris (eq 7) or Noble (eq 8) corners: threshold, local maxima, area and hue.

    A pixel is a corner when its cornerness C is the maximum of its
    ``(2 min_distance + 1)``-square neighbourhood (non-maximum suppression, thesis 2.4 final
    step) and ``C >= max(threshold, relative_threshold * max(C))`` with C > 0. Equal maxima
    on a plateau keep the first in raster order. Area and hue are the thesis 2.5.1
    descriptors (:func:`corner_area`, :func:`corner_hue`).

    Parameters
    ----------
    image : ndarray, shape (H, W) grey or (H, W, 3) BGR
        uint8, uint16, float32 or float64. Hue needs colour; grey images give hue 0.
    method : {"harris", "noble"}
    threshold : float, optional
        Absolute threshold on C (intensity^4 for Harris, intensity^2 for Noble).
    relative_threshold : float in [0, 1)
        Threshold as a fraction of the image's maximum C.
    min_distance : int >= 1, pixels
        Corners are at least this far apart in each axis (Chebyshev distance).
    max_corners : int, optional
        Keep at most this many, strongest first.
    refine : {"parabola", "vertex", "none"}
        Sub-pixel position. "parabola": the vertex of a parabola through the peak of C and
        its neighbours along each axis (offsets within +-0.5 px): the maximum of C, which
        for an L-shaped corner lies inside the corner, about 1.35 px per axis from the true
        vertex at the default scales. "vertex": then ``cv2.cornerSubPix`` moves it to the
        point the window's edges meet (the geometric vertex, what a projected model point
        is); a refinement moving more than ``2 sigma_i`` px is rejected. "none": the pixel.
    sigma_d, sigma_i, k, eps
        As for :func:`harris_response` and :func:`noble_response`.
    roi : (col0, row0, col1, row1), ints, pixels, optional
        Region of interest (half-open: columns col0..col1-1, rows row0..row1-1): only
        corners whose pixel lies inside are returned. The work is done on the region
        grown by the filters' and the suppression's reach (clipped to the image), so a
        corner inside has the pixel, response (to float32 rounding), position and
        descriptors the whole-frame run gives it ("vertex" positions: within 0.01 px,
        ``cv2.cornerSubPix``'s tolerance); ``relative_threshold``, the float32 noise floor
        and ``max_corners`` then refer to the region (its peak response, its strongest
        corners).

    Returns
    -------
    Corners
        Sorted by decreasing response; empty for a constant image (or region). Positions
        are in the whole image's pixels, also with ``roi``.
    """
    if method not in _METHODS:
        raise CornerInputError(f"method must be one of {_METHODS}; got {method!r}")
    if refine not in _REFINES:
        raise CornerInputError(f"refine must be one of {_REFINES}; got {refine!r}")
    img = _check_image(image)
    sd, si = _positive(sigma_d, "sigma_d"), _positive(sigma_i, "sigma_i")
    kk, ee = _finite(k, "k"), _positive(eps, "eps")
    abs_thr = -np.inf if threshold is None else _finite(threshold, "threshold")
    rel = float(relative_threshold)
    if not 0.0 <= rel < 1.0:
        raise CornerInputError(f"relative_threshold must be in [0, 1); got {relative_threshold!r}")
    if isinstance(min_distance, bool) or not isinstance(min_distance, int | np.integer):
        raise CornerInputError(f"min_distance must be an int >= 1; got {min_distance!r}")
    if min_distance < 1:
        raise CornerInputError(f"min_distance must be an int >= 1; got {min_distance!r}")
    if max_corners is not None and (
        isinstance(max_corners, bool)
        or not isinstance(max_corners, int | np.integer)
        or max_corners < 1
    ):
        raise CornerInputError(f"max_corners must be None or an int >= 1; got {max_corners!r}")
    inside: tuple[int, int, int, int] | None = None
    origin = (0, 0)
    if roi is not None:
        c0, r0, c1, r1 = _check_roi(roi, img.shape)
        h, w = img.shape[:2]
        reach = _halo(sd, si) + int(min_distance) + 1  # filters, suppression, sub-pixel
        top, left = max(0, r0 - reach), max(0, c0 - reach)
        bottom, right = min(h, r1 + reach), min(w, c1 + reach)
        img = img[top:bottom, left:right]
        origin = (left, top)
        inside = (c0 - left, r0 - top, c1 - left, r1 - top)

    gray = _to_gray(img)
    lo, hi, _, _ = cv2.minMaxLoc(gray)
    floor = (_FLOOR_REL * max(abs(lo), abs(hi), 1.0)) ** (4 if method == "harris" else 2)
    c, peak = _blockwise(gray, method, sd, si, kk, ee, (lo, hi))
    level = max(abs_thr, rel * peak, floor)
    if not peak >= level:
        return _empty()
    rows, cols = _maxima(c, level, int(min_distance))
    if len(rows) == 0:
        return _empty()
    keep = _first_of_plateaus(rows, cols, c[rows, cols], int(min_distance), c.shape)
    if keep is not None:
        rows, cols = rows[keep], cols[keep]
    if inside is not None:
        keep = (cols >= inside[0]) & (rows >= inside[1]) & (cols < inside[2]) & (rows < inside[3])
        cols, rows = cols[keep], rows[keep]
        if len(rows) == 0:
            return _empty()

    resp = c[rows, cols].astype(np.float64)
    order = np.argsort(-resp, kind="stable")
    if max_corners is not None:
        order = order[:max_corners]
    rows, cols, resp = rows[order], cols[order], resp[order]
    points = np.column_stack((cols, rows)).astype(np.float64)
    if refine != "none" and len(rows):
        points += corners_jit.subpixel(c, cols, rows)  # the parabolas' vertices
    if refine == "vertex" and len(rows):
        points = _vertex(gray, points, si)
    idx = np.column_stack((cols, rows))
    hue = _hue(img, idx) if img.ndim == 3 else np.zeros(len(idx))
    area = _area(gray, idx)
    if origin != (0, 0):
        points += np.array(origin, dtype=np.float64)
    return Corners(points=points, response=resp, area=area, hue=hue)


def _maxima(
    c: F32Array, level: float, min_distance: int
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Rows and columns (raster order) of the pixels of ``c`` at or above ``level``
    (compared in float32) that are the maximum of their ``(2 min_distance + 1)``-square
    window (clipped to the image).

    The pixels above the level are usually a few per corner: each is checked on its own
    (:func:`vision.corners_jit.window_maxima`); when they are more than an eighth of the
    image, all maxima come from one dilation (:func:`_local_maxima`) instead."""
    scalar: Any = float(np.float32(level))  # a Scalar (the stubs know only arrays)
    found = cv2.findNonZero(cv2.compare(c, scalar, cv2.CMP_GE))  # raster order
    if found is None:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    if len(found) * 8 > c.size:
        found = cv2.findNonZero(_local_maxima(c, 2 * min_distance + 1, level))
        assert found is not None  # the peak is a maximum above the level
        cols, rows = found.reshape(-1, 2).astype(np.intp).T
        return rows, cols
    cols, rows = found.reshape(-1, 2).astype(np.intp).T
    keep = corners_jit.window_maxima(c, cols, rows, min_distance)
    return rows[keep], cols[keep]


def _first_of_plateaus(
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
    values: F32Array,
    min_distance: int,
    shape: tuple[int, ...],
) -> NDArray[np.bool_] | None:
    """Plateaus: which of the maxima (raster order) to keep, None for all of them.

    A maximum is dropped when another one precedes it in raster order within its
    ``(2 min_distance + 1)``-square window. Two maxima that close are each in the other's
    window, so they have equal C: only maxima whose value repeats are compared, pairwise
    (there are none in a textured frame); many of them fall back to a dilation of the
    maxima's mask (an image of ``shape``) by the window's preceding half.
    """
    v = np.sort(values)
    if not np.any(v[1:] == v[:-1]):
        return None
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    tied = np.flatnonzero(counts[inverse] > 1)
    keep = np.ones(len(rows), dtype=bool)
    if len(tied) <= 2000:
        r, q, g = rows[tied], cols[tied], inverse[tied]
        near = (np.abs(r[:, None] - r[None, :]) <= min_distance) & (
            np.abs(q[:, None] - q[None, :]) <= min_distance
        )
        near &= g[:, None] == g[None, :]
        keep[tied] = ~np.triu(near, 1).any(axis=0)  # (a, b), a < b: b has one before it
        return keep
    size = 2 * min_distance + 1
    before = np.zeros((size, size), np.uint8)
    before[:min_distance] = 1
    before[min_distance, :min_distance] = 1
    mask = np.zeros(shape[:2], np.uint8)
    mask[rows, cols] = 255
    earlier = cv2.dilate(mask, before, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    keep[earlier[rows, cols] > 0] = False
    return keep


def _halo(sigma_d: float, sigma_i: float) -> int:
    """Rows (or columns) beyond a block that its cornerness depends on: both kernel radii."""
    return len(_gaussian_kernels(sigma_d)[0]) // 2 + len(_gaussian_kernels(sigma_i)[0]) // 2


def _check_roi(roi: Any, shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """``roi`` as ints ``(col0, row0, col1, row1)`` with 0 <= col0 < col1 <= W (rows alike)."""
    h, w = shape[:2]
    c0 = r0 = c1 = r1 = 0
    try:
        vals = tuple(roi)
    except TypeError:
        vals = ()
    ok = len(vals) == 4 and all(
        isinstance(v, int | np.integer) and not isinstance(v, bool) for v in vals
    )
    if ok:
        c0, r0, c1, r1 = (int(v) for v in vals)
        ok = 0 <= c0 < c1 <= w and 0 <= r0 < r1 <= h
    if not ok:
        raise CornerInputError(
            f"roi must be 4 ints (col0, row0, col1, row1) with 0 <= col0 < col1 <= {w} and "
            f"0 <= row0 < row1 <= {h}; got {roi!r}"
        )
    return c0, r0, c1, r1


def _empty() -> Corners:
    return Corners(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0))
