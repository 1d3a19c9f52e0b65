"""Point matching (thesis 2.5): MNP (eq 9), MCD (eq 10, Table 3) and the gated assignment."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

import aircraft
from vision.bench.matching import accuracy, make_trial
from vision.matching import (
    MatchingError,
    MatchResult,
    gated_assignment,
    gated_distance_matrix,
    mutual_nearest_point,
    thesis_ranges,
)
from vision.matching_jit import mnp_index
from vision.matching_mcd import maximum_clique_matching

SIZE = (640, 480)
RANGES = thesis_ranges(SIZE)  # (32 px, 24 px, 5, 0.1)
Matcher = Callable[[np.ndarray, np.ndarray], MatchResult]
MATCHERS: dict[str, Matcher] = {
    "mnp": lambda d, p: mutual_nearest_point(d, p, ranges=RANGES),
    "mcd": lambda d, p: maximum_clique_matching(d, p, T_P=40.0, T_R=3.0),
    "lsa": lambda d, p: gated_assignment(d, p, ranges=RANGES),
}


def model_set(rng: np.random.Generator, n: int = 10, min_sep: float = 60.0) -> np.ndarray:
    """n projected corners (n, 4) spread over the image at least ``min_sep`` px apart."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform((40, 40), (600, 440))
        if all(np.hypot(*(p - q)) >= min_sep for q in pts):
            pts.append(p)
    return np.column_stack([np.array(pts), rng.integers(5, 20, n), rng.random(n)])


def eq9_literal(err: np.ndarray) -> np.ndarray:
    """Thesis Table 2 / eq 9 read literally, with loops (test reference)."""
    n, m = err.shape
    min_c = [min(err[:, j]) for j in range(m)]
    index = [int(np.argmin(err[:, j])) for j in range(m)]
    min_r = [min(err[i, :]) for i in range(n)]
    out = np.full(n, -1)
    for j in range(m):
        if np.isfinite(min_c[j]) and min_c[j] == min_r[index[j]] and out[index[j]] < 0:
            out[index[j]] = j
    return out


# --- recovery -------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(MATCHERS))
def test_exact_recovery_on_permuted_noise_free_set(name: str) -> None:
    rng = np.random.default_rng(1)
    proj = model_set(rng)
    perm = rng.permutation(10)
    res = MATCHERS[name](proj[perm], proj)
    # detected row k is projected row perm[k], so projected i sits at argsort(perm)[i]
    np.testing.assert_array_equal(res.index, np.argsort(perm))
    np.testing.assert_array_equal(res.G_PM, proj[:, :2])
    assert res.n_matched == 10 and res.matched.all()


@pytest.mark.parametrize("name", list(MATCHERS))
def test_recovery_with_noise_shift_and_clutter(name: str) -> None:
    rng = np.random.default_rng(2)
    correct = 0
    for _ in range(20):
        proj = model_set(rng)
        true = proj.copy()
        true[:, :2] += rng.normal(0.0, 1.0, (10, 2)) + rng.uniform(-6, 6, 2)  # noise + motion
        clutter = np.column_stack(
            [rng.uniform((0, 0), SIZE, (90, 2)), rng.integers(0, 26, 90), rng.random(90)]
        )
        det = np.vstack([true, clutter])
        perm = rng.permutation(100)
        res = MATCHERS[name](det[perm], proj)
        correct += int(np.count_nonzero(res.index == np.argsort(perm)[:10]))
    assert correct >= 0.9 * 200, correct


@pytest.mark.parametrize("name", list(MATCHERS))
def test_projected_corner_without_true_match_stays_unmatched(name: str) -> None:
    """CNIC: the corner's true position is not detected; nothing is guessed for it."""
    rng = np.random.default_rng(3)
    proj = model_set(rng)
    det = np.delete(proj, 4, axis=0)
    det[:, :2] += rng.normal(0.0, 0.5, (9, 2))
    res = MATCHERS[name](det, proj)
    assert res.index[4] == -1
    assert np.isnan(res.G_PM[4]).all()
    np.testing.assert_array_equal(np.delete(res.index, 4), np.arange(9))


