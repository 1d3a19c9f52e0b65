"""Harris / Noble corners (thesis 2.4) and the corner area and hue descriptors (2.5.1)."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage

from vision.bench import corners as bench_corners
from vision.corners import (
    CornerInputError,
    CornerMethod,
    Corners,
    _blockwise,  # the row-block driver and the single-block kernels, to check the blocking
    _cornerness,
    _local_maxima,
    _maxima,
    corner_area,
    corner_hue,
    detect_corners,
    harris_response,
    noble_response,
)

METHODS: tuple[CornerMethod, ...] = ("harris", "noble")
SQUARE = 20  # chessboard square, pixels


def chessboard(rows: int = 6, cols: int = 8, square: int = SQUARE) -> np.ndarray:
    """uint8 chessboard; its inner X-junctions sit at (k * square - 0.5) px on each axis."""
    r, c = np.indices((rows * square, cols * square))
    return (((r // square + c // square) % 2) * 255).astype(np.uint8)


def chessboard_junctions(rows: int = 6, cols: int = 8, square: int = SQUARE) -> np.ndarray:
    jc, jr = np.meshgrid(np.arange(1, cols), np.arange(1, rows))
    return np.column_stack((jc.ravel(), jr.ravel())) * square - 0.5


def render_polygon(
    vertices: np.ndarray, shape: tuple[int, int], fg: float = 200.0, bg: float = 40.0
) -> np.ndarray:
    """Exact-coverage rendering (8x8 supersampling); pixel (c, r) covers [c-0.5, c+0.5]."""
    ss = 8
    big = np.zeros((shape[0] * ss, shape[1] * ss), np.uint8)
    fine = np.round(((vertices + 0.5) * ss - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(big, [fine], 1, lineType=cv2.LINE_8, shift=4)
    cover: np.ndarray = big.reshape(shape[0], ss, shape[1], ss).mean(axis=(1, 3))
    return (bg + (fg - bg) * cover).astype(np.float32)


def textured_scene(seed: int, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    """Random polygons on a smooth background with noise, uint8 grey (no exact ties)."""
    rng = np.random.default_rng(seed)
    img = np.asarray(cv2.GaussianBlur(rng.uniform(60, 160, size=shape), (0, 0), 8.0), np.float64)
    for _ in range(15):
        centre = rng.uniform([20, 20], [shape[1] - 20, shape[0] - 20])
        quad = centre + rng.uniform(-25, 25, size=(4, 2))
        cv2.fillPoly(img, [np.round(quad).astype(np.int32)], float(rng.uniform(0, 255)))
    img += rng.normal(0.0, 2.0, size=shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def nearest(points: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each target, the distance (px) to and index of the nearest point."""
    d = np.linalg.norm(targets[:, None, :] - points[None, :, :], axis=2)
    return d.min(axis=1), d.argmin(axis=1)


@pytest.fixture
def one_opencv_thread() -> Iterator[None]:
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield
    cv2.setNumThreads(before)


# ---------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("method", METHODS)
def test_chessboard_junctions_found_exactly(method: CornerMethod) -> None:
    img = chessboard()
    c = detect_corners(img, method=method)
    truth = chessboard_junctions()
    assert len(c) == len(truth)  # one corner per junction: plateaus of equal C merge
    dist, _ = nearest(c.points, truth)
    assert dist.max() < 0.05  # symmetric X-junctions: no localisation bias, px


@pytest.mark.parametrize("method", METHODS)
def test_polygon_vertices_within_1px(method: CornerMethod) -> None:
    vertices = np.array([[60.3, 50.7], [250.2, 70.4], [230.6, 190.1], [90.8, 170.9]])
    img = render_polygon(vertices, (240, 320))
    c = detect_corners(img, method=method, refine="vertex")
    assert len(c) == 4
    dist, _ = nearest(c.points, vertices)
    assert dist.max() < 1.0  # px
    # The plain maximum of C lies inside each corner (the known Harris bias), < 2.5 px away.
    c0 = detect_corners(img, method=method)
    dist0, idx0 = nearest(c0.points, vertices)
    assert len(c0) == 4 and dist0.max() < 2.5
    contour = vertices.astype(np.float32).reshape(-1, 1, 2)
    for p in c0.points[idx0]:
        assert cv2.pointPolygonTest(contour, (float(p[0]), float(p[1])), False) > 0


