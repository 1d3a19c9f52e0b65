"""Refueling chain on frames drawn by the SITL renderer, scored against the exact truth."""

from __future__ import annotations

import logging
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

import aircraft
from companion.chain import ChainError, ChainOptions, ChainResult, RefuelChain
from companion.config import parse_config
from sitl.mesh import load_obj
from sitl.render import Renderer, RenderOptions, SceneObject
from vision.camera import PinholeCamera, camera_mount
from vision.corners import detect_corners
from vision.feature_model import FeatureModel
from vision.geometry import invert_transform, transform_from_pose

CAM = PinholeCamera.from_hfov(np.radians(70), 640, 480)
C_T_U = camera_mount([5.0, 0.0, -0.5], 0.0, np.radians(12), 0.0)  # the refuel scenario's
E_T_T = transform_from_pose([0.0, 0.0, -6000.0], 0.0, 0.0, 0.0)


@cache
def model() -> FeatureModel:
    return aircraft.load_tanker_features()


@cache
def renderer() -> Renderer:
    return Renderer(CAM, RenderOptions(markers=True))


@cache
def tanker() -> SceneObject:
    mesh = load_obj(aircraft.data_path("KC135", "mesh.obj"))
    return SceneObject("tanker", mesh, E_T_T, model().points_t, model().hue)