# --- MNP: eq 9 and the gate ------------------------------------------------------------


def test_eq9_hand_made_3x4() -> None:
    """Detected 0 and 1 are both nearest projected 0: only the nearer (1) is assigned, and
    0 is discarded even though it lies inside projected 1's gate too."""
    proj = np.array([[100.0, 100.0], [120.0, 100.0], [300.0, 300.0]])
    det = np.array(
        [
            [108.0, 100.0],  # 8 px from p0, 12 px from p1: nearest p0, but p0 has a nearer one
            [103.0, 100.0],  # 3 px from p0: mutual nearest
            [301.0, 302.0],  # p2
            [400.0, 400.0],  # outside every gate
        ]
    )
    ranges = (20.0, 20.0, np.inf, np.inf)
    res = mutual_nearest_point(det, proj, ranges=ranges)
    np.testing.assert_array_equal(res.index, [1, -1, 2])
    err = gated_distance_matrix(det, proj, ranges=ranges)
    np.testing.assert_array_equal(eq9_literal(err), res.index)
    # A plain nearest-point rule would have given detected 0 to p0 as well (the thesis'
    # reason for eq 9): both columns 0 and 1 have their minimum in row 0.
    assert list(np.argmin(err, axis=0)[:2]) == [0, 0]
    # The gated assignment instead moves detected 0 to projected 1.
    np.testing.assert_array_equal(gated_assignment(det, proj, ranges=ranges).index, [1, 0, 2])


def test_gated_distance_closed_form() -> None:
    proj = np.array([[10.0, 20.0, 8.0, 0.2]])
    det = np.array([[13.0, 24.0, 10.0, 0.25], [10.0, 20.0, 14.0, 0.2]])
    err = gated_distance_matrix(det, proj, ranges=(6.0, 8.0, 5.0, 0.1), weights=(1, 1, 1, 1))
    expected = np.sqrt((3 / 6) ** 2 + (4 / 8) ** 2 + (2 / 5) ** 2 + (0.05 / 0.1) ** 2)
    np.testing.assert_allclose(err[0, 0], expected)
    assert err[0, 1] == np.inf  # area 6 > 5 outside the hypercube


def test_hypercube_gate_on_area_and_hue() -> None:
    proj = np.array([[100.0, 100.0, 10.0, 0.30]])
    ranges = (32.0, 24.0, 5.0, 0.1)
    for area, hue, ok in [(14.0, 0.35, True), (16.0, 0.30, False), (10.0, 0.45, False)]:
        det = np.array([[101.0, 100.0, area, hue]])
        for fn in (mutual_nearest_point, gated_assignment):
            res = fn(det, proj, ranges=ranges)
            assert (res.index[0] == 0) == ok, (fn.__name__, area, hue)
    # With (k, 2) arrays the area and hue gates are off.
    res = mutual_nearest_point(np.array([[101.0, 100.0]]), proj[:, :2], ranges=ranges)
    assert res.index[0] == 0
    # The gate is a box in u, v: 30 px in u passes (du = 32), 30 px in v does not (dv = 24).
    assert mutual_nearest_point([[130.0, 100.0, 10, 0.3]], proj, ranges=ranges).index[0] == 0
    assert mutual_nearest_point([[100.0, 130.0, 10, 0.3]], proj, ranges=ranges).index[0] == -1


def test_gate_uses_distance_weights_for_choice() -> None:
    """Weights change which in-gate corner is nearest; area only gates by default."""
    proj = np.array([[100.0, 100.0, 10.0, 0.5]])
    det = np.array([[104.0, 100.0, 10.0, 0.5], [102.0, 100.0, 14.0, 0.5]])
    ranges = (32.0, 24.0, 5.0, 0.1)
    assert mutual_nearest_point(det, proj, ranges=ranges).index[0] == 1
    res = mutual_nearest_point(det, proj, ranges=ranges, weights=(1, 1, 1, 0))
    assert res.index[0] == 0