@pytest.mark.parametrize("method", METHODS)
def test_transposed_image_gives_transposed_corners(method: CornerMethod) -> None:
    img = textured_scene(1)
    fn = harris_response if method == "harris" else noble_response
    r, rt = fn(img), fn(np.ascontiguousarray(img.T))
    np.testing.assert_allclose(rt, r.T, rtol=0, atol=1e-5 * float(np.abs(r).max()))
    c = detect_corners(img, method=method)
    ct = detect_corners(np.ascontiguousarray(img.T), method=method)
    assert len(c) > 20 and len(ct) == len(c)
    dist, _ = nearest(ct.points[:, ::-1], c.points)
    assert dist.max() < 1e-3  # px


@pytest.mark.parametrize("method", METHODS)
def test_integer_shift_moves_corners_by_the_shift(method: CornerMethod) -> None:
    img = np.full((240, 320), 30, np.uint8)
    img[20:220, 20:300] = textured_scene(2, (200, 280))
    shifted = np.full_like(img, 30)
    shifted[7:, 3:] = img[:-7, :-3]  # content moves +3 columns, +7 rows
    c = detect_corners(img, method=method)
    cs = detect_corners(shifted, method=method)
    dist, _ = nearest(cs.points, c.points + [3.0, 7.0])
    assert len(c) > 20 and np.mean(dist < 1e-3) > 0.95


# ---------------------------------------------------------------------------- closed forms


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_linear_ramp_closed_form(dtype: type) -> None:
    # I = a col + b row: I_x = a, I_y = b exactly, so M = [[a^2, ab], [ab, b^2]],
    # det M = 0, Tr M = a^2 + b^2: Harris = -k (a^2 + b^2)^2, Noble = 0.
    a, b, k = 0.7, -0.4, 0.04
    rows, cols = np.indices((60, 80))
    img: np.ndarray = np.asarray(a * cols + b * rows + 100.0, dtype=dtype)
    inner = (slice(12, -12), slice(12, -12))  # beyond the kernels' reach of the border
    harris = harris_response(img, k=k)[inner]
    np.testing.assert_allclose(harris, -k * (a * a + b * b) ** 2, rtol=1e-4)
    assert np.abs(noble_response(img)[inner]).max() < 1e-5


def _reference_harris(img: np.ndarray, sd: float, si: float, k: float) -> np.ndarray:
    """Eq 6-7 by scipy.ndimage in float64, kernels built from their definition here."""

    def kernels(s: float) -> tuple[np.ndarray, np.ndarray]:
        x = np.arange(-np.ceil(3 * s), np.ceil(3 * s) + 1)
        g = np.exp(-(x**2) / (2 * s * s))
        g /= g.sum()
        dg = x * g / np.sum(x * x * g)  # correlation kernel, unit slope on a ramp
        return g, dg

    g, dg = kernels(sd)
    gi, _ = kernels(si)
    f = img.astype(np.float64)
    ix = ndimage.correlate1d(
        ndimage.correlate1d(f, dg, axis=1, mode="mirror"), g, axis=0, mode="mirror"
    )
    iy = ndimage.correlate1d(
        ndimage.correlate1d(f, g, axis=1, mode="mirror"), dg, axis=0, mode="mirror"
    )

    def smooth(z: np.ndarray) -> np.ndarray:
        return ndimage.correlate1d(
            ndimage.correlate1d(z, gi, axis=1, mode="mirror"), gi, axis=0, mode="mirror"
        )

    sxx, syy, sxy = smooth(ix * ix), smooth(iy * iy), smooth(ix * iy)
    return sxx * syy - sxy**2 - k * (sxx + syy) ** 2


