"""The refueling hook: telemetry into the EKF, the tanker track, P_BR on the fused state."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from aircraft import load_tanker_features
from companion.config import CompanionConfig, LinkSection
from companion.frames import Frame
from companion.guidance import BodyState, relative_state
from companion.link import Link
from companion.refuel import RefuelError, RefuelLoop, TankerTrack, air_data
from companion.telemetry import TelemetrySample, nonfinite_fields
from vision.geometry import invert_transform, rotation_from_euler

UAV, TANKER = 1, 2
V = 200.0


def _sample(msg: object, sysid: int) -> TelemetrySample:
    return TelemetrySample(msg, sysid, 1, 0, None, nonfinite_fields(msg))


def _feed(loop: RefuelLoop, t_ms: int, uav_p: np.ndarray, tanker_p: np.ndarray) -> None:
    """One 50 Hz tick of level flight at V along north: IMU, attitude, positions."""
    g = 9.80665
    imu = mavlink2.MAVLink_highres_imu_message(
        t_ms * 1000, 0.0, 0.0, -g, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    loop._on_sample(_sample(imu, UAV))
    att = mavlink2.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    loop._on_sample(_sample(att, UAV))
    loop._on_sample(_sample(att, TANKER))
    dt = t_ms * 1e-3
    for sysid, p in ((UAV, uav_p), (TANKER, tanker_p)):
        x = p + np.array([V * dt, 0.0, 0.0])
        lpn = mavlink2.MAVLink_local_position_ned_message(t_ms, *x, V, 0.0, 0.0)
        loop._on_sample(_sample(lpn, sysid))


def _frame(t_ms: int) -> Frame:
    return Frame(np.zeros((480, 640, 3), np.uint8), t_ms * 1_000_000, t_ms // 100, 0)


def _link() -> Link:
    link = Link(LinkSection(url="udpin:127.0.0.1:0", sysid=UAV, allow_sysids=(TANKER,)))
    return link  # not started: send() only queues


def test_air_data_by_hand() -> None:
    np.testing.assert_allclose(air_data(np.array([V, 0, 0]), np.zeros(3)), [V, 0, 0], atol=1e-12)
    # nose 0.1 rad up in level flight: the air comes from below, alpha = +0.1
    out = air_data(np.array([V, 0, 0]), np.array([0.0, 0.1, 0.0]))
    np.testing.assert_allclose(out, [V, 0.1, 0.0], atol=1e-12)
    # side-slip: velocity 0.05 rad to the right of the nose
    out = air_data(V * np.array([math.cos(0.05), math.sin(0.05), 0]), np.zeros(3))
    np.testing.assert_allclose(out, [V, 0.0, 0.05], atol=1e-12)
    assert air_data(np.zeros(3), np.zeros(3))[0] == 0.0  # at rest: angles 0, no NaN


def test_tanker_track_smooths_noise_and_extrapolates() -> None:
    rng = np.random.default_rng(0)
    track = TankerTrack()
    raw, smooth = [], []
    for k in range(300):
        t = 0.1 * k
        truth = np.array([V * t, 0.0, -6000.0])
        meas = truth + rng.normal(0.0, 0.15, 3)
        track.position(t, meas, np.array([V, 0.0, 0.0]))
        track.attitude(t, np.array([0.0, 0.05, 0.0]) + rng.normal(0, 0.045, 3), np.zeros(3))
        if k > 100:
            raw.append(meas - truth)
            smooth.append(track.position_e - truth)  # type: ignore[operator]
    assert np.std(smooth) < 0.5 * np.std(raw)
    st = track.at(30.0)
    assert st is not None
    np.testing.assert_allclose(st.position_e[0], V * 30.0, atol=0.3)
    assert abs(st.euler[1] - 0.05) < 0.02  # 0.045 rad noise smoothed to < 0.02
    with pytest.raises(RefuelError, match="gain_attitude must be in .* got 0"):
        TankerTrack(gain_attitude=0.0)
    assert TankerTrack().at(0.0) is None


def test_bad_tanker_sysid_names_it() -> None:
    with pytest.raises(RefuelError, match="got 300"):
        RefuelLoop(CompanionConfig(), tanker_sysid=300)


def test_waits_for_telemetry_then_fuses_and_computes_P_BR() -> None:
    loop = RefuelLoop(CompanionConfig())
    link = _link()
    rec = loop.process(link, _frame(1000))
    assert loop.ekf is None and "waiting" in rec["error"] and rec["phase"] == "link_wait"
    features = load_tanker_features()
    tanker_p = np.array([0.0, 0.0, -6000.0])
    uav_p = tanker_p + np.array([-50.0, 0.0, 10.0])
    for t_ms in range(1000, 3001, 20):
        _feed(loop, t_ms, uav_p, tanker_p)
    # a NaN fix and a foreign system are ignored
    bad = mavlink2.MAVLink_local_position_ned_message(3001, math.nan, 0, 0, V, 0, 0)
    loop._on_sample(_sample(bad, UAV))
    foreign = mavlink2.MAVLink_local_position_ned_message(3001, 1e6, 1e6, 0, V, 0, 0)
    loop._on_sample(_sample(foreign, 7))
    rec = loop.process(link, _frame(3000))
    assert loop.ekf is not None
    assert rec["matches"]["valid"] is False  # a black frame: no MV, GPS/INS carries on
    x = loop.ekf.x
    np.testing.assert_allclose(x[9:12], uav_p + [V * 3.0, 0, 0], atol=0.05)
    # P_BR by hand (eq 1) from the true relative geometry
    t = 3.0
    want, _, _ = relative_state(
        BodyState(uav_p + [V * t, 0, 0], [V, 0, 0], [0, 0, 0]),
        BodyState(tanker_p + [V * t, 0, 0], [V, 0, 0], [0, 0, 0]),
        features.window_center_t,
        CompanionConfig().guidance.receptacle_u_m,
    )
    np.testing.assert_allclose(rec["P_BR"], want, atol=0.1)
    np.testing.assert_allclose(want, [18.8, 0.0, -1.2], atol=1e-9)
    assert rec["ekf"]["p_mv_e"] is None and rec["shadow"]["source"] == "gps"
    # the link is not up: no setpoint is commanded
    assert rec["phase"] == "link_wait" and rec["setpoint"] is None and loop.setpoints_sent == 0


def test_frame_without_stamp_is_flagged() -> None:
    loop = RefuelLoop(CompanionConfig())
    frame = Frame(np.zeros((480, 640, 3), np.uint8), None, 0, 0)
    rec = loop.process(_link(), frame)
    assert "time stamp" in rec["error"]


def test_tanker_track_follows_a_pitching_tanker_with_its_rates() -> None:
    """The complementary filter moves the attitude on with the broadcast rates, so a steady
    pitch rate is followed without the lag a plain low-pass would have (0.009 rad here)."""
    rng = np.random.default_rng(1)
    q = 0.01  # rad/s
    track = TankerTrack()
    for k in range(101):
        t = 0.1 * k
        noisy = np.array([0.0, 0.02 + q * t, 0.0]) + rng.normal(0.0, math.radians(0.1), 3)
        track.attitude(t, noisy, np.array([0.0, q, 0.0]) + rng.normal(0.0, 0.0035, 3))
        track.position(t, np.array([V * t, 0.0, -6000.0]), np.array([V, 0.0, 0.0]))
    st = track.at(10.0)
    assert st is not None
    assert abs(st.euler[1] - (0.02 + q * 10.0)) < 0.002


def _flying_loop(t_end_ms: int) -> tuple[RefuelLoop, np.ndarray, np.ndarray]:
    loop = RefuelLoop(CompanionConfig())
    tanker_p = np.array([0.0, 0.0, -6000.0])
    uav_p = tanker_p + np.array([-50.0, 0.0, 10.0])
    for t_ms in range(1000, t_end_ms + 1, 20):
        _feed(loop, t_ms, uav_p, tanker_p)
    loop.process(_link(), _frame(1000))  # starts the EKF
    for t_ms in range(1000, t_end_ms + 1, 20):
        _feed(loop, t_ms, uav_p, tanker_p)
    loop._drain(UAV)
    return loop, uav_p, tanker_p


def test_mv_gate_compares_at_the_frame_time_not_the_filters() -> None:
    """A pose from a frame 50 ms older than the filter is 10 m behind at 200 m/s: it must be
    gated against the position at its own time, and accepted."""
    loop, uav_p, tanker_p = _flying_loop(3000)
    ekf = loop.ekf
    assert ekf is not None
    ekf.predict_to(3.05)
    t_frame = 3.0
    E_T_T = np.eye(4)
    E_T_T[:3, 3] = tanker_p + [V * t_frame, 0, 0]
    C_T_T = np.eye(4)
    C_T_T[:3, 3] = [50.0, 0.0, -10.0]
    p_mv = uav_p + [V * t_frame, 0, 0]
    out = loop._mv_update(ekf, t_frame, E_T_T, C_T_T, p_mv, 12)
    assert out is not None and out.accepted, out
    # the same pose taken as if it were of the filter's time is far off: refused
    assert loop._mv_update(ekf, 3.05, E_T_T, C_T_T, p_mv, 12) is None


def test_mv_attitude_pulls_the_fused_attitude() -> None:
    loop, _, _ = _flying_loop(3000)
    ekf = loop.ekf
    assert ekf is not None
    before = ekf.x[6:9].copy()
    # An MV pose implying the UAV is pitched 0.5 deg up relative to the (level) tanker.
    E_T_T = np.eye(4)
    E_T_T[:3, 3] = ekf.position_e + [50.0, 0.0, -10.0]
    E_T_U = np.eye(4)
    E_T_U[:3, :3] = rotation_from_euler(0.0, math.radians(0.5), 0.0)
    E_T_U[:3, 3] = ekf.position_e
    C_T_T = loop.C_T_U @ invert_transform(E_T_U) @ E_T_T
    loop._mv_attitude_update(ekf, ekf.t_s, E_T_T, C_T_T)
    moved = ekf.x[7] - before[1]
    assert 0.8 * math.radians(0.5) < moved <= math.radians(0.5) + 1e-6


def test_gps_bias_seen_by_mv_is_taken_out_of_the_gps_fixes() -> None:
    loop, uav_p, tanker_p = _flying_loop(3000)
    bias = np.array([0.2, -0.1, 0.3])
    t = 3.0
    for _ in range(300):  # 30 s of frames at 10 Hz: the 5 s low-pass has converged
        p_mv = uav_p + [V * t, 0, 0]
        assert loop._gps is not None
        loop._gps = (t, p_mv + bias, np.array([V, 0.0, 0.0]))
        loop._track_gps_bias(t, p_mv)
    np.testing.assert_allclose(loop.gps_bias_e, bias, atol=1e-3)
    # a fix carrying the bias is fused as if it had none
    ekf = loop.ekf
    assert ekf is not None
    before = ekf.position_e.copy()
    lpn = mavlink2.MAVLink_local_position_ned_message(
        round(ekf.t_s * 1000), *(before + bias), V, 0.0, 0.0
    )
    loop._on_sample(_sample(lpn, UAV))
    loop._drain(UAV)
    assert ekf.counts["gps_accepted"] >= 1
    np.testing.assert_allclose(ekf.position_e, before, atol=0.02)
    # a stale fix (more than 0.5 s from the frame) leaves the estimate alone
    loop._gps = (t - 1.0, np.zeros(3), np.zeros(3))
    loop._track_gps_bias(t, uav_p)
    np.testing.assert_allclose(loop.gps_bias_e, bias, atol=1e-3)


def test_no_setpoint_from_stale_telemetry_and_the_first_after_the_gap_is_at_the_uav() -> None:
    """A link loss: the first thing heard again is a frame, 4 s after the last telemetry.
    The coasted filter and the extrapolated tanker track are not flown from (no MV update,
    no setpoint); once telemetry is back (EKF restarted) the breakaway path starts at the
    fresh estimate and its first setpoint is at the UAV (CG target, m, E)."""
    import dataclasses

    from companion.phases import Phase

    loop, uav_p, tanker_p = _flying_loop(3000)
    link = _link()  # never connected: an active phase breaks away for link loss
    rec = loop.process(link, _frame(3000))
    loop.phases.state = dataclasses.replace(
        loop.phases.state, phase=Phase.DOCKING, since_s=3.0, entry_BR_p=np.array(rec["P_BR"])
    )
    rec = loop.process(link, _frame(3100))
    assert rec["phase"] == "breakaway" and rec["setpoint"] is not None  # fresh: flown
    sent = loop.setpoints_sent
    rec = loop.process(link, _frame(7100))  # 4.1 s without telemetry
    assert rec.get("setpoint") is None and loop.setpoints_sent == sent, rec
    assert rec["error"].startswith("waiting for fresh telemetry: UAV telemetry 4.10 s old")
    assert "tanker datalink 4.10 s old (limit 3 s)" in rec["error"]
    assert rec["phase"] == "breakaway"
    assert loop.phases.state.entry_BR_p is None  # the path waits for a trusted estimate
    for t_ms in range(7100, 7601, 20):
        _feed(loop, t_ms, uav_p, tanker_p)
    loop._drain(UAV)
    rec = loop.process(link, _frame(7600))
    assert rec["setpoint"] is not None
    assert loop.phases.state.entry_BR_p is not None
    sp_t = rec["setpoint"]["time_boot_ms"] * 1e-3
    uav_now = uav_p + [V * sp_t, 0.0, 0.0]
    np.testing.assert_allclose(rec["setpoint"]["position_e"], uav_now, atol=0.3)
    np.testing.assert_allclose(rec["setpoint"]["velocity_e"], [V, 0.0, 0.0], atol=0.3)


def test_a_frame_planned_while_it_decodes_gives_the_same_record() -> None:
    """RefuelLoop.prepare (run while the JPEG decodes) predicts the EKF to the frame's time;
    the frame uses that plan only when no telemetry came in between, and either way its
    record is the one an unplanned frame gets."""
    planned, uav_p, tanker_p = _flying_loop(3000)
    plain, _, _ = _flying_loop(3000)
    link = _link()

    def key(rec: dict[str, object]) -> tuple[object, ...]:
        ekf = rec["ekf"]
        assert isinstance(ekf, dict)
        x, P = (np.asarray(ekf[k]).tolist() for k in ("x", "P_diag"))
        return (np.asarray(rec["P_BR"]).tolist(), x, P, rec["phase"])

    planned.prepare(3_020_000_000)
    rec = planned.process(link, _frame(3020))
    assert rec["planned"] is True and rec["timings_ms"]["plan"] > 0.0
    want = plain.process(link, _frame(3020))
    assert want["planned"] is False and key(rec) == key(want)
    assert "plan" not in want["timings_ms"]
    # telemetry after the plan: the frame plans again from the updated filter
    planned.prepare(3_040_000_000)
    for loop in (planned, plain):
        _feed(loop, 3040, uav_p, tanker_p)
    rec = planned.process(link, _frame(3040))
    assert rec["planned"] is False and key(rec) == key(plain.process(link, _frame(3040)))
    # a plan for another frame time is not used; nor is a plan without a stamp made
    planned.prepare(3_100_000_000)
    assert planned.process(link, _frame(3060))["planned"] is False
    planned.prepare(None)
    assert planned._plan is None