def test_circular_hue() -> None:
    proj = np.array([[100.0, 100.0, 10.0, 0.98]])
    ranges = (32.0, 24.0, 5.0, 0.1)
    near = np.array([[101.0, 100.0, 10.0, 0.01]])  # 0.03 apart on the hue circle
    far = np.array([[101.0, 100.0, 10.0, 0.50]])
    assert mutual_nearest_point(near, proj, ranges=ranges).index[0] == 0
    assert mutual_nearest_point(far, proj, ranges=ranges).index[0] == -1
    err = gated_distance_matrix(near, proj, ranges=ranges, weights=(0, 0, 0, 1))
    np.testing.assert_allclose(err[0, 0], 0.03 / 0.1)
    # Hue 1.01 is hue 0.01.
    wrapped = near.copy()
    wrapped[0, 3] = 1.01
    np.testing.assert_allclose(
        gated_distance_matrix(wrapped, proj, ranges=ranges, weights=(0, 0, 0, 1)), err
    )


def test_image_size_gives_thesis_ranges() -> None:
    assert thesis_ranges((320, 240)) == (16.0, 12.0, 5.0, 0.1)
    proj = np.array([[100.0, 100.0, 10.0, 0.3]])
    det = np.array([[115.0, 100.0, 10.0, 0.3], [100.0, 113.0, 10.0, 0.3]])
    res = mutual_nearest_point(det, proj, image_size=(320, 240))
    assert res.index[0] == 0  # 15 px in u is inside 16, 13 px in v is outside 12


# --- MCD -----------------------------------------------------------------------------


def test_mcd_rigid_configuration_beats_nearest_decoy() -> None:
    """The model moved 10 px; a decoy sits 3 px from projected 0. MCD keeps the rigid set."""
    proj = np.array([[100.0, 100.0], [200.0, 100.0], [200.0, 180.0], [100.0, 180.0]])
    true = proj + [10.0, 0.0]
    det = np.vstack([[103.0, 101.0], true])  # decoy first
    res = maximum_clique_matching(det, proj, T_P=20.0, T_R=2.0)
    np.testing.assert_array_equal(res.index, [1, 2, 3, 4])
    # Mutual nearest point takes the decoy for projected 0.
    assert mutual_nearest_point(det, proj, ranges=(20.0, 20.0, np.inf, np.inf)).index[0] == 0


def test_mcd_rigidity_threshold_units_are_pixels() -> None:
    proj = np.array([[100.0, 100.0], [200.0, 100.0], [150.0, 200.0]])
    det = proj.copy()
    det[1, 0] += 4.0  # stretch one side by 4 px
    strict = maximum_clique_matching(det, proj, T_P=20.0, T_R=3.0)
    loose = maximum_clique_matching(det, proj, T_P=20.0, T_R=5.0)
    assert strict.n_matched == 2  # point 1 breaks rigidity at 3 px
    assert loose.n_matched == 3


def test_mcd_greedy_table3_picks_max_degree_first() -> None:
    """Two rigid groups: the larger clique (higher degrees) wins over the smaller one."""
    proj = np.array([[0.0, 0.0], [50.0, 0.0], [0.0, 50.0], [50.0, 50.0]]) + 100.0
    big = proj + [5.0, 0.0]  # rigid with all four
    det = np.vstack([proj[:2] + [-5.0, 0.0], big])  # a smaller rigid pair, listed first
    res = maximum_clique_matching(det, proj, T_P=12.0, T_R=1.0)
    np.testing.assert_array_equal(res.index, [2, 3, 4, 5])


