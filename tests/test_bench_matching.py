"""The matching benchmark's data and scoring (thesis 2.5 operating conditions, 2.10.2)."""

from __future__ import annotations

import numpy as np
import pytest

import aircraft
from sitl.mesh import load_obj
from sitl.render import Renderer, RenderOptions, SceneObject
from vision.bench.matching import (
    CAMERA,
    DENSE_SEP_PX,
    E_T_TANKER,
    I_S,
    MIN_SEP_PX,
    RANGES,
    TRUE_RADIUS_PX,
    Approach,
    _plant,
    _score,
    _true_corners,
    make_trial,
    open_assignment,
    virtual_analysis,
)
from vision.corners import detect_corners
from vision.matching import gated_assignment, gated_distance_matrix, mutual_nearest_point

FM = aircraft.load_tanker_features()
NOMINAL = np.column_stack([FM.area, FM.hue])


def pair_distances(px: np.ndarray) -> np.ndarray:
    d = np.hypot(*(px[:, None, :] - px[None, :, :]).transpose(2, 0, 1))
    d[np.eye(len(px), dtype=bool)] = np.inf
    return d


def test_synthetic_sets_meet_the_thesis_operating_conditions() -> None:
    """Thesis 2.5: corners > 10% of the width apart, one-frame motion within 3% of it."""
    assert MIN_SEP_PX == pytest.approx(0.10 * CAMERA.width)
    rng = np.random.default_rng(11)
    for _ in range(10):
        trial = make_trial(rng, FM.points_t, NOMINAL, n=10, m=100)
        now = trial.projected(0.0)[:, :2]
        assert pair_distances(now).min() >= MIN_SEP_PX
        moved = np.hypot(*(trial.projected(0.1)[:, :2] - now).T)
        assert moved.max() < 0.03 * CAMERA.width


def test_mnp_and_assignment_agree_when_gates_do_not_share_corners() -> None:
    """At the thesis spacing MNP and the gated assignment give the same result; with dense
    corners they differ, and where they do MNP has mostly discarded (eq 9) a corner whose
    nearest detected corner is nearer to another projected corner."""
    rng = np.random.default_rng(12)
    for _ in range(10):
        trial = make_trial(rng, FM.points_t, NOMINAL, n=10, m=120)
        for i_s in I_S:
            proj = trial.projected(i_s)
            a = mutual_nearest_point(trial.detected, proj, ranges=RANGES).index
            b = gated_assignment(trial.detected, proj, ranges=RANGES).index
            np.testing.assert_array_equal(a, b)
    discards = 0
    for _ in range(20):
        trial = make_trial(rng, FM.points_t, NOMINAL, n=10, m=120, min_sep_px=DENSE_SEP_PX)
        for i_s in I_S:
            proj = trial.projected(i_s)
            a = mutual_nearest_point(trial.detected, proj, ranges=RANGES).index
            b = gated_assignment(trial.detected, proj, ranges=RANGES).index
            err = gated_distance_matrix(trial.detected, proj, ranges=RANGES)
            for k in np.flatnonzero(a != b):
                if a[k] < 0 and np.isfinite(err[k]).any():
                    nearest = int(np.argmin(err[k]))
                    assert np.argmin(err[:, nearest]) != k  # eq 9 fails for it
                    discards += 1
    assert discards > 0


def test_open_assignment_may_leave_corners_unmatched() -> None:
    proj = np.array([[100.0, 100.0, 10.0, 0.5], [300.0, 100.0, 10.0, 0.5]])
    # Err to projected 0: (28/32, 20/24) -> 1.21; to projected 1: (4/32) -> 0.125.
    det = np.array([[128.0, 120.0, 10.0, 0.5], [304.0, 100.0, 10.0, 0.5]])
    np.testing.assert_array_equal(gated_assignment(det, proj, ranges=RANGES).index, [0, 1])
    np.testing.assert_array_equal(open_assignment(det, proj, float(np.sqrt(2))).index, [0, 1])
    np.testing.assert_array_equal(open_assignment(det, proj, 1.0).index, [-1, 1])
    # Two projected corners, one detected between them: one is matched, one stays out.
    det = np.array([[200.0, 100.0, 10.0, 0.5]])
    proj = np.array([[180.0, 100.0, 10.0, 0.5], [225.0, 100.0, 10.0, 0.5]])
    np.testing.assert_array_equal(open_assignment(det, proj, float(np.sqrt(2))).index, [0, -1])


