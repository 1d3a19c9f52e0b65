"""The compiled cornerness kernel (vision.corners_jit) against OpenCV's filters."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from fresh_process import run_in_fresh_process

from vision import corners_jit as cj
from vision.corners import (
    _cornerness,  # the filters' single-block kernel: the reference
    _gaussian_kernels,
    _harris_factors,
    corner_area,
    corner_hue,
    detect_corners,
    harris_response,
    load_kernels,
    noble_response,
)

G_D, DG_D = _gaussian_kernels(1.0)
G_I, _ = _gaussian_kernels(2.0)


def scene(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    """uint8 grey: smooth noise, rectangles and a disc (corners, edges and flat parts)."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(40, 200, size=shape), (0, 0), 1.5)
    h, w = shape
    img[h // 4 : h // 2, w // 5 : w // 2] = 230
    img[h // 2 : 3 * h // 4, w // 2 : 4 * w // 5] = 20
    cv2.circle(img, (w // 3, 2 * h // 3), max(1, min(h, w) // 6), 180, -1)
    return np.clip(img, 0, 255).astype(np.uint8)


def modes(k: float) -> list[tuple[str, int, float, float, float]]:
    """(method, kernel mode, p1, p2, k) for Harris at ``k`` and Noble."""
    factors = _harris_factors(k)
    if factors is None:
        harris = ("harris", cj.HARRIS, k, 0.0, k)
    else:
        harris = ("harris", cj.HARRIS_PRODUCT, factors[0], factors[1], k)
    return [harris, ("noble", cj.NOBLE, 1e-6, 0.0, k)]


@pytest.mark.parametrize("shape", [(7, 7), (8, 11), (40, 300), (480, 640)])
@pytest.mark.parametrize("k", [0.04, 0.3])  # the product form, and the plain eq 7
def test_kernel_equals_the_filters_to_float32_rounding(shape: tuple[int, int], k: float) -> None:
    gray = scene(shape)
    assert cj.supported(gray, len(G_D), len(G_I))
    for method, mode, p1, p2, kk in modes(k):
        ref = _cornerness(gray, method, 1.0, 2.0, kk, 1e-6).astype(np.float64)
        got = cj.cornerness_rows(gray, G_D, DG_D, G_I, mode, p1, p2, 0, shape[0])
        assert got.dtype == np.float32 and got.shape == shape
        # float32 sums in another order: a few ulps of the largest response (k = 0.3
        # subtracts two large terms: cancellation, 10x more)
        tol = (2e-6 if k < 0.25 else 2e-5) * np.abs(ref).max()
        np.testing.assert_allclose(got, ref, rtol=0, atol=tol)


def test_rows_are_the_whole_images_rows_bit_for_bit() -> None:
    gray = scene((120, 90), seed=3)
    for _, mode, p1, p2, _ in modes(0.04):
        whole = cj.cornerness_rows(gray, G_D, DG_D, G_I, mode, p1, p2, 0, 120)
        for a, b in ((0, 1), (0, 7), (5, 40), (57, 120), (119, 120)):
            part = cj.cornerness_rows(gray, G_D, DG_D, G_I, mode, p1, p2, a, b)
            np.testing.assert_array_equal(part, whole[a:b])


def test_the_responses_take_the_kernel_for_uint8_and_the_filters_otherwise() -> None:
    gray = scene((60, 80), seed=5)
    compiled = cj.cornerness_rows(gray, G_D, DG_D, G_I, *modes(0.04)[0][1:4], 0, 60)
    np.testing.assert_array_equal(harris_response(gray), compiled)
    as_float = gray.astype(np.float32)  # same values, another dtype: the filters
    np.testing.assert_array_equal(
        harris_response(as_float), _cornerness(as_float, "harris", 1.0, 2.0, 0.04, 0.0)
    )
    np.testing.assert_array_equal(  # another scale: the filters (the kernel has 7/13 taps)
        noble_response(gray, sigma_i=1.5), _cornerness(gray, "noble", 1.0, 1.5, 0.0, 1e-6)
    )


def test_supported_needs_uint8_2d_contiguous_and_7_px() -> None:
    gray = scene((20, 20))
    assert cj.supported(gray, 7, 13)
    assert not cj.supported(gray, 7, 11)  # another sigma_i
    assert not cj.supported(gray.astype(np.uint16), 7, 13)
    assert not cj.supported(gray[:, ::2], 7, 13)  # strided
    assert not cj.supported(gray[:6], 7, 13)  # one reflection would not reach
    assert cj.supported(gray[:7, :7].copy(), 7, 13)


def test_subpixel_is_the_vertex_of_a_parabola_and_zero_at_the_edge() -> None:
    r, q = np.mgrid[0:12, 0:20]
    c = (100.0 - (q - 10.3) ** 2 - 2.0 * (r - 5.8) ** 2).astype(np.float32)
    cols, rows = np.array([10, 0, 10, 19]), np.array([6, 6, 0, 11])
    off = cj.subpixel(c, cols, rows)
    np.testing.assert_allclose(off[0], [0.3, -0.2], atol=1e-5)  # exact for a parabola
    assert off[1, 0] == 0.0 and off[2, 1] == 0.0 and off[3].tolist() == [0.0, 0.0]
    # a valley (curvature >= 0) gives no offset; a far vertex is clipped to half a pixel
    assert cj.subpixel(-c, cols[:1], rows[:1]).tolist() == [[0.0, 0.0]]
    ramp = (q * 10.0 - 0.01 * q**2 - 0.01 * r**2).astype(np.float32)
    assert cj.subpixel(ramp, cols[:1], rows[:1])[0, 0] == 0.5


def test_descriptors_of_no_points_are_empty() -> None:
    bgr = np.dstack([scene((20, 30))] * 3)
    for fn in (corner_area, corner_hue):
        out = fn(bgr, np.zeros((0, 2)))
        assert out.shape == (0,) and out.dtype == np.float64


def test_window_maxima_equals_the_dilation_with_ties_and_borders() -> None:
    rng = np.random.default_rng(7)
    c = np.round(rng.random((30, 41)) * 6).astype(np.float32)  # many equal values
    rows, cols = (a.ravel() for a in np.indices(c.shape))
    for r in (0, 1, 3, 12):
        dilated = cv2.dilate(
            c, np.ones((2 * r + 1, 2 * r + 1), np.uint8), borderType=cv2.BORDER_REPLICATE
        )
        got = cj.window_maxima(c, cols, rows, r).reshape(c.shape)
        np.testing.assert_array_equal(got, c == dilated)


def test_load_kernels_compiles_what_a_camera_frame_needs() -> None:
    """After start-up's load_kernels, a 640x480 BGR frame, whole or in a region of
    interest, compiles nothing more (the first frames would wait seconds for it). In a new
    process: here earlier tests may have compiled those signatures already."""
    run_in_fresh_process("test_corners_jit", "_check_load_kernels")


def _check_load_kernels() -> None:
    load_kernels()
    kernels = (cj._kernel, cj.area, cj.hue, cj.subpixel, cj.window_maxima)
    before = [len(k.signatures) for k in kernels]
    frame = np.dstack([scene((480, 640), seed=s) for s in (1, 2, 3)])
    assert len(detect_corners(frame, min_distance=6)) > 0
    assert len(detect_corners(frame, min_distance=6, roi=(100, 80, 500, 400))) > 0
    assert [len(k.signatures) for k in kernels] == before