def test_mcd_graph_size_cap() -> None:
    rng = np.random.default_rng(4)
    det = rng.uniform(0, 100, (200, 2))
    proj = rng.uniform(0, 100, (20, 2))
    with pytest.raises(MatchingError, match="max_vertices"):
        maximum_clique_matching(det, proj, T_P=1000.0, T_R=2.0, max_vertices=100)


# --- properties ----------------------------------------------------------------------

coords = st.integers(0, 2**31 - 1)


@settings(max_examples=40, deadline=None)
@given(coords, st.integers(0, 30), st.integers(0, 12))
def test_one_to_one_and_permutation_consistent(seed: int, m: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    det = np.column_stack(
        [rng.uniform(0, 200, (m, 2)), rng.integers(0, 26, m), rng.random(m)]
    ).reshape(m, 4)
    proj = np.column_stack(
        [rng.uniform(0, 200, (n, 2)), rng.integers(0, 26, n), rng.random(n)]
    ).reshape(n, 4)
    perm = rng.permutation(m)
    inv = np.argsort(perm)
    pperm = rng.permutation(n)
    for name, fn in MATCHERS.items():
        res = fn(det, proj)
        matched = res.index[res.index >= 0]
        assert len(np.unique(matched)) == len(matched), name  # one-to-one
        assert res.index.shape == (n,) and ((res.index >= -1) & (res.index < m)).all()
        # Permuting detected rows relabels the indices; permuting projected rows permutes
        # the result.
        relabelled = np.full(n, -1)
        relabelled[res.index >= 0] = inv[matched]
        np.testing.assert_array_equal(fn(det[perm], proj).index, relabelled, name)
        np.testing.assert_array_equal(fn(det, proj[pperm]).index, res.index[pperm], name)


@settings(max_examples=40, deadline=None)
@given(coords, st.integers(1, 40), st.integers(1, 12))
def test_mnp_equals_literal_eq9_and_pairs_are_mutual(seed: int, m: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    det = np.column_stack([rng.uniform(0, 150, (m, 2)), rng.integers(0, 26, m), rng.random(m)])
    proj = np.column_stack([rng.uniform(0, 150, (n, 2)), rng.integers(0, 26, n), rng.random(n)])
    res = mutual_nearest_point(det, proj, ranges=RANGES)
    err = gated_distance_matrix(det, proj, ranges=RANGES)
    np.testing.assert_array_equal(res.index, eq9_literal(err))
    for i, j in res.pairs:
        assert err[i, j] == err[i].min() == err[:, j].min() < np.inf


@settings(max_examples=30, deadline=None)
@given(coords, st.integers(1, 25), st.integers(1, 10))
def test_gated_assignment_is_maximum_then_minimum_cost(seed: int, m: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    det = rng.uniform(0, 120, (m, 2))
    proj = rng.uniform(0, 120, (n, 2))
    res = gated_assignment(det, proj, ranges=RANGES)
    err = gated_distance_matrix(det, proj, ranges=RANGES)
    finite = np.isfinite(err)
    best = maximum_bipartite_matching(csr_matrix(finite.astype(np.int8)), perm_type="column")
    assert res.n_matched == np.count_nonzero(best >= 0)
    assert all(np.isfinite(err[i, j]) for i, j in res.pairs)
    if res.n_matched == min(n, m):  # then every row or column is used: cost is optimal
        r, c = linear_sum_assignment(np.where(finite, err, 1e9))
        np.testing.assert_allclose(err[res.pairs[:, 0], res.pairs[:, 1]].sum(), err[r, c].sum())


# --- result type and bad input -------------------------------------------------------


def test_match_result_layout() -> None:
    det = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    res = MatchResult.from_index([2, -1, 0], det)
    np.testing.assert_array_equal(res.G_PM[[0, 2]], [[5.0, 6.0], [1.0, 2.0]])
    assert np.isnan(res.G_PM[1]).all()
    np.testing.assert_array_equal(res.G_PM_flat[[0, 1, 4, 5]], [5.0, 6.0, 1.0, 2.0])
    np.testing.assert_array_equal(res.pairs, [[0, 2], [2, 0]])
    np.testing.assert_array_equal(res.matched, [True, False, True])
    assert res.n_matched == 2
    with pytest.raises(ValueError, match="G_PM"):
        MatchResult(np.zeros(3, dtype=np.intp), np.zeros((2, 2)))


@pytest.mark.parametrize("name", list(MATCHERS))
@pytest.mark.parametrize(("m", "n"), [(0, 5), (5, 0), (0, 0)])
def test_empty_sets_give_all_unmatched(name: str, m: int, n: int) -> None:
    rng = np.random.default_rng(5)
    det = rng.uniform(0, 100, (m, 4))
    proj = rng.uniform(0, 100, (n, 4))
    res = MATCHERS[name](det, proj)
    assert res.index.shape == (n,) and (res.index == -1).all()
    assert res.G_PM.shape == (n, 2)
    res = MATCHERS[name](np.zeros((0,)), proj)  # an empty list is accepted too
    assert (res.index == -1).all()


@pytest.mark.parametrize("name", list(MATCHERS))
def test_non_finite_rows_are_never_matched(name: str) -> None:
    rng = np.random.default_rng(6)
    proj = model_set(rng, n=5)
    det = proj.copy()
    det[1, 0] = np.nan
    det[2, 3] = np.inf
    proj_bad = proj.copy()
    proj_bad[3, 1] = np.nan  # e.g. a model corner behind the camera
    with np.errstate(all="raise"):  # no floating-point warnings either
        res = MATCHERS[name](det, proj_bad)
    # A row with any non-finite value is out, even for MCD, which does not use the hue.
    np.testing.assert_array_equal(res.index, [0, -1, -1, -1, 4])


@pytest.mark.parametrize("name", list(MATCHERS))
def test_duplicates_stay_one_to_one(name: str) -> None:
    rng = np.random.default_rng(7)
    proj = model_set(rng, n=4)
    det = np.vstack([proj, proj[1]])  # detected corner 1 twice
    res = MATCHERS[name](det, proj)
    assert res.index[1] in (1, 4)
    np.testing.assert_array_equal(res.index[[0, 2, 3]], [0, 2, 3])
    res = MATCHERS[name](proj, np.vstack([proj, proj[2]]))  # projected corner 2 twice
    assert sorted(res.index[[2, 4]].tolist()) == [-1, 2]
    np.testing.assert_array_equal(res.index[[0, 1, 3]], [0, 1, 3])


def test_mnp_tie_goes_to_lowest_index() -> None:
    proj = np.array([[100.0, 100.0]])
    det = np.array([[104.0, 100.0], [96.0, 100.0]])  # equidistant
    assert mutual_nearest_point(det, proj, ranges=RANGES).index[0] == 0


@pytest.mark.parametrize(
    ("det", "proj", "match"),
    [
        (np.zeros((3, 3)), np.zeros((2, 4)), r"detected .*\(3, 3\)"),
        (np.zeros((3, 4)), np.zeros((2, 2, 2)), r"projected .*\(2, 2, 2\)"),
        (np.zeros((3, 4)), np.zeros((2, 2)), r"same columns.*\(3, 4\).*\(2, 2\)"),
        ([["a", "b"]], np.zeros((2, 2)), "detected must be a numeric array"),
    ],
)
def test_bad_shapes_raise(det: object, proj: object, match: str) -> None:
    for name, fn in MATCHERS.items():
        with pytest.raises(MatchingError, match=match):
            fn(det, proj)  # type: ignore[arg-type]
        assert issubclass(MatchingError, ValueError), name


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"ranges": (-1.0, 10.0, 5.0, 0.1)}, r"ranges .*-1\.0"),
        ({"ranges": (10.0, 0.0, 5.0, 0.1)}, r"ranges .*0\.0"),
        ({"ranges": (np.inf, 10.0, 5.0, 0.1)}, "ranges .*inf"),
        ({"ranges": (10.0, np.nan, 5.0, 0.1)}, "ranges .*nan"),
        ({"ranges": (10.0, 10.0)}, r"ranges .*\(10\.0, 10\.0\)"),
        ({"ranges": RANGES, "image_size": SIZE}, "not both"),
        ({}, "image_size"),
        ({"image_size": (0, 480)}, r"image_size .*\(0, 480\)"),
        ({"ranges": RANGES, "weights": (1, -1, 0, 0)}, r"weights .*-1"),
        ({"ranges": RANGES, "weights": (0, 0, 0, 0)}, r"weights .*\(0, 0, 0, 0\)"),
    ],
)
def test_bad_gate_parameters_raise(kwargs: dict[str, object], match: str) -> None:
    det = np.zeros((3, 4))
    proj = np.zeros((2, 4))
    for fn in (mutual_nearest_point, gated_assignment, gated_distance_matrix):
        with pytest.raises(MatchingError, match=match):
            fn(det, proj, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("T_P", "T_R", "match"),
    [(-5.0, 2.0, "T_P .*-5.0"), (10.0, -1e-3, "T_R .*-0.001"), (10.0, np.nan, "T_R .*nan"),
     (0.0, 2.0, "T_P .*0.0"), ("x", 2.0, "T_P .*'x'")],
)  # fmt: skip
def test_bad_mcd_thresholds_raise(T_P: float, T_R: float, match: str) -> None:
    with pytest.raises(MatchingError, match=match):
        maximum_clique_matching(np.zeros((3, 2)), np.zeros((2, 2)), T_P=T_P, T_R=T_R)


