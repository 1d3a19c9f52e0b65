"""EKF fusion (thesis 2.12): core vs class, consistency (NEES/NIS), gating, bad input."""

from __future__ import annotations

import logging
import math
from functools import partial

import numpy as np
import pytest
from scipy.stats import chi2

from companion import ekf
from companion.ekf import (
    GROUPS,
    EkfInputError,
    EkfNoise,
    RefuelEkf,
    discrete_step,
    measurement_model,
    mv_covariance_e,
    mv_position_e,
    residual,
)
from vision.camera import camera_mount
from vision.geometry import invert_transform, transform_from_pose

DT = 0.02  # s, IMU period (HIGHRES_IMU at 50 Hz)
G0 = 9.80665
# Table 13-like start: 205 m/s, alpha = theta = 0.077 rad, 58.8 m behind the origin.
X0 = ekf.TABLE13_INITIAL_STATE.copy()
P0 = np.diag([1.0, 1e-3, 1e-3, 2e-2, 2e-2, 2e-2, 2e-3, 2e-3, 2e-3, 1.0, 1.0, 1.0])
C_T_U = camera_mount([5.0, 0.0, -0.5], 0.0, np.radians(12), 0.0)
NOISE = EkfNoise()


def true_inputs(t: float, x: np.ndarray) -> np.ndarray:
    """IMU truth of a gentle manoeuvre: trimmed flight plus small accelerations and rates."""
    _, _, _, _, _, _, _, th, ph, *_ = x
    g_b = G0 * np.array([-math.sin(th), math.cos(th) * math.sin(ph), math.cos(th) * math.cos(ph)])
    accel = np.array([0.3 * math.sin(0.4 * t), 0.2 * math.sin(0.3 * t), 0.4 * math.cos(0.5 * t)])
    rates = np.array(
        [0.02 * math.sin(0.7 * t), 0.01 * math.sin(0.5 * t), 0.015 * math.cos(0.3 * t)]
    )
    return np.concatenate([accel - g_b, rates])


def simulate(seed: int, duration_s: float) -> dict[str, list[tuple[float, np.ndarray]]]:
    """Seeded truth and noisy measurements: IMU 50 Hz, attitude 50 Hz, air 10 Hz, GPS 5 Hz,
    MV 10 Hz (Table 11 noise in CRF); the truth uses the filter's own kinematics."""
    rng = np.random.default_rng(seed)
    x = X0.copy()
    out: dict[str, list[tuple[float, np.ndarray]]] = {
        k: [] for k in ("truth", "imu", "attitude", "air", "gps", "mv", "E_T_T")
    }
    sig_u = np.sqrt(NOISE.imu_variance)
    var = NOISE.measurement_variance
    n = round(duration_s / DT)
    for k in range(n + 1):
        t = k * DT
        u = true_inputs(t, x)
        out["truth"].append((t, x.copy()))
        out["imu"].append((t, u + rng.normal(0.0, sig_u)))
        out["attitude"].append((t, x[6:9] + rng.normal(0.0, np.sqrt(var[6:9]))))
        if k % 5 == 0:
            out["air"].append((t, x[0:3] + rng.normal(0.0, np.sqrt(var[0:3]))))
            # Tanker 50 m ahead, 10 m above; MV relative position error along CRF.
            E_T_T = transform_from_pose(x[9:12] + [50.0, 0.0, -10.0], 0.0, 0.0, 0.0)
            E_T_U = transform_from_pose(x[9:12], *x[6:9])
            C_T_T = C_T_U @ invert_transform(E_T_U) @ E_T_T
            C_T_T[:3, 3] += rng.normal(0.0, ekf.TABLE11_MV_SIGMA_C)
            out["mv"].append((t, C_T_T))
            out["E_T_T"].append((t, E_T_T))
        if k % 10 == 0:
            out["gps"].append((t, x[9:12] + rng.normal(0.0, np.sqrt(var[9:12]))))
        x = discrete_step(x, u, DT)
    return out