@pytest.mark.parametrize(
    ("shape", "k"),
    [
        ((240, 320), 0.05),
        ((480, 640), 0.04),
        ((701, 97), 0.25),
        ((240, 320), 0.0),
        ((240, 320), 0.3),
        ((240, 320), -0.02),
    ],
)
def test_harris_matches_independent_float64_reference(shape: tuple[int, int], k: float) -> None:
    # (480, 640) and (701, 97) are computed in several row blocks, (240, 320) in one;
    # 0 < k <= 1/4 takes the product form of eq 7, other k the direct one.
    img = textured_scene(3, shape)
    ref = _reference_harris(img, 1.3, 2.5, k)
    ours = harris_response(img, sigma_d=1.3, sigma_i=2.5, k=k)
    assert ours.dtype == np.float32 and ours.shape == img.shape
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-4 * np.abs(ref).max())


def test_noble_is_det_over_trace() -> None:
    # Noble * (Tr + eps) - k Tr^2 = Harris, with Tr from two Harris evaluations:
    # H(k1) - H(k2) = (k2 - k1) Tr^2.
    img = textured_scene(4)
    h0 = harris_response(img, k=0.0).astype(np.float64)  # det M
    h1 = harris_response(img, k=0.1).astype(np.float64)
    tr = np.sqrt(np.maximum((h0 - h1) / 0.1, 0.0))
    noble = noble_response(img, eps=1.0).astype(np.float64)
    strong = tr > 0.05 * tr.max()
    np.testing.assert_allclose(noble[strong], (h0 / (tr + 1.0))[strong], rtol=2e-3)


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])  # compiled kernel, filters
def test_row_blocks_and_threads_equal_whole_frame(one_opencv_thread: None, dtype: type) -> None:
    img = cv2.resize(textured_scene(5), (640, 480)).astype(dtype)
    whole = harris_response(img), noble_response(img)  # one thread: one block
    if dtype == np.float32:  # the filters' path: the single-block kernel itself
        for w, m in zip(whole, METHODS, strict=True):
            np.testing.assert_array_equal(w, _cornerness(img, m, 1.0, 2.0, 0.04, 1e-6))
    cv2.setNumThreads(2)
    parallel = harris_response(img), noble_response(img)
    for w, p in zip(whole, parallel, strict=True):
        np.testing.assert_array_equal(p, w)
    np.testing.assert_array_equal(_blockwise(img, "harris", 1.0, 2.0, 0.04, 0.0)[0], whole[0])
    assert _blockwise(img, "harris", 1.0, 2.0, 0.04, 0.0)[1] == whole[0].max()  # the peak
    # the maxima at or above a level: a few candidates checked one by one (99th
    # percentile), or many (median) from one dilation; the same as the dilation's
    c = whole[0]
    for md in (1, 6, 20):
        for q in (99, 50):
            level = float(np.percentile(c, q))
            expected = np.nonzero((_local_maxima(c, 2 * md + 1) > 0) & (c >= np.float32(level)))
            rows, cols = _maxima(c, level, md)
            np.testing.assert_array_equal(rows, expected[0])
            np.testing.assert_array_equal(cols, expected[1])
            assert len(rows) > 0
    parallel_corners = detect_corners(img, min_distance=6)
    cv2.setNumThreads(1)
    single_corners = detect_corners(img, min_distance=6)
    assert len(single_corners) > 50
    np.testing.assert_array_equal(parallel_corners.points, single_corners.points)


def test_input_types_agree() -> None:
    img = textured_scene(6)
    r8 = harris_response(img)
    for other in (img.astype(np.float32), img.astype(np.float64), img.astype(np.uint16)):
        np.testing.assert_allclose(harris_response(other), r8, rtol=0, atol=1e-5 * r8.max())
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    np.testing.assert_array_equal(harris_response(bgr), r8)
    cg, cc = detect_corners(img), detect_corners(bgr)
    np.testing.assert_array_equal(cg.points, cc.points)


