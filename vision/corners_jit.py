"""The corner detector's compiled parts: the Harris and Noble cornerness (thesis eq 6-8)
at the default scales, and the per-corner descriptors and sub-pixel offsets (2.4, 2.5.1).

:func:`cornerness_rows` computes rows ``a..b-1`` of what :func:`vision.corners._cornerness`
computes with OpenCV's separable filters, for a uint8 grey image at ``sigma_d`` = 1 and
``sigma_i`` = 2 (7- and 13-tap kernels, cut at 3 sigma): the same kernels, the same
``BORDER_REFLECT_101`` at each filtering stage, float32 throughout, so the two agree to
float32 rounding (the sums are taken in another order).

It is one pass over the image instead of about twelve: each gradient row is made once and
its three products are kept in a ring of 13 rows, which the window smoothing reads as
soon as it is full, so the working set (about 100 KB at 640 px wide) stays in the core's
cache; the taps are written out, symmetric pairs added first, so that every inner loop is
a vector loop over the columns. At 640 x 320 it takes about 1.1 ms where the filters take
2.6 ms on one thread (scratch measurement, same process, 2026-12-20). It runs without the
GIL, so row blocks run on several threads (:func:`vision.corners._blockwise`).

The per-corner parts are compiled as well (:func:`area`, :func:`hue`, :func:`subpixel`):
a loop over some 20-200 corners instead of some 25 numpy calls on (N, 25) arrays each
(0.4 ms of a frame's 0.5 ms tail, 2026-12-20).

Modes: ``HARRIS_PRODUCT`` (eq 7 as ``(s (a - alpha c)) (s (c - alpha a)) - b^2``, see
:func:`vision.corners._harris_factors`), ``HARRIS`` (eq 7 as ``ac - b^2 - k (a + c)^2``,
for k outside (0, 1/4]) and ``NOBLE`` (eq 8, ``(ac - b^2) / (a + c + eps)``), where
``M = [[a, b], [b, c]]``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vision.jit import compiled

__all__ = [
    "HARRIS",
    "HARRIS_PRODUCT",
    "NOBLE",
    "TAPS",
    "area",
    "cornerness_rows",
    "hue",
    "subpixel",
    "supported",
    "window_maxima",
]

HARRIS_PRODUCT, HARRIS, NOBLE = 0, 1, 2
#: Taps of the derivative-scale and integration-scale kernels the kernel is written for.
TAPS = (7, 13)
_RD, _RI = 3, 6  # their radii
_NS = 2 * _RI + 1  # rows in the ring of gradient products


def supported(gray: np.ndarray, taps_d: int, taps_i: int) -> bool:
    """Whether :func:`cornerness_rows` takes this image and these kernel lengths: uint8,
    2-D, C-contiguous, at least 7 x 7 (one reflection reaches every border pixel)."""
    return (
        (taps_d, taps_i) == TAPS
        and gray.dtype == np.uint8
        and gray.ndim == 2
        and gray.flags.c_contiguous
        and min(gray.shape) > _RI
    )


def cornerness_rows(
    gray: NDArray[np.uint8],
    g_d: NDArray[np.float32],
    dg_d: NDArray[np.float32],
    g_i: NDArray[np.float32],
    mode: int,
    p1: float,
    p2: float,
    a: int,
    b: int,
    out: NDArray[np.float32] | None = None,
) -> NDArray[np.float32]:
    """Rows ``a..b-1`` (0 <= a < b <= H) of the cornerness of ``gray`` (see the module
    docstring; :func:`supported` must hold), float32 ``(b - a, W)``, written to ``out``
    (C-contiguous, or a block of rows of such an array) when given.

    ``g_d``, ``dg_d``: the 7-tap Gaussian and derivative kernels (correlation kernels, as
    OpenCV takes them; the derivative is odd, the Gaussians even); ``g_i``: the 13-tap
    window. ``mode`` and ``p1``, ``p2``: ``HARRIS_PRODUCT`` (alpha, s), ``HARRIS`` (k, -)
    or ``NOBLE`` (eps, -)."""
    if out is None:
        out = np.empty((b - a, gray.shape[1]), np.float32)
    _kernel(gray, g_d, dg_d, g_i, mode, np.float32(p1), np.float32(p2), a, b, out)
    return out


@compiled(nogil=True)
def _reflect(i: int, n: int) -> int:  # BORDER_REFLECT_101, one bounce (n > the reach)
    if i < 0:
        i = -i
    if i >= n:
        i = 2 * n - 2 - i
    return i


@compiled(nogil=True)
def _pad(buf: np.ndarray, r: int, w: int) -> None:
    """Reflect the ``r`` entries on each side of ``buf[r:r + w]`` (BORDER_REFLECT_101)."""
    for k in range(1, r + 1):
        buf[r - k] = buf[r + k]
        buf[r + w - 1 + k] = buf[r + w - 1 - k]


@compiled(nogil=True)
def _smooth_rows(
    ring: np.ndarray, base: int, j: int, g: np.ndarray, dst: np.ndarray, w: int
) -> None:
    """``dst[6:6 + w]`` = the 13-tap window down the ring's rows ``base..base+12`` (mod 13),
    component ``j``."""
    m0 = ring[(base + 6) % _NS, j]
    m1, p1 = ring[(base + 5) % _NS, j], ring[(base + 7) % _NS, j]
    m2, p2 = ring[(base + 4) % _NS, j], ring[(base + 8) % _NS, j]
    m3, p3 = ring[(base + 3) % _NS, j], ring[(base + 9) % _NS, j]
    m4, p4 = ring[(base + 2) % _NS, j], ring[(base + 10) % _NS, j]
    m5, p5 = ring[(base + 1) % _NS, j], ring[(base + 11) % _NS, j]
    m6, p6 = ring[base % _NS, j], ring[(base + 12) % _NS, j]
    g0, g1, g2, g3, g4, g5, g6 = g[6], g[7], g[8], g[9], g[10], g[11], g[12]
    for x in range(w):
        dst[_RI + x] = (
            g0 * m0[x]
            + g1 * (m1[x] + p1[x])
            + g2 * (m2[x] + p2[x])
            + g3 * (m3[x] + p3[x])
            + g4 * (m4[x] + p4[x])
            + g5 * (m5[x] + p5[x])
            + g6 * (m6[x] + p6[x])
        )
    _pad(dst, _RI, w)


@compiled(nogil=True)
def _smooth_cols(src: np.ndarray, g: np.ndarray, dst: np.ndarray, w: int) -> None:
    """``dst[:w]`` = the 13-tap window along the padded row ``src`` (length w + 12)."""
    g0, g1, g2, g3, g4, g5, g6 = g[6], g[7], g[8], g[9], g[10], g[11], g[12]
    for x in range(w):
        dst[x] = (
            g0 * src[x + 6]
            + g1 * (src[x + 5] + src[x + 7])
            + g2 * (src[x + 4] + src[x + 8])
            + g3 * (src[x + 3] + src[x + 9])
            + g4 * (src[x + 2] + src[x + 10])
            + g5 * (src[x + 1] + src[x + 11])
            + g6 * (src[x] + src[x + 12])
        )


@compiled(nogil=True)
def _kernel(
    gray: np.ndarray,
    g_d: np.ndarray,
    dg_d: np.ndarray,
    g_i: np.ndarray,
    mode: int,
    p1: np.float32,
    p2: np.float32,
    a: int,
    b: int,
    out: np.ndarray,
) -> None:
    h, w = gray.shape
    e0, e1, e2, e3 = g_d[3], g_d[4], g_d[5], g_d[6]  # even: g_d[3 - k] == g_d[3 + k]
    d1, d2, d3 = dg_d[4], dg_d[5], dg_d[6]  # odd: dg_d[3 - k] == -dg_d[3 + k]
    ring = np.empty((_NS, 3, w), np.float32)  # Ix^2, Iy^2, Ix Iy of the last 13 rows
    vs = np.empty(w + 2 * _RD, np.float32)  # a row smoothed down the column, padded
    vd = np.empty(w + 2 * _RD, np.float32)  # a row differentiated down the column
    pad = np.empty((3, w + 2 * _RI), np.float32)  # the products smoothed down, padded
    sm = np.empty((3, w), np.float32)  # ... and along: M's entries a, c, b
    for p in range(a - _RI, b + _RI):  # gradient rows (reflected at the image's edges)
        q = _reflect(p, h)
        rm3, rm2, rm1 = gray[_reflect(q - 3, h)], gray[_reflect(q - 2, h)], gray[_reflect(q - 1, h)]
        r0 = gray[q]
        rp1, rp2, rp3 = gray[_reflect(q + 1, h)], gray[_reflect(q + 2, h)], gray[_reflect(q + 3, h)]
        for x in range(w):
            u1, v1 = np.float32(rm1[x]), np.float32(rp1[x])
            u2, v2 = np.float32(rm2[x]), np.float32(rp2[x])
            u3, v3 = np.float32(rm3[x]), np.float32(rp3[x])
            vs[_RD + x] = e0 * np.float32(r0[x]) + e1 * (u1 + v1) + e2 * (u2 + v2) + e3 * (u3 + v3)
            vd[_RD + x] = d1 * (v1 - u1) + d2 * (v2 - u2) + d3 * (v3 - u3)
        _pad(vs, _RD, w)
        _pad(vd, _RD, w)
        slot = (p - a + _RI) % _NS
        xx, yy, xy = ring[slot, 0], ring[slot, 1], ring[slot, 2]
        for x in range(w):
            ix = (
                d1 * (vs[x + 4] - vs[x + 2])
                + d2 * (vs[x + 5] - vs[x + 1])
                + d3 * (vs[x + 6] - vs[x])
            )
            iy = (
                e0 * vd[x + 3]
                + e1 * (vd[x + 2] + vd[x + 4])
                + e2 * (vd[x + 1] + vd[x + 5])
                + e3 * (vd[x] + vd[x + 6])
            )
            xx[x] = ix * ix
            yy[x] = iy * iy
            xy[x] = ix * iy
        y = p - _RI  # the output row whose 13 gradient rows are now in the ring
        if y < a:
            continue
        base = y - a  # its first gradient row's slot
        for j in range(3):
            _smooth_rows(ring, base, j, g_i, pad[j], w)
            _smooth_cols(pad[j], g_i, sm[j], w)
        sa, sc, sb = sm[0], sm[1], sm[2]
        o = out[y - a]
        if mode == 0:
            for x in range(w):
                o[x] = (p2 * (sa[x] - p1 * sc[x])) * (p2 * (sc[x] - p1 * sa[x])) - sb[x] * sb[x]
        elif mode == 1:
            for x in range(w):
                tr = sa[x] + sc[x]
                o[x] = sa[x] * sc[x] - sb[x] * sb[x] - p1 * (tr * tr)
        else:
            for x in range(w):
                o[x] = (sa[x] * sc[x] - sb[x] * sb[x]) / (sa[x] + sc[x] + p1)


# ---------------------------------------------------------------------------- maxima


@compiled
def _window_max_at(c: np.ndarray, y0: int, x0: int, r: int) -> bool:
    """Whether ``c[y0, x0]`` is the maximum of its ``(2r + 1)``-square window clipped to
    ``c``; the 3x3 neighbourhood first (it rejects most pixels near a peak at once)."""
    h, w = c.shape
    v = c[y0, x0]
    q = min(r, 1)
    for y in range(max(0, y0 - q), min(h, y0 + q + 1)):
        for x in range(max(0, x0 - q), min(w, x0 + q + 1)):
            if c[y, x] > v:
                return False
    for y in range(max(0, y0 - r), min(h, y0 + r + 1)):
        for x in range(max(0, x0 - r), min(w, x0 + r + 1)):
            if c[y, x] > v:
                return False
    return True


@compiled
def window_maxima(c: np.ndarray, cols: np.ndarray, rows: np.ndarray, r: int) -> np.ndarray:
    """Whether ``c[rows[i], cols[i]]`` is the maximum of its ``(2r + 1)``-square window
    (clipped to ``c``: OpenCV's dilation with a replicated border), bool ``(N,)``. For the
    few pixels of a large image above a threshold (some 3000 in a frame, of which some 20
    pass the 3x3 check: 0.09 ms) instead of a dilation of all of it (0.5 ms)."""
    out = np.empty(len(rows), np.bool_)
    for i in range(len(rows)):
        out[i] = _window_max_at(c, rows[i], cols[i], r)
    return out


# ---------------------------------------------------------------------------- per corner
_WINDOW = 2  # half-size of the thesis' 5x5 descriptor window, pixels


@compiled
def _clip(i: int, n: int) -> int:  # an index clipped to 0..n-1 (the edge pixel repeated)
    return 0 if i < 0 else (n - 1 if i >= n else i)


@compiled
def area(gray: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Thesis 2.5.1 "area" at pixels ``(cols[i], rows[i])`` of grey ``(H, W)``: the 5x5
    window (edge pixels repeated at the border) binarized at ``min + (max - min) / 2``
    (float64), the count of pixels above it; float64 ``(N,)``."""
    h, w = gray.shape
    n = len(rows)
    out = np.zeros(n)
    win = np.empty(25)
    for i in range(n):
        k = 0
        for dr in range(-_WINDOW, _WINDOW + 1):
            r = _clip(rows[i] + dr, h)
            for dc in range(-_WINDOW, _WINDOW + 1):
                win[k] = gray[r, _clip(cols[i] + dc, w)]
                k += 1
        lo, hi = win.min(), win.max()
        level = lo + 0.5 * (hi - lo)
        out[i] = np.count_nonzero(win > level)
    return out


@compiled
def hue(bgr: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Circular mean hue (Matlab ``rgb2hsv`` scale, [0, 1)) of the 5x5 window (edge pixels
    repeated) at pixels ``(cols[i], rows[i])`` of BGR ``(H, W, 3)``; float64 ``(N,)``.

    Per pixel: v = max(b, g, r), delta = v - min; the sextant by the largest channel (blue
    wins ties, then green); achromatic pixels (delta = 0) have hue 0. The mean is that of
    the unit vectors at 2 pi h (0 when they cancel)."""
    h, w = bgr.shape[:2]
    n = len(rows)
    out = np.zeros(n)
    two_pi = 2.0 * np.pi
    for i in range(n):
        s = 0.0
        c = 0.0
        for dr in range(-_WINDOW, _WINDOW + 1):
            r = _clip(rows[i] + dr, h)
            for dc in range(-_WINDOW, _WINDOW + 1):
                q = _clip(cols[i] + dc, w)
                b, g = np.float64(bgr[r, q, 0]), np.float64(bgr[r, q, 1])
                rr = np.float64(bgr[r, q, 2])
                v = max(max(b, g), rr)
                delta = v - min(min(b, g), rr)
                hh = 0.0
                if delta > 0:
                    if v == b:
                        hh = 4.0 + (rr - g) / delta
                    elif v == g:
                        hh = 2.0 + (b - rr) / delta
                    else:
                        hh = (g - b) / delta
                    hh /= 6.0
                s += np.sin(two_pi * hh)
                c += np.cos(two_pi * hh)
        s /= 25.0
        c /= 25.0
        mean = np.arctan2(s, c) / two_pi % 1.0 if np.hypot(s, c) > 1e-12 else 0.0
        out[i] = 0.0 if mean >= 1.0 else mean  # -tiny % 1.0 rounds to 1.0
    return out


@compiled
def subpixel(c: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Offsets (N, 2) (col, row) of the vertex of the parabola through each peak of ``c``
    and its two neighbours along each axis (float64), within +-0.5 px; 0 on an axis where
    the peak is on the image's edge or the parabola does not open downwards."""
    h, w = c.shape
    n = len(rows)
    out = np.zeros((n, 2))
    for i in range(n):
        r, q = rows[i], cols[i]
        f0 = np.float64(c[r, q])  # (numba's float() keeps a float32)
        if 0 < q < w - 1:
            fm, fp = np.float64(c[r, q - 1]), np.float64(c[r, q + 1])
            curv = fm - 2.0 * f0 + fp
            if curv < 0:
                out[i, 0] = min(0.5, max(-0.5, 0.5 * (fm - fp) / curv))
        if 0 < r < h - 1:
            fm, fp = np.float64(c[r - 1, q]), np.float64(c[r + 1, q])
            curv = fm - 2.0 * f0 + fp
            if curv < 0:
                out[i, 1] = min(0.5, max(-0.5, 0.5 * (fm - fp) / curv))
    return out
