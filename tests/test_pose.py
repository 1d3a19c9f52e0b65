"""Pose estimators of thesis 2.6: LHM (eq 19-22) and GLSDC (eq 11-18), and their helpers."""

from __future__ import annotations

import copy
import dataclasses
import pickle
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import aircraft
from vision.camera import PinholeCamera, pose_from_cv
from vision.feature_model import project_features
from vision.geometry import (
    FloatArray,
    make_transform,
    rotation_from_euler,
    rotation_x,
    rotation_y,
    rotation_z,
)
from vision.pose_common import (
    PoseInputError,
    euler_321,
    pose_from_vector,
    pose_vector,
    prepare_correspondences,
    reprojection_jacobian,
    reprojection_uv,
    rotation_321,
    weak_perspective_pose,
)
from vision.pose_glsdc import glsdc_cold_start, glsdc_pose
from vision.pose_lhm import lhm_pose
from vision.pose_result import InsufficientPointsError, PoseResult

CAM = PinholeCamera.from_hfov(np.radians(75.0), 640, 480)
MODEL = aircraft.load_tanker_features().points_t
Pose = tuple[FloatArray, FloatArray]


def axis_angle(v: Any) -> FloatArray:
    R, _ = cv2.Rodrigues(np.asarray(v, dtype=np.float64).reshape(3, 1))
    return np.asarray(R)


def angle_between(Ra: FloatArray, Rb: FloatArray) -> float:
    """Rotation angle of ``Ra^T Rb`` (rad), accurate near zero (unlike arccos of the trace)."""
    w, _ = cv2.Rodrigues(Ra.T @ Rb)
    return float(np.linalg.norm(w))