def frame(
    behind_m: float, seed: int, sigma_m: float = 0.1, sigma_rad: float = 0.002
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image, true C_T_T and a prediction perturbed by ``sigma_m`` / ``sigma_rad`` (in T)
    with the UAV ``behind_m`` back, 10 m below, a few metres aside, attitude ~1 deg."""
    rng = np.random.default_rng(seed)
    E_T_U = transform_from_pose(
        [-behind_m, rng.uniform(-2, 2), -5990.0 + rng.uniform(-1, 1)], *rng.normal(0, 0.02, 3)
    )
    C_T_E = C_T_U @ invert_transform(E_T_U)
    image = renderer().render(C_T_E, [tanker()], truth=False).image
    C_T_T = C_T_E @ E_T_T
    pred = C_T_T @ transform_from_pose(rng.normal(0, sigma_m, 3), *rng.normal(0, sigma_rad, 3))
    return image, C_T_T, pred


def uav_position_error(C_T_T_est: np.ndarray, C_T_T_true: np.ndarray) -> np.ndarray:
    """Error (3,) metres of the UAV (camera) position in the tanker frame."""
    return invert_transform(C_T_T_est)[:3, 3] - invert_transform(C_T_T_true)[:3, 3]


@pytest.mark.parametrize(("matcher", "pose"), [("mnp", "lhm"), ("mnp", "glsdc")])
def test_chain_pose_against_render_truth(matcher: str, pose: str) -> None:
    chain = RefuelChain(CAM, model(), matcher, pose)
    errors = []
    for k, behind in enumerate((50.0, 45.0, 40.0)):
        image, truth, pred = frame(behind, k)
        res = chain.process(image, 0.1 * k, pred)
        assert res.valid, res.reason
        assert res.pose is not None and res.pose.updated
        assert res.n_matched >= 6 and res.n_corners >= res.n_matched
        assert res.index.shape == (len(model()),) and np.sum(res.index >= 0) == res.n_matched
        assert set(res.timings_ms) == {"corners", "project", "match", "pose", "total"}
        assert res.timings_ms["total"] >= res.timings_ms["corners"] > 0
        errors.append(float(np.linalg.norm(uav_position_error(res.pose.C_T_T, truth))))
    assert max(errors) < 0.5, errors  # metres, UAV position relative to the tanker


def test_close_range_and_poor_prediction_degrade_gracefully() -> None:
    """At 35 m, or with a 0.3 m / 0.3 deg prediction error, MNP can give a tail marker (the
    nearest to the camera, where a prediction error moves the projection most) a wrong
    neighbour 8-10 px away that the pose absorbs (red markers share hue 0 with grey
    corners, so the hue gate cannot tell them apart): still valid, within a metre."""
    chain = RefuelChain(CAM, model())
    cases = [(35.0, 3, 0.1, 0.002), (35.0, 4, 0.1, 0.002), (50.0, 10, 0.3, 0.005)]
    cases.append((40.0, 11, 0.3, 0.005))
    for behind, seed, s_m, s_rad in cases:
        image, truth, pred = frame(behind, seed, sigma_m=s_m, sigma_rad=s_rad)
        res = chain.process(image, 0.0, pred)
        assert res.valid and res.pose is not None, res.reason
        assert np.linalg.norm(uav_position_error(res.pose.C_T_T, truth)) < 1.0


def test_mcd_matcher_runs_and_flags_when_short() -> None:
    chain = RefuelChain(CAM, model(), "mcd", "glsdc")
    image, truth, pred = frame(50.0, 0)
    res = chain.process(image, 0.0, pred)
    assert res.n_matched >= 1
    if res.valid:
        assert res.pose is not None
        assert np.linalg.norm(uav_position_error(res.pose.C_T_T, truth)) < 2.0
    else:
        assert res.reason


def test_bad_frames_and_predictions_are_flagged_never_raised(
    caplog: pytest.LogCaptureFixture,
) -> None:
    chain = RefuelChain(CAM, model())
    image, truth, pred = frame(45.0, 1)
    good = chain.process(image, 0.0, pred)
    assert good.valid and good.pose is not None
    cases = {
        "empty": (np.zeros((0, 0, 3), np.uint8), pred, "corrupt or empty"),
        "none": (None, pred, "corrupt or empty"),
        "size": (np.zeros((240, 320, 3), np.uint8), pred, "camera is 640x480"),
        "float_nan": (np.full((480, 640, 3), np.nan), pred, "corner detection failed"),
        "black": (np.zeros((480, 640, 3), np.uint8), pred, "no corners"),
        "int64": (image.astype(np.int64), pred, "corner detection failed"),
        "rgba": (np.zeros((480, 640, 4), np.uint8), pred, "corner detection failed"),
        "nan_pred": (image, np.full((4, 4), np.nan), "prediction C_T_T is not a finite pose"),
        "behind": (image, transform_from_pose([-50.0, 0, 0], 0, 0, 0), "in front of the camera"),
        "far_pred": (image, pred @ transform_from_pose([0, 30.0, 0], 0, 0, 0), "too few matches"),
    }
    with caplog.at_level(logging.WARNING):
        for name, (img, p, why) in cases.items():
            res = chain.process(img, 1.0, p)
            assert not res.valid, name
            assert why in res.reason, (name, res.reason)
            if name != "nan_pred" and name != "behind":
                # The previous estimate comes back, flagged as not updated.
                assert res.pose is not None and not res.pose.updated, name
                np.testing.assert_array_equal(res.pose.t_c, good.pose.t_c)
    assert "refuel chain: frame at t=1.000 s not used" in caplog.text


def test_first_frame_without_history_returns_the_prediction_flagged() -> None:
    chain = RefuelChain(CAM, model())
    _, _, pred = frame(45.0, 2)
    res = chain.process(np.zeros((480, 640, 3), np.uint8), 0.0, pred)
    assert not res.valid and res.pose is not None and not res.pose.updated
    np.testing.assert_allclose(res.pose.C_T_T, pred)
    assert chain.process(None, 0.0, np.full((4, 4), np.nan)).pose is None


def test_config_choices_and_bad_options() -> None:
    cfg = parse_config('[refuel]\nmatcher = "mcd"\npose = "glsdc"\n[camera]\nf_px = 300.0\n')
    chain = RefuelChain.from_config(cfg, model())
    assert (chain.matcher, chain.pose_method, chain.camera.f) == ("mcd", "glsdc", 300.0)
    with pytest.raises(ChainError, match="'sift'"):
        RefuelChain(CAM, model(), matcher="sift")
    with pytest.raises(ChainError, match="'pnp'"):
        RefuelChain(CAM, model(), pose="pnp")
    with pytest.raises(ChainError, match="gate_fraction"):
        ChainOptions(gate_fraction=0.0)
    with pytest.raises(ChainError, match="max_residual_px"):
        ChainOptions(max_residual_px=float("nan"))
    with pytest.raises(ChainError, match="lhm_restart_px must be > 0; got 0.0"):
        ChainOptions(lhm_restart_px=0.0)


def test_chain_pose_feeds_the_ekf_mv_measurement() -> None:
    from companion.ekf import mv_covariance_e, mv_position_e

    rng = np.random.default_rng(5)
    E_T_U = transform_from_pose([-50.0, 1.0, -5990.0], *rng.normal(0, 0.02, 3))
    C_T_E = C_T_U @ invert_transform(E_T_U)
    image = renderer().render(C_T_E, [tanker()], truth=False).image
    res = RefuelChain(CAM, model()).process(image, 0.0, C_T_E @ E_T_T)
    assert res.valid and res.pose is not None
    p_e = mv_position_e(E_T_T, res.pose.C_T_T, C_T_U)
    assert np.linalg.norm(p_e - E_T_U[:3, 3]) < 0.5  # metres, the UAV CG in E
    assert np.trace(mv_covariance_e(E_T_T, res.pose.C_T_T, res.n_matched)) < 0.05


def test_corner_region_of_interest_around_the_prediction() -> None:
    """The corners are looked for in the predicted projection's box plus the margin (every
    corner taken as a match lies inside it), and the pose is the whole frame's."""
    from vision.feature_model import project_features

    image, truth, pred = frame(45.0, 7)
    roi_chain = RefuelChain(CAM, model())
    res = roi_chain.process(image, 0.0, pred)
    full = RefuelChain(CAM, model(), options=ChainOptions(roi_margin_fraction=None))
    ref = full.process(image, 0.0, pred)
    assert res.valid and ref.valid and ref.roi is None and res.roi is not None
    c0, r0, c1, r1 = res.roi
    mdl = model()
    px, vis = project_features(mdl.points_t, pred, CAM, 0.0, mdl.normals_t, mdl.view_cos)
    margin = 0.07 * np.array([640, 480])
    lo, hi = px[vis].min(axis=0) - margin, px[vis].max(axis=0) + margin
    assert (c0, r0) == (max(int(np.floor(lo[0])), 0), max(int(np.floor(lo[1])), 0))
    assert (c1, r1) == (min(int(np.ceil(hi[0])) + 1, 640), min(int(np.ceil(hi[1])) + 1, 480))
    assert (c1 - c0) * (r1 - r0) < 0.9 * 640 * 480  # a real cut
    pts = res.corners_px
    assert np.all((pts[:, 0] >= c0 - 0.5) & (pts[:, 0] < c1) & (pts[:, 1] >= r0 - 0.5))
    assert np.all(pts[:, 1] < r1) and res.n_corners <= ref.n_corners
    assert res.pose is not None and ref.pose is not None
    err = np.linalg.norm(uav_position_error(res.pose.C_T_T, truth))
    err_ref = np.linalg.norm(uav_position_error(ref.pose.C_T_T, truth))
    assert err < 0.5 and abs(err - err_ref) < 0.05, (err, err_ref)  # metres