def test_strongest_corners_agree_with_cv2_corner_harris() -> None:
    img = textured_scene(7)
    cv = cv2.cornerHarris(img, 7, 3, 0.04)  # box window of std 2.0 ~ our sigma_i = 2
    peaks = (cv == cv2.dilate(cv, np.ones((7, 7), np.uint8))) & (cv > 0.01 * cv.max())
    r, c = np.nonzero(peaks)
    top = np.argsort(-cv[r, c])[:20]
    cv_points = np.column_stack((c[top], r[top])).astype(np.float64)
    ours = detect_corners(img, max_corners=40).points
    dist, _ = nearest(ours, cv_points)
    assert np.mean(dist <= 2.0) >= 0.8  # different kernels, same corners (px)


# ---------------------------------------------------------------------------- flat images


@pytest.mark.parametrize(
    "img",
    [
        np.full((50, 60), 7, np.uint8),
        np.full((50, 60), 0.3, np.float64),
        np.zeros((50, 60, 3), np.uint8),
        np.full((1, 1), 5.0, np.float32),
    ],
)
def test_constant_image_has_zero_response_and_no_corners(img: np.ndarray) -> None:
    for fn in (harris_response, noble_response):
        r = fn(img)
        assert r.shape == img.shape[:2] and np.all(r == 0)
    for method in METHODS:
        c = detect_corners(img, method=method, relative_threshold=0.0)
        assert len(c) == 0 and c.points.shape == (0, 2)


# ---------------------------------------------------------------------------- detection


@pytest.mark.parametrize("shape", [(1, 2), (2, 1), (3, 3), (5, 40), (9, 9)])
def test_tiny_images_work_with_every_refinement(shape: tuple[int, int]) -> None:
    img = (np.arange(shape[0] * shape[1]).reshape(shape) * 37 % 251).astype(np.uint8)
    for refine in ("none", "parabola", "vertex"):
        c = detect_corners(img, refine=refine, relative_threshold=0.0)
        assert np.all(np.isfinite(c.points))
        assert np.all((c.points >= -0.5) & (c.points <= np.array(shape[::-1]) - 0.5))


def test_sorted_max_corners_min_distance_and_thresholds() -> None:
    img = textured_scene(8)
    c = detect_corners(img, refine="none", min_distance=4)
    assert len(c) > 20
    assert np.all(np.diff(c.response) <= 0)
    cheb = np.abs(c.points[:, None, :] - c.points[None, :, :]).max(axis=2)
    np.fill_diagonal(cheb, np.inf)
    assert cheb.min() > 4
    top = detect_corners(img, refine="none", min_distance=4, max_corners=5)
    np.testing.assert_array_equal(top.points, c.points[:5])
    strict = detect_corners(img, refine="none", min_distance=4, relative_threshold=0.2)
    assert 0 < len(strict) < len(c) and strict.response.min() >= 0.2 * c.response[0] * (1 - 1e-6)
    none = detect_corners(img, threshold=2.0 * c.response[0])
    assert len(none) == 0


def test_subpixel_refinement_stays_within_half_pixel() -> None:
    img = textured_scene(9)
    raw = detect_corners(img, refine="none")
    sub = detect_corners(img)
    np.testing.assert_array_equal(raw.response, sub.response)
    off = sub.points - raw.points
    assert np.abs(off).max() <= 0.5 and np.abs(off).max() > 0.05


# ---------------------------------------------------------------------------- area and hue


def test_area_of_bright_quadrant_matches_hand_count() -> None:
    img = np.full((40, 40), 20, np.uint8)
    img[20:, 20:] = 220  # bright quadrant, corner pixel (col, row) = (20, 20)
    points = np.array([[20, 20], [19, 19], [22, 22], [20, 30], [5, 5], [21.4, 19.6]])
    # window rows/cols 18..22: bright 3x3 = 9; 17..21: 2x2 = 4; 20..24: flat -> 0;
    # on the vertical edge: 5 rows x 3 cols = 15; flat background: 0; (21, 20): 3x4 = 12
    np.testing.assert_array_equal(corner_area(img, points), [9, 4, 0, 15, 0, 12])
    c = detect_corners(img)
    assert len(c) == 1
    np.testing.assert_array_equal(c.area, corner_area(img, c.points))