def run_filter(
    data: dict[str, list[tuple[float, np.ndarray]]],
    f: RefuelEkf,
    nis: dict[str, list[float]] | None = None,
) -> list[float]:
    """Feed the simulated streams in time order; return the NEES at every IMU step and
    collect each group's normalized innovation squared in ``nis``."""
    nis = {} if nis is None else nis

    def keep_nis(o: ekf.UpdateOutcome) -> None:
        nis.setdefault(o.group, []).append(o.nis)

    mv = {t: (C, E) for (t, C), (_, E) in zip(data["mv"], data["E_T_T"], strict=True)}
    air, gps = dict(data["air"]), dict(data["gps"])
    nees = []
    for (t, u), (_, att), (_, xt) in zip(data["imu"], data["attitude"], data["truth"], strict=True):
        f.imu(t, u[:3], u[3:])
        keep_nis(f.update_group("attitude", t, att))
        if t in air:
            keep_nis(f.update_group("air", t, air[t]))
        if t in gps:
            keep_nis(f.update_group("gps", t, gps[t]))
        if t in mv:
            keep_nis(f.mv(t, mv[t][1], mv[t][0], C_T_U, 10))
        e = f.x - xt
        e[[6, 8]] = np.remainder(e[[6, 8]] + np.pi, 2 * np.pi) - np.pi
        keep = [0, 1, 2, 6, 7, 8, 9, 10, 11]  # p, q, r are the gyro sample itself
        Pk = f.P[np.ix_(keep, keep)]
        nees.append(float(e[keep] @ np.linalg.solve(Pk, e[keep])))
    return nees


def level_state() -> np.ndarray:
    return np.array([200.0, 0.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, -6000.0])


LEVEL_U = np.array([0.0, 0.0, -G0, 0.0, 0.0, 0.0])  # specific force of unaccelerated flight


def test_kinematics_level_flight_and_pitch_rate() -> None:
    x = level_state()
    for _ in range(50):
        x = discrete_step(x, LEVEL_U, DT)
    np.testing.assert_allclose(x[:9], level_state()[:9], atol=1e-12)
    assert x[9] == pytest.approx(200.0 * 50 * DT, abs=1e-9)  # 1 s north at 200 m/s
    x = discrete_step(level_state(), [0, 0, -G0, 0.0, 0.05, 0.0], DT)
    assert x[7] == pytest.approx(0.05 * DT, abs=1e-12)  # theta_dot = q
    assert x[4] == 0.05  # the rate state is the gyro sample


def test_measurement_jacobians_match_finite_differences() -> None:
    x = X0 + np.array([0, 0.01, 0.02, 0, 0, 0, 0.3, 0.02, 0.1, 0, 0, 0])
    for group in GROUPS:
        h0, H = measurement_model(group, x, 0.08)
        num = np.zeros_like(H)
        for i in range(12):
            d = np.zeros(12)
            d[i] = 1e-6 * max(1.0, abs(x[i]))
            num[:, i] = (measurement_model(group, x + d, 0.08)[0] - h0) / d[i]
        np.testing.assert_allclose(H, num, atol=1e-4, err_msg=group)


def test_mv_position_is_the_uav_cg_and_its_covariance_follows_table11() -> None:
    E_T_U = transform_from_pose([100.0, 3.0, -6000.0], 0.1, 0.05, -0.02)
    E_T_T = transform_from_pose([150.0, 2.0, -6010.0], 0.12, 0.0, 0.0)
    C_T_T = C_T_U @ invert_transform(E_T_U) @ E_T_T
    np.testing.assert_allclose(mv_position_e(E_T_T, C_T_T, C_T_U), E_T_U[:3, 3], atol=1e-9)
    cov6 = mv_covariance_e(E_T_T, C_T_T, 6)
    R_e_c = E_T_T[:3, :3] @ C_T_T[:3, :3].T
    np.testing.assert_allclose(
        R_e_c.T @ cov6 @ R_e_c, np.diag([0.056, 0.060, 0.065]) ** 2, atol=1e-15
    )
    np.testing.assert_allclose(mv_covariance_e(E_T_T, C_T_T, 5), 1000.0 * cov6)  # 2.12.2.2