def look_at_pose(rng: np.random.Generator) -> Pose:
    """A camera 20-60 m behind and below the tanker looking at it: ``(R_c_t, t_c)``."""
    r = rng.uniform(20.0, 60.0)
    az, el = np.radians(rng.uniform(-20.0, 20.0)), np.radians(rng.uniform(5.0, 20.0))
    cam_t = r * np.array([-np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    x_c = -cam_t + rng.normal(0.0, 2.0, 3)
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross([0.0, 0.0, 1.0], x_c)
    y_c /= np.linalg.norm(y_c)
    R_t_c = np.column_stack([x_c, y_c, np.cross(x_c, y_c)]) @ axis_angle(
        [np.radians(rng.uniform(-10.0, 10.0)), 0.0, 0.0]
    )
    return R_t_c.T, -R_t_c.T @ cam_t


def scene(
    rng: np.random.Generator, n: int | None = None, model: FloatArray = MODEL
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Visible model points, their noise-free pixels and the true pose."""
    for _ in range(200):
        R, t = look_at_pose(rng)
        px, vis = project_features(model, make_transform(R, t), CAM, 5.0)
        idx = np.flatnonzero(vis)
        if len(idx) >= (n or 6):
            pick = np.sort(rng.choice(idx, size=n or len(idx), replace=False))
            return model[pick], px[pick], R, t
    raise ValueError(f"no pose with {n} visible points in 200 draws")


def prior(rng: np.random.Generator, R: FloatArray, t: FloatArray) -> Pose:
    """The pose one 10 Hz frame earlier: a few cm and ~0.5 deg away."""
    return axis_angle(rng.normal(0.0, np.radians(0.3), 3)) @ R, t + rng.normal(0.0, 0.05, 3)


def sqpnp(points: FloatArray, pixels: FloatArray) -> Pose:
    _, rvec, tvec = cv2.solvePnP(points, pixels, CAM.K, None, flags=cv2.SOLVEPNP_SQPNP)
    return pose_from_cv(rvec, tvec)


Estimator = Callable[..., PoseResult]
BOTH = pytest.mark.parametrize("estimator", [lhm_pose, glsdc_pose], ids=["lhm", "glsdc"])


# --- exact recovery -------------------------------------------------------------------------


@pytest.mark.parametrize("n", [5, 8, None])
def test_lhm_cold_start_recovers_noise_free_pose_exactly(n: int | None) -> None:
    rng = np.random.default_rng(1)
    for _ in range(15):
        P, px, R, t = scene(rng, n)
        res = lhm_pose(P, px, CAM)
        assert res.converged and res.updated and res.n_points == len(P)
        assert np.abs(res.t_c - t).max() < 1e-6
        assert angle_between(res.R_c_t, R) < 1e-8
        assert res.residual < 1e-6


@BOTH
def test_warm_start_recovers_noise_free_pose_exactly(estimator: Estimator) -> None:
    rng = np.random.default_rng(2)
    for _ in range(15):
        P, px, R, t = scene(rng)
        res = estimator(P, px, CAM, prior(rng, R, t))
        assert res.converged
        assert np.abs(res.t_c - t).max() < 1e-6
        assert angle_between(res.R_c_t, R) < 1e-8


def test_glsdc_cold_start_is_closed_form_and_mostly_inside_the_region() -> None:
    # The documented default start (weak perspective + POS) is deterministic, and from it
    # plain Gauss-Newton converges for nearly all pre-contact geometries.
    # (the pose bench measures 92% of cold starts converging; 200 scenes keep the bound
    # below several standard deviations of that rate)
    rng = np.random.default_rng(3)
    converged = 0
    for _ in range(200):
        P, px, R, t = scene(rng, int(rng.integers(5, 12)))
        uv = CAM.pixel_to_uv(px)
        X0 = glsdc_cold_start(P, uv, CAM.f)
        np.testing.assert_array_equal(X0, glsdc_cold_start(P, uv, CAM.f))
        res = glsdc_pose(P, px, CAM)
        if res.converged:
            converged += 1
            assert np.abs(res.t_c - t).max() < 1e-6 and angle_between(res.R_c_t, R) < 1e-8
    assert converged >= 170


def test_glsdc_is_plain_gauss_newton_from_its_start() -> None:
    # One iteration of eq 16 from X0 equals the hand-computed normal-equation step.
    rng = np.random.default_rng(33)
    P, px, R, t = scene(rng, 8)
    R0, t0 = prior(rng, R, t)
    X0 = pose_vector(R0, t0)
    uv = CAM.pixel_to_uv(px)
    A = reprojection_jacobian(X0, P, CAM.f)
    dG = (uv - reprojection_uv(R0, t0, P, CAM.f)).reshape(-1)
    X1 = X0 + np.linalg.solve(A.T @ A, A.T @ dG)
    res = glsdc_pose(P, px, CAM, (R0, t0), max_iterations=1)
    assert res.iterations == 1 and not res.converged
    np.testing.assert_allclose(res.t_c, X1[:3], atol=1e-12)
    np.testing.assert_allclose(res.R_c_t, rotation_from_euler(*X1[3:]), atol=1e-12)


# --- noisy data ---------------------------------------------------------------------------


def object_space_error(R: FloatArray, t: FloatArray, P: FloatArray, px: FloatArray) -> float:
    """Eq 22: sum of squared distances of the points from their lines of sight (m^2)."""
    h = CAM.rays(px)
    pc = P @ R.T + t
    e = pc - (pc * h).sum(axis=1)[:, None] * h
    return float((e * e).sum())


def test_lhm_agrees_with_sqpnp_on_noisy_data() -> None:
    # Both minimise the object-space collinearity error (eq 22): LHM reaches at least
    # SQPnP's minimum, and the two poses differ far less than either differs from the truth.
    rng = np.random.default_rng(4)
    gaps, errors = [], []
    for _ in range(30):
        P, px, R, t = scene(rng, int(rng.integers(6, 14)))
        noisy = px + rng.normal(0.0, 0.5, px.shape)
        res = lhm_pose(P, noisy, CAM)
        R_s, t_s = sqpnp(P, noisy)
        E_lhm = object_space_error(res.R_c_t, res.t_c, P, noisy)
        assert E_lhm <= object_space_error(R_s, t_s, P, noisy) * (1.0 + 1e-9)
        assert angle_between(res.R_c_t, R_s) < np.radians(0.1)
        gaps.append(np.linalg.norm(res.t_c - t_s))
        errors.append(np.linalg.norm(t_s - t))
    assert np.sqrt(np.mean(np.square(gaps))) < 0.2 * np.sqrt(np.mean(np.square(errors)))


def test_glsdc_agrees_with_opencv_iterative_on_noisy_data() -> None:
    # Both minimise the reprojection error (GLSDC by Gauss-Newton, OpenCV by LM).
    rng = np.random.default_rng(5)
    for _ in range(20):
        P, px, R, t = scene(rng, int(rng.integers(6, 14)))
        noisy = px + rng.normal(0.0, 0.5, px.shape)
        res = glsdc_pose(P, noisy, CAM, prior(rng, R, t))
        R_s, t_s = sqpnp(P, noisy)
        _, rvec, tvec = cv2.solvePnP(P, noisy, CAM.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        R_i, t_i = pose_from_cv(rvec, tvec)
        assert np.linalg.norm(res.t_c - t_i) < 1e-5
        assert angle_between(res.R_c_t, R_i) < 1e-6
        assert np.linalg.norm(res.t_c - t_s) < 0.5  # and near the object-space optimum


@BOTH
def test_residual_is_about_the_pixel_noise(estimator: Estimator) -> None:
    rng = np.random.default_rng(6)
    sigma = 0.5
    ratios = []
    for _ in range(40):
        P, px, R, t = scene(rng, 12)
        res = estimator(P, px + rng.normal(0.0, sigma, px.shape), CAM, prior(rng, R, t))
        # E[RMS^2] = sigma^2 (2N - 6) / 2N for a least-squares fit of 6 parameters.
        ratios.append(res.residual**2 / (sigma**2 * (2 * 12 - 6) / (2 * 12)))
    assert 0.8 < np.mean(ratios) < 1.2


@BOTH
def test_warm_start_needs_fewer_iterations_than_cold(estimator: Estimator) -> None:
    # GLSDC's cold start is its documented default, so use geometries where it converges.
    rng = np.random.default_rng(7)
    warm, cold = [], []
    while len(warm) < 20:
        P, px, R, t = scene(rng, 10)
        noisy = px + rng.normal(0.0, 0.5, px.shape)
        from_cold = estimator(P, noisy, CAM)
        if not from_cold.converged:
            assert estimator is glsdc_pose  # LHM always converges from its cold start
            continue
        from_prior = estimator(P, noisy, CAM, prior(rng, R, t))
        assert from_prior.converged
        np.testing.assert_allclose(from_prior.t_c, from_cold.t_c, atol=1e-6)
        warm.append(from_prior.iterations)
        cold.append(from_cold.iterations)
    assert np.mean(warm) < np.mean(cold)


def test_lhm_plain_orthogonal_iteration_reaches_the_same_minimum() -> None:
    # The Newton polish changes the speed, not the answer: the paper's plain
    # orthogonal iteration, run long enough, lands on the same minimum of eq 22.
    rng = np.random.default_rng(20)
    for _ in range(5):
        P, px, R, t = scene(rng, 8)
        noisy = px + rng.normal(0.0, 0.5, px.shape)
        fast = lhm_pose(P, noisy, CAM)
        plain = lhm_pose(P, noisy, CAM, polish=False, max_iterations=5000, tol=1e-11)
        assert plain.converged and plain.iterations > fast.iterations
        np.testing.assert_allclose(plain.t_c, fast.t_c, atol=1e-7)
        assert angle_between(plain.R_c_t, fast.R_c_t) < 1e-8


def test_lhm_warm_start_newton_steps_converge_quadratically() -> None:
    # From the pose one frame earlier the exact-Hessian Newton steps need two or three
    # iterations (quadratic convergence despite the noise) and land on the minimum the plain
    # orthogonal iteration finds.
    rng = np.random.default_rng(21)
    its = []
    for _ in range(10):
        P, px, R, t = scene(rng, 10)
        noisy = px + rng.normal(0.0, 0.5, px.shape)
        warm = lhm_pose(P, noisy, CAM, prior(rng, R, t))
        plain = lhm_pose(P, noisy, CAM, polish=False, max_iterations=5000, tol=1e-12)
        assert warm.converged and warm.iterations <= 3
        its.append(warm.iterations)
        assert angle_between(plain.R_c_t, warm.R_c_t) < 1e-9
        np.testing.assert_allclose(warm.t_c, plain.t_c, atol=1e-8)
    assert np.median(its) == 2


def test_lhm_covariance_is_lazy_and_equals_eq18_at_the_solution() -> None:
    rng = np.random.default_rng(22)
    P, px, R, t = scene(rng, 10)
    noisy = px + rng.normal(0.0, 0.5, px.shape)
    res = lhm_pose(P, noisy, CAM, prior(rng, R, t))
    assert callable(res.__dict__["_covariance"])  # not computed yet
    c = prepare_correspondences(P, noisy, CAM, "test", 5)
    A = reprojection_jacobian(pose_vector(res.R_c_t, res.t_c), c.points, CAM.f)
    r = (c.uv - reprojection_uv(res.R_c_t, res.t_c, c.points, CAM.f)).reshape(-1)
    expected = float(r @ r) / (2 * 10 - 6) * np.linalg.inv(A.T @ A)
    cov = res.covariance
    assert cov.shape == (6, 6)
    np.testing.assert_allclose(cov, expected, rtol=1e-6, atol=1e-15)
    assert res.covariance is cov  # computed once, then kept


def test_pose_result_covariance_array_callable_or_none() -> None:
    calls: list[int] = []

    def cov() -> FloatArray:
        calls.append(1)
        return 2.0 * np.eye(6)

    lazy = PoseResult(np.eye(3), np.zeros(3), 2, 0.3, cov, True, True, 6)
    assert not calls
    np.testing.assert_array_equal(lazy.covariance, 2.0 * np.eye(6))
    np.testing.assert_array_equal(lazy.covariance, 2.0 * np.eye(6))
    assert calls == [1]
    for other in (pickle.loads(pickle.dumps(lazy)), copy.deepcopy(lazy), lazy.stale()):
        np.testing.assert_array_equal(other.covariance, 2.0 * np.eye(6))
    unread = PoseResult(np.eye(3), np.zeros(3), 2, 0.3, covariance=lambda: np.eye(6))
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(unread)).covariance, np.eye(6))
    assert np.isnan(PoseResult(np.eye(3), np.zeros(3), 0, 0.0).covariance).all()
    assert np.isnan(PoseResult(np.eye(3), np.zeros(3), 0, 0.0, None).covariance).all()
    kw = PoseResult(np.eye(3), np.zeros(3), 0, 0.0, covariance=np.eye(6))
    np.testing.assert_array_equal(kw.covariance, np.eye(6))
    assert "covariance=array(" in repr(lazy)
    with pytest.raises(dataclasses.FrozenInstanceError):
        kw.covariance = np.zeros((6, 6))  # type: ignore[misc]


def test_lhm_converges_from_any_yaw_offset() -> None:
    # Thesis Table 9: LHM converges for initial yaw errors all around [0, 2 pi).
    rng = np.random.default_rng(8)
    for n in (5, 8, 12):
        P, px, R, t = scene(rng, n)
        noisy = px + rng.normal(0.0, 0.5, px.shape)
        ref = lhm_pose(P, noisy, CAM)
        for yaw in np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False):
            res = lhm_pose(P, noisy, CAM, (R @ rotation_z(yaw), t))
            assert res.converged
            assert np.linalg.norm(res.t_c - ref.t_c) < 1e-6, (n, yaw)
            assert angle_between(res.R_c_t, ref.R_c_t) < 1e-6, (n, yaw)


@BOTH
def test_covariance_is_consistent_nees(estimator: Estimator) -> None:
    # With sigma^2 estimated from the residual (dof = 2N - 6), the normalised estimation
    # error squared e^T P^-1 e is 6 F(6, dof): its mean is 6 dof / (dof - 2) (7 at N = 10).
    # GLSDC is the least-squares estimator the covariance describes; LHM minimises the
    # object-space error instead and comes out about 10 % above.
    rng = np.random.default_rng(9)
    ratios = []
    for _ in range(150):
        n = int(rng.integers(8, 15))
        P, px, R, t = scene(rng, n)
        res = estimator(P, px + rng.normal(0.0, 0.5, px.shape), CAM, prior(rng, R, t))
        e = pose_vector(res.R_c_t, res.t_c) - pose_vector(R, t)
        e[3:] = (e[3:] + np.pi) % (2 * np.pi) - np.pi
        assert np.allclose(res.covariance, res.covariance.T)
        assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
        dof = 2 * n - 6
        ratios.append(float(e @ np.linalg.solve(res.covariance, e)) / (6 * dof / (dof - 2)))
    assert 0.8 < np.mean(ratios) < 1.25


def test_glsdc_weights_scale_invariance_and_full_matrix() -> None:
    rng = np.random.default_rng(10)
    P, px, R, t = scene(rng, 10)
    noisy = px + rng.normal(0.0, 0.5, px.shape)
    start = prior(rng, R, t)
    base = glsdc_pose(P, noisy, CAM, start)
    scaled = glsdc_pose(P, noisy, CAM, start, weights=np.full(len(P), 4.0))
    full = glsdc_pose(P, noisy, CAM, start, weights=np.eye(2 * len(P)))
    for other in (scaled, full):
        np.testing.assert_allclose(other.t_c, base.t_c, atol=1e-9)
        # sigma^2 (A^T W A)^-1 does not depend on the scale of W.
        np.testing.assert_allclose(other.covariance, base.covariance, rtol=1e-6, atol=1e-15)


def test_glsdc_weights_suppress_a_bad_corner() -> None:
    rng = np.random.default_rng(11)
    P, px, R, t = scene(rng, 10)
    bad = px.copy()
    bad[3] += [15.0, -10.0]  # one corner 18 px off
    w = np.ones(len(P))
    w[3] = 1e-6
    plain = glsdc_pose(P, bad, CAM, prior(rng, R, t))
    weighted = glsdc_pose(P, bad, CAM, prior(rng, R, t), weights=w)
    assert np.linalg.norm(weighted.t_c - t) < 1e-3 < np.linalg.norm(plain.t_c - t)


# --- time-varying number of corners, too few points ----------------------------------------


@BOTH
def test_nan_rows_are_dropped(estimator: Estimator) -> None:
    rng = np.random.default_rng(12)
    P, px, R, t = scene(rng, 10)
    holes = px.copy()
    holes[[1, 6]] = np.nan
    start = prior(rng, R, t)
    a = estimator(P, holes, CAM, start)
    b = estimator(np.delete(P, [1, 6], axis=0), np.delete(px, [1, 6], axis=0), CAM, start)
    assert a.n_points == b.n_points == 8
    np.testing.assert_allclose(a.t_c, b.t_c, atol=1e-12)
    np.testing.assert_allclose(a.R_c_t, b.R_c_t, atol=1e-12)


@pytest.mark.parametrize(("estimator", "minimum"), [(lhm_pose, 5), (glsdc_pose, 4)])
def test_too_few_points(estimator: Estimator, minimum: int) -> None:
    rng = np.random.default_rng(13)
    P, px, R, t = scene(rng, minimum)
    px[0] = np.nan
    with pytest.raises(InsufficientPointsError, match=f"at least {minimum}"):
        estimator(P, px, CAM)
    last = PoseResult(R, t, 3, 0.4, np.eye(6), True, True, 7)
    stale = estimator(P, px, CAM, last)
    assert not stale.updated and stale.iterations == 0
    np.testing.assert_array_equal(stale.R_c_t, R)
    np.testing.assert_array_equal(stale.covariance, np.eye(6))
    from_tuple = estimator(P, px, CAM, (R, t))
    assert not from_tuple.updated and not from_tuple.converged
    np.testing.assert_array_equal(from_tuple.t_c, t)


# --- planar targets --------------------------------------------------------------------------


PLANE = np.array(
    [[10.0, 0.0, 0.0], [0.0, -15.0, 0.0], [0.0, 15.0, 0.0], [-8.0, -6.0, 0.0],
     [-8.0, 6.0, 0.0], [-15.0, 0.0, 0.0], [4.0, 8.0, 0.0]]
)  # fmt: skip


@BOTH
def test_coplanar_target(estimator: Estimator) -> None:
    # LHM handles a planar target from its cold start; GLSDC from a previous estimate (its
    # Jacobian has full rank for a non-collinear planar set seen in perspective).
    rng = np.random.default_rng(14)
    for _ in range(10):
        P, px, R, t = scene(rng, 7, PLANE)
        start = None if estimator is lhm_pose else prior(rng, R, t)
        res = estimator(P, px, CAM, start)
        assert res.converged
        assert np.abs(res.t_c - t).max() < 1e-6 and angle_between(res.R_c_t, R) < 1e-8


# --- bad input ----------------------------------------------------------------------------


@BOTH
@pytest.mark.parametrize(
    ("points", "pixels", "match"),
    [
        (np.zeros((6, 2)), np.zeros((6, 2)), r"points_t must have shape \(N, 3\)"),
        (np.zeros((6, 3)), np.zeros((6, 3)), r"pixels must have shape \(N, 2\)"),
        (np.zeros(3), np.zeros(2), r"points_t must have shape"),
        (MODEL[:6], np.zeros((5, 2)), "same N; got 6 and 5"),
    ],
)
def test_bad_shapes(estimator: Estimator, points: Any, pixels: Any, match: str) -> None:
    with pytest.raises(PoseInputError, match=match):
        estimator(points, pixels, CAM)


@BOTH
def test_bad_values(estimator: Estimator) -> None:
    rng = np.random.default_rng(15)
    P, px, R, t = scene(rng, 8)
    bad = P.copy()
    bad[2, 1] = np.nan
    with pytest.raises(PoseInputError, match=r"non-finite rows \[2\]"):
        estimator(bad, px, CAM)
    inf = px.copy()
    inf[4, 0] = np.inf
    with pytest.raises(PoseInputError, match=r"infinite rows \[4\]"):
        estimator(P, inf, CAM)
    dup = P.copy()
    dup[5] = dup[1]
    with pytest.raises(PoseInputError, match="duplicate model points: rows 1 and 5"):
        estimator(dup, px, CAM)
    line = np.outer(np.arange(8.0), [1.0, 2.0, 0.5])
    with pytest.raises(PoseInputError, match="collinear"):
        estimator(line, px, CAM)
    with pytest.raises(PoseInputError, match="PinholeCamera"):
        estimator(P, px, CAM.K)
    for initial, match in [
        ((2.0 * R, t), "not a rotation"),
        ((R @ np.diag([1.0, 1.0, -1.0]), t), "not a rotation"),
        ((R, t[:2]), r"t_c \(3,\)"),
        ((R, t * np.nan), "not finite"),
        ("pose", "initial must be"),
    ]:
        with pytest.raises(PoseInputError, match=match):
            estimator(P, px, CAM, initial)
    with pytest.raises(ValueError, match="max_iterations"):
        estimator(P, px, CAM, max_iterations=0)
    with pytest.raises(ValueError, match="tol"):
        estimator(P, px, CAM, tol=0.0)


def test_near_coincident_projections_are_not_duplicates() -> None:
    # The duplicate check first compares projections on one direction; two distinct points
    # with equal projections go through the exact pairwise test and are accepted.
    from vision.pose_common import _GENERIC_DIRECTION

    rng = np.random.default_rng(23)
    P, px, R, t = scene(rng, 8)
    P = P.copy()
    v = np.cross(_GENERIC_DIRECTION, [0.0, 0.0, 1.0])
    P[3] = P[2] + 0.5 * v / np.linalg.norm(v)  # 0.5 m apart, same projection
    px = CAM.project(P @ R.T + t)
    res = lhm_pose(P, px, CAM)
    assert res.converged and np.abs(res.t_c - t).max() < 1e-6


def test_glsdc_bad_weights() -> None:
    rng = np.random.default_rng(16)
    P, px, R, t = scene(rng, 6)
    for w, match in [
        (np.ones(5), r"weights must have shape"),
        (-np.ones(6), "must be >= 0"),
        (np.triu(np.ones((12, 12))), "symmetric"),
        (-np.eye(12), "positive semi-definite"),
        (np.full(6, np.nan), "finite"),
    ]:
        with pytest.raises(PoseInputError, match=match):
            glsdc_pose(P, px, CAM, (R, t), weights=w)


def test_glsdc_start_behind_camera_is_flagged() -> None:
    # A start with the tanker behind the camera: Gauss-Newton on the reprojection error
    # stays on the mirrored side (u = f y / x does not see the sign of x) and is flagged.
    rng = np.random.default_rng(17)
    P, px, R, t = scene(rng, 8)
    res = glsdc_pose(P, px, CAM, (R, -t))
    assert not res.converged
    assert np.isnan(res.covariance).all()


def test_lhm_mirror_start_is_rescued_by_restarts() -> None:
    # A half turn in yaw puts the object-space iteration in the basin of the mirror image
    # (all points behind the camera); the restarts from the cold start recover the pose,
    # and with restarts limited to cheirality failures it is still found.
    rng = np.random.default_rng(18)
    P, px, R, t = scene(rng, 10)
    for restart_px in (3.0, np.inf):
        res = lhm_pose(P, px, CAM, (R @ rotation_z(np.pi), t), restart_px=restart_px)
        assert res.converged
        assert np.abs(res.t_c - t).max() < 1e-6


# --- helpers and properties -----------------------------------------------------------------


def test_reprojection_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(19)
    P, _, R, t = scene(rng, 9)
    X = pose_vector(R, t)
    A = reprojection_jacobian(X, P, CAM.f)
    num = np.empty_like(A)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        hi = reprojection_uv(*pose_from_vector(X + d), P, CAM.f)
        lo = reprojection_uv(*pose_from_vector(X - d), P, CAM.f)
        num[:, k] = (hi - lo).reshape(-1) / 2e-6
    np.testing.assert_allclose(A, num, rtol=1e-6, atol=1e-5)


angles = st.tuples(
    st.floats(-np.pi, np.pi), st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3), st.floats(-3, 3)
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(angles)
def test_pose_vector_round_trip_and_euler_agree(a: tuple[float, float, float]) -> None:
    # The closed-form rotation equals the product of the elementary rotations, and the
    # angles come back (vision.geometry holds the one implementation; pose_common aliases it).
    R = rotation_z(a[0]) @ rotation_y(a[1]) @ rotation_x(a[2])
    np.testing.assert_allclose(rotation_321(*a), R, atol=1e-15)
    np.testing.assert_allclose(euler_321(R), a, atol=1e-9)
    R2, t2 = pose_from_vector(pose_vector(R, [1.0, 2.0, 3.0]))
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_array_equal(t2, [1.0, 2.0, 3.0])


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.integers(5, 12))
def test_lhm_property_any_pose_any_subset_and_order(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    try:
        P, px, R, t = scene(rng, n)
    except ValueError:  # fewer than n points visible at this pose
        return
    res = lhm_pose(P, px, CAM)
    assert res.converged and res.residual < 1e-6
    assert np.abs(res.t_c - t).max() < 1e-6
    perm = rng.permutation(len(P))
    shuffled = lhm_pose(P[perm], px[perm], CAM)
    np.testing.assert_allclose(shuffled.t_c, res.t_c, atol=1e-9)


BOX = np.array(
    [[8.0, 6.0, 4.0], [8.0, -6.0, -4.0], [-8.0, 6.0, -4.0], [-8.0, -6.0, 4.0],
     [0.0, 0.0, 5.0], [0.0, 7.0, 0.0], [9.0, 0.0, 0.0]]
)  # fmt: skip


def test_weak_perspective_pose_is_a_close_closed_form_start() -> None:
    # For a well-spread (far from planar) model, POS iterations converge to the exact pose
    # on noise-free data; on the flat tanker model the start is rougher (median ~1 deg,
    # some tens of degrees: the LHM iteration takes it from there).
    rng = np.random.default_rng(21)
    for _ in range(20):
        P, px, R, t = scene(rng, 7, BOX)
        c = prepare_correspondences(P, px, CAM, "test", 4)
        R5, centroid = weak_perspective_pose(c.centred, c.uv, CAM.f)
        R30, _ = weak_perspective_pose(c.centred, c.uv, CAM.f, steps=30)
        assert angle_between(R5, R) < np.radians(1.0)
        assert angle_between(R30, R) < 1e-6
        assert np.linalg.norm(centroid - (R @ c.centroid + t)) < 0.01 * np.linalg.norm(t)
    errors = []
    for _ in range(40):
        P, px, R, t = scene(rng, int(rng.integers(6, 14)))
        c = prepare_correspondences(P, px, CAM, "test", 4)
        errors.append(angle_between(weak_perspective_pose(c.centred, c.uv, CAM.f)[0], R))
    assert np.median(errors) < np.radians(3.0)


def test_prepare_keeps_the_model_side_and_still_checks_every_call() -> None:
    """The chain's many solves a frame share the checked model rows: the same result as
    the first call, read-only, unaffected by the caller changing its arrays, and bad
    input is still refused after a good call with the same rows."""
    rng = np.random.default_rng(23)
    P, px, _, _ = scene(rng, 9)
    px[[2, 5]] = np.nan  # two unmatched rows
    first = prepare_correspondences(P, px, CAM, "test", 5)
    again = prepare_correspondences(P.copy(), px + 1.0, CAM, "test", 5)
    assert again.points is first.points and again.centred is first.centred  # kept
    np.testing.assert_array_equal(again.uv, first.uv + 1.0)  # the pixels are this call's
    assert len(first.points) == 7 and not first.points.flags.writeable
    np.testing.assert_array_equal(first.points, np.delete(P, [2, 5], axis=0))
    P[0] += 100.0  # the caller's model changes: a new entry, the old one is unchanged
    moved = prepare_correspondences(P, px, CAM, "test", 5)
    assert moved.points[0, 0] == first.points[0, 0] + 100.0
    bad = px.copy()
    bad[0, 0] = np.inf
    with pytest.raises(PoseInputError, match="infinite rows"):
        prepare_correspondences(P, bad, CAM, "test", 5)
    P[3] = P[4]  # a duplicate among the matched rows: refused, not taken from the cache
    with pytest.raises(PoseInputError, match="duplicate"):
        prepare_correspondences(P, px, CAM, "test", 5)


def test_prepare_kept_model_is_per_minimum() -> None:
    """Below an estimator's minimum the checks are skipped: a model kept for LHM (5) with
    4 matched rows is not handed, unchecked, to GLSDC (4), which must check them."""
    rng = np.random.default_rng(24)
    P, px, _, _ = scene(rng, 6)
    P[1] = P[0]  # a duplicate
    px[[4, 5]] = np.nan  # 4 matched rows, the duplicate among them
    assert len(prepare_correspondences(P, px, CAM, "lhm", 5).points) == 4  # not checked
    with pytest.raises(PoseInputError, match="duplicate"):
        prepare_correspondences(P, px, CAM, "glsdc", 4)


def test_prepare_flags_planar_sets() -> None:
    rng = np.random.default_rng(22)
    P, px, _, _ = scene(rng, 7, PLANE)
    assert prepare_correspondences(P, px, CAM, "test", 5).planar
    P, px, _, _ = scene(rng, 7)
    assert not prepare_correspondences(P, px, CAM, "test", 5).planar