# --- the benchmark's ground truth ----------------------------------------------------


def test_benchmark_trial_ground_truth() -> None:
    fm = aircraft.load_tanker_features()
    nominal = np.column_stack([fm.area, fm.hue])
    rng = np.random.default_rng(8)
    for _ in range(5):
        trial = make_trial(rng, fm.points_t, nominal, n=10, m=120)
        assert trial.detected.shape == (120, 4)
        proj0 = trial.projected(0.0)  # no motion: the true image positions
        true = trial.truth >= 0
        assert np.count_nonzero(~true) == 1
        gap = np.hypot(*(trial.detected[trial.truth[true], :2] - proj0[true, :2]).T)
        assert gap.max() < 5.0  # 1 px corner noise
        nm = proj0[trial.no_match, :2]
        assert np.hypot(*(trial.detected[:, :2] - nm).T).min() >= 3.0  # nothing detected there
        moved = np.hypot(*(trial.projected(1.0)[:, :2] - proj0[:, :2]).T)
        assert np.median(moved) > 5.0  # the projected set drifts with i
    acc = accuracy(seed=0, trials=2, T_R=8.0)
    for name in ("mnp", "mcd", "lsa"):
        assert 0.0 <= acc[name]["cnic"] <= 1.0
        assert 0.0 <= acc[name]["inic"] <= 9.0
        assert acc[name]["inic"] == pytest.approx(acc[name]["wrong"] + acc[name]["missed"])


def test_mnp_selection_equals_eq9_by_argmin_with_ties() -> None:
    """The compiled selection against eq 9 written with numpy's argmin (first on ties)."""
    rng = np.random.default_rng(11)
    for _ in range(500):
        n, m = int(rng.integers(1, 12)), int(rng.integers(1, 12))
        err = np.round(rng.random((n, m)) * 4.0)  # many exact ties
        err[rng.random((n, m)) < 0.3] = np.inf
        j_r = np.argmin(err, axis=1)
        first = np.argmin(err[:, j_r], axis=0)
        ok = (first == np.arange(n)) & (err[np.arange(n), j_r] < np.inf)
        np.testing.assert_array_equal(mnp_index(err), np.where(ok, j_r, -1))