def replay_core(events: list[tuple[str, float, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The plain-function core stepped by hand, as RefuelEkf steps it."""
    x, P, u, t = X0.copy(), P0.copy(), None, 0.0
    out = []
    for kind, tk, z in events:
        if tk > t:
            if u is None:
                raise AssertionError("the first event must be an IMU sample")
            x, P = ekf.predict(x, P, u, tk - t, NOISE.imu_variance, NOISE.q_psd)
            t = tk
        if kind == "imu":
            u = z
        else:
            R = np.diag(NOISE.measurement_variance[list(GROUPS[kind])])
            hx, H = measurement_model(kind, x)
            x, P, _, _ = ekf.update(x, P, z, R, hx, H, partial(residual, group=kind))
        out.append((x.copy(), P.copy()))
    return out


def test_core_and_class_agree_step_by_step() -> None:
    data = simulate(3, 1.0)
    events: list[tuple[str, float, np.ndarray]] = []
    gps = dict(data["gps"])
    for (t, u), (_, att) in zip(data["imu"], data["attitude"], strict=True):
        events.append(("imu", t, u))
        events.append(("attitude", t, att))
        if t in gps:
            events.append(("gps", t, gps[t]))
    f = RefuelEkf(X0, P0, 0.0, NOISE)
    core = replay_core(events)
    for (kind, t, z), (x_c, P_c) in zip(events, core, strict=True):
        if kind == "imu":
            assert f.imu(t, z[:3], z[3:])
        else:
            assert f.update_group(kind, t, z).accepted
        np.testing.assert_allclose(f.x, x_c, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(f.P, P_c, rtol=1e-12, atol=1e-12)


def test_consistency_nees_and_nis_on_seeded_data() -> None:
    """NIS of every group averages its dimension; NEES is at most slightly pessimistic."""
    runs, nees, nis = 4, [], {}  # type: ignore[var-annotated]
    for seed in range(runs):
        d = simulate(seed, 10.0)
        start = d["truth"][0][1] + np.random.default_rng(100 + seed).multivariate_normal(
            np.zeros(12), P0
        )
        f = RefuelEkf(start, P0, 0.0, NOISE)
        nees.append(run_filter(d, f, nis))
        assert sum(v for k, v in f.counts.items() if not k.endswith("accepted")) == 0
    for group, values in nis.items():
        # Successive NIS are correlated (the same position seen by GPS and MV), so the
        # chi-square interval of an independent sample is too narrow: +-25 % of the dof.
        dof = len(GROUPS[group])
        assert 0.75 * dof <= np.mean(values) <= 1.25 * dof, (group, np.mean(values), dof)
        assert np.mean(np.asarray(values) > chi2.ppf(0.99, dof)) < 0.03  # tail: few outliers
    mean_nees = float(np.mean(nees))
    assert 0.4 * 9 < mean_nees < 1.3 * 9  # 9 states scored (p, q, r are the gyro sample)


def test_position_accuracy_beats_both_sensors() -> None:
    d = simulate(7, 10.0)
    f = RefuelEkf(X0, P0, 0.0, NOISE)
    run_filter(d, f)
    err = f.x[9:12] - d["truth"][-1][1][9:12]
    assert np.all(np.abs(err) < 3 * np.sqrt(np.diag(f.P)[9:12]))
    assert np.all(np.sqrt(np.diag(f.P)[9:12]) < np.sqrt(ekf.GPS_VARIANCE))


def test_outliers_are_gated_counted_and_eventually_accepted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    f = RefuelEkf(
        level_state(), np.diag([1.0] * 12) * 0.1, 0.0, EkfNoise(max_consecutive_rejections=3)
    )
    f.imu(0.0, LEVEL_U[:3], LEVEL_U[3:])
    wrong = level_state()[9:12] + [0.0, 50.0, 0.0]
    with caplog.at_level(logging.WARNING):
        outcomes = [f.update_group("gps", 0.0, wrong) for _ in range(4)]
    assert [o.accepted for o in outcomes] == [False, False, False, True]
    assert outcomes[0].reason.startswith("gated") and outcomes[0].nis > 1000
    assert f.counts["gps_gated"] == 3 and f.counts["gps_forced"] == 1
    assert "gps measurement rejected (gated)" in caplog.text
    assert "accepting NIS" in caplog.text


def test_a_hard_gate_drops_without_recovery_or_log(caplog: pytest.LogCaptureFixture) -> None:
    """``max_nis``: above it the measurement is dropped every time (a wrong match is not a
    drifted filter), counted, left to the caller to log, and the state is untouched."""
    f = RefuelEkf(
        level_state(), np.diag([1.0] * 12) * 0.1, 0.0, EkfNoise(max_consecutive_rejections=3)
    )
    f.imu(0.0, LEVEL_U[:3], LEVEL_U[3:])
    x0 = f.x.copy()
    wrong = level_state()[9:12] + [0.0, 50.0, 0.0]
    with caplog.at_level(logging.WARNING):
        outcomes = [f.update_group("mv", 0.0, wrong, max_nis=21.1) for _ in range(6)]
    assert not any(o.accepted for o in outcomes)
    assert all(o.reason.startswith("dropped: NIS") and o.nis > 1000 for o in outcomes)
    assert f.counts["mv_dropped"] == 6 and f.counts["mv_forced"] == 0
    assert "rejected" not in caplog.text
    np.testing.assert_array_equal(f.x, x0)
    near = level_state()[9:12] + [0.0, 0.05, 0.0]
    ok = f.update_group("mv", 0.0, near, max_nis=21.1)
    assert ok.accepted and ok.nis < 21.1


def test_nan_inputs_are_rejected_and_the_state_stays_finite(
    caplog: pytest.LogCaptureFixture,
) -> None:
    f = RefuelEkf(level_state(), np.eye(12) * 0.1, 0.0)
    f.imu(0.0, LEVEL_U[:3], LEVEL_U[3:])
    with caplog.at_level(logging.WARNING):
        assert not f.imu(0.02, [np.nan, 0, -G0], [0, 0, 0])
        o_gps = f.update_group("gps", 0.02, [np.nan, 0.0, 0.0])
        o_att = f.update_group("attitude", np.nan, [0.0, 0.0, 0.0])
        bad_pose = np.full((4, 4), np.nan)
        o_mv = f.mv(0.02, np.eye(4), bad_pose, C_T_U, 10)
    assert not (o_gps.accepted or o_att.accepted or o_mv.accepted)
    assert o_gps.reason.startswith("nonfinite") and o_mv.reason.startswith("nonfinite")
    assert f.counts["imu_nonfinite"] == 1 and f.counts["mv_nonfinite"] == 1
    assert np.all(np.isfinite(f.x)) and np.all(np.isfinite(f.P))
    assert "NaN" in caplog.text
    with pytest.raises(EkfInputError, match="unknown measurement group 'sonar'"):
        f.update_group("sonar", 0.0, [1.0])
    with pytest.raises(EkfInputError, match="3 values"):
        f.update_group("gps", 0.0, [1.0, 2.0])


def test_out_of_order_and_late_measurements() -> None:
    f = RefuelEkf(level_state(), np.diag([0.1] * 9 + [1.0] * 3), 0.0)
    for k in range(51):
        f.imu(k * DT, LEVEL_U[:3], LEVEL_U[3:])
    assert f.t_s == pytest.approx(1.0)
    assert not f.imu(0.5, LEVEL_U[:3], LEVEL_U[3:])
    assert f.counts["imu_out_of_order"] == 1
    old = f.update_group("gps", 0.5, level_state()[9:12])
    assert not old.accepted and old.reason.startswith("out_of_order")
    # 0.1 s late: the true position at 0.9 s (20 m behind the filter's) is fused lag-free.
    north_before = f.x[9]
    late = f.update_group("gps", 0.9, level_state()[9:12] + [200.0 * 0.9, 0.0, 0.0])
    assert late.accepted and late.nis < 10
    assert abs(f.x[9] - north_before) < 0.05
    # The autopilot rebooted (its clock went back): a reset accepts the new time base.
    f.reset(level_state(), np.eye(12), 0.0)
    assert f.imu(0.02, LEVEL_U[:3], LEVEL_U[3:]) and f.counts["resets"] == 1


def test_missing_imu_coasts_with_growing_covariance(caplog: pytest.LogCaptureFixture) -> None:
    f = RefuelEkf(level_state(), np.eye(12) * 0.01, 0.0)
    f.imu(0.0, LEVEL_U[:3], LEVEL_U[3:])
    f.predict_to(0.4)
    p_before = np.trace(f.P[9:12, 9:12])
    with caplog.at_level(logging.WARNING):
        f.predict_to(3.4)  # 3 s without IMU
    assert "coasting" in caplog.text
    assert np.trace(f.P[9:12, 9:12]) > 10 * p_before
    assert np.all(np.isfinite(f.x)) and np.all(np.isfinite(f.P))
    assert f.x[9] == pytest.approx(200.0 * 3.4, abs=1.0)  # coasts straight on
    assert f.imu(3.4, LEVEL_U[:3], LEVEL_U[3:])
    truth = level_state()[9:12] + [200.0 * 3.4, 0.0, 0.0]
    assert f.update_group("gps", 3.4, truth + [0.0, 2.0, 0.0]).accepted  # not gated: P grew


def test_noise_config_is_checked() -> None:
    with pytest.raises(EkfInputError, match="q_psd"):
        EkfNoise(q_psd=np.full(12, -1.0))
    with pytest.raises(EkfInputError, match="gate_probability"):
        EkfNoise(gate_probability=1.5)
    with pytest.raises(EkfInputError, match="x0"):
        RefuelEkf(np.full(12, np.nan), np.eye(12), 0.0)


def test_mv_pose_covariance_carries_the_estimators_covariance_to_the_uav_position() -> None:
    from companion.ekf import mv_pose_covariance_e, mv_position_e
    from vision.camera import camera_mount
    from vision.geometry import rotation_from_euler

    rng = np.random.default_rng(3)
    E_T_T = np.eye(4)
    E_T_T[:3, :3] = rotation_from_euler(0.3, 0.04, 0.01)
    E_T_T[:3, 3] = [100.0, 20.0, -6000.0]
    C_T_U = camera_mount([5.0, 0.0, -0.5], 0.0, np.radians(25), 0.0)
    X0 = np.array([30.0, 0.5, 4.0, 0.02, -0.4, 0.01])  # t_c, psi, theta, phi of C_T_T

    def pose(X: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rotation_from_euler(*X[3:])
        T[:3, 3] = X[:3]
        return T

    B = rng.normal(size=(6, 6))
    d = np.sqrt([1e-4, 1e-4, 4e-4, 1e-7, 1e-7, 1e-7])  # m, rad: a correlated pose error
    S = (B @ B.T / 6.0 + np.eye(6)) * np.outer(d, d)
    cov = mv_pose_covariance_e(E_T_T, pose(X0), C_T_U, S, residual_px=1.0, n_matched=12)
    assert cov is not None
    # Monte Carlo through the same position function
    samples = rng.multivariate_normal(X0, S, size=4000)
    pts = np.array([mv_position_e(E_T_T, pose(x), C_T_U) for x in samples])
    mc = np.cov(pts.T)
    scale = np.sqrt(np.outer(np.diag(mc), np.diag(mc)))
    assert np.abs(cov - mc).max() < 0.08 * scale.max()  # 4000 samples: a few % off
    # a residual below the floor scales it up to the floor; few corners multiply by 1000
    low = mv_pose_covariance_e(E_T_T, pose(X0), C_T_U, S, residual_px=0.1, n_matched=12)
    assert low is not None
    np.testing.assert_allclose(low, cov * (0.5 / 0.1) ** 2, rtol=1e-6)
    few = mv_pose_covariance_e(E_T_T, pose(X0), C_T_U, S, residual_px=1.0, n_matched=5)
    assert few is not None
    np.testing.assert_allclose(few, cov * 1000.0, rtol=1e-9)
    # a NaN covariance gives None (the caller falls back to Table 11)
    assert mv_pose_covariance_e(E_T_T, pose(X0), C_T_U, np.full((6, 6), np.nan), 1.0, 12) is None