def test_region_of_interest_falls_back_to_the_whole_frame_and_checks_its_margin() -> None:
    image, _, pred = frame(45.0, 8)
    aside = pred.copy()
    aside[1, 3] += 200.0  # 200 m to the side at 45 m range: no model point in view
    chain = RefuelChain(CAM, model())
    res = chain.process(image, 0.0, aside)
    assert not res.valid and res.roi is None and res.n_corners > 0  # the whole frame
    again = chain.process(image, 1.0, pred)  # after a lost frame: the whole frame again
    assert again.valid and again.roi is None
    tracked = chain.process(image, 1.1, aside)  # tracking: the prior's and the last pose's
    assert tracked.valid and tracked.roi is not None  # box (the last estimate recovers it)
    for bad in (0.0, 0.04, 1.5, float("nan")):
        with pytest.raises(ChainError, match=f"roi_margin_fraction.*got {bad!r}"):
            ChainOptions(roi_margin_fraction=bad)
    with pytest.raises(ChainError, match="got 0.15"):
        ChainOptions(roi_margin_fraction=0.15, gate_fraction=0.2)


def test_second_start_and_repeated_correspondences_cost_no_extra_estimate() -> None:
    """The last estimate is tried as a second start only when it projects the model more
    than ``second_start_px`` from the prediction, and a pass that matches the same corners
    as an earlier one reuses its estimate: ``solves`` counts the estimator calls."""
    image, truth, pred = frame(45.0, 12)
    chain = RefuelChain(CAM, model())
    calls = 0
    estimate = chain._estimate

    def counted(*args: object) -> object:
        nonlocal calls
        calls += 1
        return estimate(*args)  # type: ignore[arg-type]

    chain._estimate = counted  # type: ignore[method-assign]
    first = chain.process(image, 0.0, pred)
    assert first.valid and first.pose is not None and first.solves == calls >= 1
    # again from the estimate itself: the two starts coincide, one pass, no new correspondences
    calls = 0
    again = chain.process(image, 0.1, first.pose.C_T_T)
    assert again.valid and again.solves == calls == 1, (again.solves, calls)
    # from a prediction 0.5 m below the last estimate: both starts are tried; the rematch
    # passes that find the same matches as the first cost nothing
    calls = 0
    off = first.pose.C_T_T @ transform_from_pose([0.0, 0.0, 0.5], 0.0, 0.0, 0.0)
    both = chain.process(image, 0.2, off)
    assert both.valid and both.solves == calls
    assert both.pose is not None
    assert np.linalg.norm(uav_position_error(both.pose.C_T_T, truth)) < 0.5
    # within a frame, a pass from another start that matches the same corners gets the
    # estimate already made, without calling the estimator
    c = detect_corners(image, max_corners=200, min_distance=6)
    detected = np.column_stack([c.points, c.area, c.hue])
    timings = dict.fromkeys(("corners", "project", "match", "pose", "total"), 0.0)
    chain._outcomes.clear()
    calls = 0
    a = chain._solve(detected, (pred[:3, :3], pred[:3, 3]), timings)
    n_first = calls
    near = pred @ transform_from_pose([0.0, 0.0, 0.01], 0.0, 0.0, 0.0)  # 1 cm: same matches
    b = chain._solve(detected, (near[:3, :3], near[:3, 3]), timings)
    assert n_first >= 1 and calls == n_first and b is a
    # the second start was used: its projection widened the corner region; a chain that
    # never takes it (second_start_px huge) searches around the prediction alone
    only = RefuelChain(CAM, model(), options=ChainOptions(second_start_px=1e6))
    only.process(image, 0.0, pred)
    alone = only.process(image, 0.2, off)
    assert both.roi is not None and alone.roi is not None and both.roi != alone.roi