def test_score_follows_the_thesis_definitions() -> None:
    """CNIC: the planted corner left unmatched; INIC: true detected corners not assigned
    to their own projected corner (missed or wrong), whatever the matcher."""
    truth = np.array([2, -1, 0, 5])
    assert _score(np.array([2, -1, 0, 5]), truth, 1) == (1, 0, 0, 0)
    assert _score(np.array([2, 7, 1, -1]), truth, 1) == (0, 2, 1, 1)
    # A true corner given to the planted projected corner: its own is then missed.
    assert _score(np.array([-1, 2, 0, 5]), truth, 1) == (0, 1, 0, 1)


@pytest.fixture(scope="module")
def rendered() -> tuple[Approach, Renderer, list[SceneObject]]:
    mesh = load_obj(aircraft.data_path("KC135", "mesh.obj"))
    scene = [SceneObject("tanker", mesh, E_T_TANKER, FM.points_t, FM.hue)]
    renderer = Renderer(CAMERA, RenderOptions(markers=True, noise_sigma=2.0), seed=3)
    return Approach(np.array([0.3, 1.0, 2.0, 4.0, 5.0])), renderer, scene


def test_virtual_ground_truth_and_planted_point(
    rendered: tuple[Approach, Renderer, list[SceneObject]],
) -> None:
    approach, renderer, scene = rendered
    rng = np.random.default_rng(13)
    for t_star in (2.0, 9.0):
        C_T_E = approach.C_T_E(t_star)
        frame = renderer.render(C_T_E, scene)
        corners = detect_corners(frame.image, method="harris", refine="vertex")
        px, vis = renderer.feature_truth(C_T_E, scene, 0)
        own = _true_corners(px, vis, corners.points)
        assert np.count_nonzero(own >= 0) >= 0.8 * np.count_nonzero(vis)  # markers are found
        assert (own[~vis] == -1).all()
        hit = own >= 0
        assert len(np.unique(own[hit])) == np.count_nonzero(hit)
        gap = np.hypot(*(corners.points[own[hit]] - px[hit]).T)
        assert gap.max() < TRUE_RADIUS_PX
        tanker = frame.label == 0
        point_c, desc = _plant(rng, frame.image, frame.depth, tanker, corners.points, px[vis])
        q = CAMERA.project(point_c[None])[0]
        assert tanker[int(round(q[1])), int(round(q[0]))]
        d = np.hypot(*(corners.points - q).T)
        assert d.min() >= 5.0 - 1e-9 and np.count_nonzero(d <= 25.0) >= 1
        assert np.hypot(*(px[vis] - q).T).min() >= 15.0 - 1e-9
        assert 0 <= desc[0] <= 25 and 0 <= desc[1] < 1


def test_virtual_analysis_table() -> None:
    v = virtual_analysis(seed=0, T_R=12.0, approaches=1)
    assert v["frames"] == 12 and v["i_s"] == list(I_S)
    assert 9.0 <= v["n_projected_mean"] <= 10.0  # 9 model corners and the planted one
    disp = np.asarray(v["median_displacement_px_by_i"])
    assert (np.diff(disp) > 0).all() and disp[0] < 0.03 * CAMERA.width
    for name in ("mnp", "mcd", "lsa"):
        assert len(v[name]["inic"]) == len(I_S) and len(v[name]["cnic"]) == len(I_S)
        assert all(0.0 <= c <= 1.0 for c in v[name]["cnic"])
        assert all(0.0 <= x <= 9.0 for x in v[name]["inic"])
        assert v[name]["inic_mean"] == pytest.approx(np.mean(v[name]["inic"]))
        assert v[name]["inic"][-1] > v[name]["inic"][0]  # worse as P^ drifts away