def test_area_threshold_is_half_the_range() -> None:
    img = (np.arange(25).reshape(5, 5) * 10).astype(np.uint8)  # 0, 10, ..., 240
    # level = 0 + (240 - 0) / 2 = 120; ones are 130..240 (strictly above): 12
    assert corner_area(img, [[2, 2]])[0] == 12
    assert corner_area(img.astype(np.float64) * 0.5 - 3.0, [[2, 2]])[0] == 12  # exact in binary


def test_area_at_image_border_repeats_edge() -> None:
    img = np.zeros((10, 10), np.uint8)
    img[0, 0] = 255
    # window rows/cols -2..2 clipped to 0: pixel (0, 0) repeated 3 x 3 = 9 times
    assert corner_area(img, [[0, 0]])[0] == 9


@pytest.mark.parametrize(
    ("bgr", "hue"), [((0, 0, 255), 0.0), ((0, 255, 0), 1 / 3), ((255, 0, 0), 2 / 3)]
)
def test_hue_of_primary_patches(bgr: tuple[int, int, int], hue: float) -> None:
    img = np.zeros((20, 20, 3), np.uint8)
    img[:] = bgr
    h = corner_hue(img, [[10, 10], [0, 0]])
    np.testing.assert_allclose(h, hue, atol=1e-12)


def test_hue_matches_opencv_hsv_on_uniform_patches() -> None:
    rng = np.random.default_rng(10)
    colours = rng.uniform(0.05, 1.0, size=(50, 3)).astype(np.float32)
    img = np.repeat(np.repeat(colours[None, :, :], 5, axis=0), 5, axis=1)  # 5 x 250 x 3
    points = np.column_stack((np.arange(50) * 5 + 2, np.full(50, 2)))
    ref = np.asarray(cv2.cvtColor(colours[None], cv2.COLOR_BGR2HSV), np.float64)[0, :, 0] / 360
    dist = np.abs((corner_hue(img, points) - ref + 0.5) % 1.0 - 0.5)
    assert dist.max() < 1e-5


def test_hue_mean_is_circular_and_grey_is_zero() -> None:
    img = np.zeros((5, 5, 3), np.float64)
    img.reshape(-1, 3)[:13] = (0.0, 0.12, 1.0)  # BGR: hue 0.02
    img.reshape(-1, 3)[13:] = (0.12, 0.0, 1.0)  # BGR: hue 0.98
    h = float(corner_hue(img, [[2, 2]])[0])
    assert min(h, 1.0 - h) < 0.002  # the arithmetic mean would be ~0.5
    assert corner_hue(np.full((5, 5), 99, np.uint8), [[2, 2]])[0] == 0.0
    assert corner_hue(np.full((5, 5, 3), 99, np.uint8), [[2, 2]])[0] == 0.0


def test_detected_corners_carry_hue() -> None:
    img = np.zeros((60, 60, 3), np.uint8)
    img[:] = (0, 80, 0)
    img[20:40, 20:40] = (0, 250, 0)  # bright green square on dark green: hue 1/3 throughout
    c = detect_corners(img)
    assert len(c) == 4
    np.testing.assert_allclose(c.hue, 1 / 3, atol=1e-9)
    assert np.all(detect_corners(img[:, :, 1].copy()).hue == 0.0)


# ---------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("img", "match"),
    [
        (np.zeros((0, 5), np.uint8), "empty"),
        (np.zeros((4, 4, 0), np.uint8), r"shape \(4, 4, 0\)"),
        (np.zeros(16, np.uint8), r"shape \(16,\)"),
        (np.zeros((4, 4, 4), np.uint8), r"shape \(4, 4, 4\)"),
        (np.zeros((2, 4, 4, 3), np.uint8), r"shape \(2, 4, 4, 3\)"),
        (np.zeros((4, 4), np.int64), "int64"),
        (np.zeros((4, 4), bool), "bool"),
        (np.array([[0.0, np.nan], [1.0, 2.0]]), "1 non-finite"),
        (np.full((3, 3, 3), np.inf, np.float32), "27 non-finite"),
    ],
)
def test_bad_images_raise(img: np.ndarray, match: str) -> None:
    for call in (
        lambda: harris_response(img),
        lambda: noble_response(img),
        lambda: detect_corners(img),
        lambda: corner_area(img, [[0, 0]]),
        lambda: corner_hue(img, [[0, 0]]),
    ):
        with pytest.raises(CornerInputError, match=match):
            call()