def test_a_plan_gives_the_frames_result_and_only_for_that_frame() -> None:
    frames = [frame(45.0 - 3.0 * k, 30 + k) for k in range(4)]
    plain = RefuelChain(CAM, model(), "mnp", "lhm")
    planned = RefuelChain(CAM, model(), "mnp", "lhm")

    def same(a: ChainResult, b: ChainResult) -> None:
        assert (a.valid, a.reason, a.roi, a.n_corners) == (b.valid, b.reason, b.roi, b.n_corners)
        assert np.array_equal(a.index, b.index)
        assert a.pose is not None and b.pose is not None
        assert np.array_equal(a.pose.C_T_T, b.pose.C_T_T)

    for k, (image, _, pred) in enumerate(frames[:2]):
        plan = planned.prepare(0.1 * k, pred)  # before the pixels, as while the JPEG decodes
        assert plan is not None and plan.t_s == 0.1 * k
        same(plain.process(image, 0.1 * k, pred), planned.process(image, 0.1 * k, pred, plan))
    # a plan from a wrong prediction (3 m off: another ROI) is not used for another time,
    # nor after another frame was processed
    image, _, pred = frames[2]
    wrong = pred @ transform_from_pose([0.0, 3.0, 0.0], 0.0, 0.0, 0.0)
    bad = planned.prepare(0.2, wrong)
    assert bad is not None and bad.roi != planned.prepare(0.2, pred).roi  # type: ignore[union-attr]
    same(plain.process(image, 0.2, pred), planned.process(image, 0.2, pred, replace(bad, t_s=0.25)))
    image, _, pred = frames[3]
    stale = planned.prepare(0.3, wrong)
    same(plain.process(image, 0.25, pred), planned.process(image, 0.25, pred))
    same(plain.process(image, 0.3, pred), planned.process(image, 0.3, pred, stale))
    # and a prediction that is not a pose plans nothing (process flags it)
    assert planned.prepare(0.4, np.full((4, 4), np.nan)) is None