def test_intensities_that_overflow_float32_raise() -> None:
    img = np.full((8, 8), -3e9)
    img[2, 3] = 0.0
    for call in (harris_response, noble_response, detect_corners):
        with pytest.raises(CornerInputError, match=r"reach 3e\+09"):
            call(img)
    assert corner_area(img, [[3, 2]])[0] == 1  # the descriptors do not overflow


def test_bad_parameters_raise() -> None:
    img = textured_scene(11, (40, 40))
    with pytest.raises(ValueError, match="'harriss'"):
        detect_corners(img, method="harriss")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'parabolic'"):
        detect_corners(img, refine="parabolic")  # type: ignore[arg-type]
    cases = [
        (lambda: harris_response(img, sigma_d=0.0), "sigma_d.*0.0"),
        (lambda: harris_response(img, sigma_i=-1.0), "sigma_i.*-1.0"),
        (lambda: noble_response(img, sigma_d=float("nan")), "sigma_d.*nan"),
        (lambda: noble_response(img, eps=0.0), "eps.*0.0"),
        (lambda: harris_response(img, k=float("inf")), "k must be finite.*inf"),
        (lambda: detect_corners(img, sigma_i=0.0), "sigma_i"),
        (lambda: detect_corners(img, relative_threshold=1.5), "relative_threshold.*1.5"),
        (lambda: detect_corners(img, threshold=float("nan")), "threshold.*nan"),
        (lambda: detect_corners(img, min_distance=0), "min_distance.*0"),
        (lambda: detect_corners(img, min_distance=2.5), "min_distance.*2.5"),  # type: ignore[arg-type]
        (lambda: detect_corners(img, max_corners=0), "max_corners.*0"),
        (lambda: corner_area(img, [[1.0, 2.0, 3.0]]), r"\(1, 3\)"),
        (lambda: corner_area(img, [[np.nan, 2.0]]), "non-finite"),
        (lambda: corner_area(img, [[40.0, 2.0]]), r"\(40, 2\)"),
        (lambda: corner_hue(img, [[3.0, -0.6]]), r"\(3, -0.6\)"),
    ]
    for call, match in cases:
        with pytest.raises(CornerInputError, match=match):
            call()


def test_corners_shape_check() -> None:
    with pytest.raises(ValueError, match="Corners needs"):
        Corners(np.zeros((3, 2)), np.zeros(3), np.zeros(2), np.zeros(3))


# ---------------------------------------------------------------------------- benchmark


def test_benchmark_writes_the_published_keys(tmp_path: Path) -> None:
    out = tmp_path / "corners.json"
    assert bench_corners.main(["--json", str(out), "--repeats", "2", "--seed", "3"]) == 0
    data = json.loads(out.read_text(encoding="utf-8"))
    for det in ("harris", "noble", "opencv_harris"):
        for size in ("320x240", "640x480"):
            entry = data[det][size]
            assert entry["median_ms"] > 0 and entry["detect_median_ms"] > 0
            assert entry["ratio_to_opencv"] > 0
        assert 0.0 <= data["repeatability"][det] <= 1.0
        assert data["repeatability_n"][det] > 0
    assert data["harris"]["640x480"]["n_corners"] > 0


def test_benchmark_scene_is_deterministic() -> None:
    a, b = bench_corners.make_scene(320, 240, 0), bench_corners.make_scene(320, 240, 0)
    c = bench_corners.make_scene(320, 240, 1)
    assert a.shape == (240, 320, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)


# ---------------------------------------------------------------------------- region of interest


def _in_box(points: np.ndarray, roi: tuple[int, int, int, int]) -> np.ndarray:
    px = np.floor(points + 0.5)
    return (px[:, 0] >= roi[0]) & (px[:, 1] >= roi[1]) & (px[:, 0] < roi[2]) & (px[:, 1] < roi[3])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("roi", [(40, 30, 200, 150), (0, 0, 90, 240), (160, 0, 320, 100)])
def test_roi_gives_the_whole_frame_corners_inside_it(
    method: CornerMethod, roi: tuple[int, int, int, int]
) -> None:
    """With an absolute threshold the region's corners are the whole frame's corners whose
    pixel lies inside: same pixels, responses (to float32 rounding) and descriptors (border
    regions too)."""
    bgr = cv2.cvtColor(textured_scene(21), cv2.COLOR_GRAY2BGR)
    bgr[..., 2] = np.roll(bgr[..., 2], 3, axis=1)  # some colour for the hue
    thr = 1e3 if method == "harris" else 1e-1
    full = detect_corners(bgr, method=method, threshold=thr, relative_threshold=0.0, refine="none")
    sub = detect_corners(
        bgr, method=method, threshold=thr, relative_threshold=0.0, refine="none", roi=roi
    )
    inside = _in_box(full.points, roi)
    assert 0 < len(sub) == int(inside.sum()) < len(full)
    np.testing.assert_array_equal(sub.points, full.points[inside])
    # float32 filters: SIMD lanes fall on other columns in the region (1 ulp)
    np.testing.assert_allclose(sub.response, full.response[inside], rtol=1e-6)
    np.testing.assert_array_equal(sub.area, full.area[inside])
    np.testing.assert_array_equal(sub.hue, full.hue[inside])
    sub_p = detect_corners(bgr, method=method, threshold=thr, relative_threshold=0.0, roi=roi)
    full_p = detect_corners(bgr, method=method, threshold=thr, relative_threshold=0.0)
    np.testing.assert_allclose(sub_p.points, full_p.points[inside], atol=1e-4)  # sub-pixel


def test_roi_relative_threshold_and_max_corners_refer_to_the_region() -> None:
    img = textured_scene(22)
    roi = (100, 60, 220, 180)
    full = detect_corners(img, relative_threshold=0.0, refine="none")
    sub = detect_corners(img, max_corners=5, relative_threshold=0.0, refine="none", roi=roi)
    inside = full.response[_in_box(full.points, roi)]
    np.testing.assert_allclose(sub.response, inside[:5], rtol=1e-6)  # the region's 5 strongest
    rel = detect_corners(img, relative_threshold=0.5, refine="none", roi=roi)
    assert len(rel) and rel.response.min() >= 0.5 * inside.max()
    assert np.all(_in_box(rel.points, roi))
    whole = detect_corners(img, roi=(0, 0, 320, 240))
    np.testing.assert_array_equal(whole.points, detect_corners(img).points)


def test_roi_on_a_flat_region_is_empty() -> None:
    img = textured_scene(23)
    img[:60, :80] = 100
    assert len(detect_corners(img, roi=(0, 0, 40, 30))) == 0


@pytest.mark.parametrize(
    "roi",
    [(0, 0, 0, 10), (10, 0, 5, 10), (-1, 0, 10, 10), (0, 0, 41, 10), (0, 0, 10), (0.5, 0, 10, 10),
     (True, 0, 10, 10), 7],
)  # fmt: skip
def test_bad_roi_raises(roi: object) -> None:
    img = textured_scene(11, (40, 40))
    with pytest.raises(CornerInputError, match=r"roi must be .*got " + re.escape(repr(roi))):
        detect_corners(img, roi=roi)  # type: ignore[arg-type]


def test_many_tied_maxima_keep_one_per_junction() -> None:
    """A fine chessboard: thousands of equal-response maxima (the plateau rule's dilation
    path), still one corner per X-junction."""
    img = chessboard(60, 80, 6)
    truth = chessboard_junctions(60, 80, 6)
    c = detect_corners(img, min_distance=2)
    assert len(c) == len(truth) == 59 * 79
    k = np.round((c.points + 0.5) / 6.0)  # the junction (col, row) index of each corner
    assert np.abs(k * 6.0 - 0.5 - c.points).max() < 0.2
    assert len(np.unique(k, axis=0)) == len(truth)
