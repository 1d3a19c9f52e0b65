"""Docking guidance: closed-form LQR answers, eq 1 geometry, and the loop closed on the
design model (double integrator, zero-order hold at the setpoint rate)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from aircraft import load_tanker_features
from companion.config import ConfigError, GuidanceSection, parse_config
from companion.guidance import (
    MAV_FRAME_LOCAL_NED,
    TYPE_MASK_POS_VEL_ACC,
    BodyState,
    DockingGuidance,
    GuidanceError,
    GuidanceInput,
    GuidanceState,
    LqrError,
    PositionTarget,
    advance_setpoint,
    design_docking_lqr,
    guidance_step,
    lqr,
    pack_setpoint,
    path_reference,
    relative_state,
    riccati_residual,
)
from vision.geometry import E_T_P, P_BR_indirect, invert_transform, rotation_z
from vision.reference_path import docking_path

B_T = np.array([-27.2, 0.0, 7.9])
R_U = np.array([4.0, 0.0, -0.9])
V_TANKER = 200.0  # m/s


def _tanker(t: float, psi: float = 0.0) -> BodyState:
    v = V_TANKER * np.array([math.cos(psi), math.sin(psi), 0.0])
    return BodyState(v * t, v, [psi, 0.0, 0.0])


# -- LQR -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("q", "r"), [(1.0, 1.0), (4.0, 0.25), (0.3, 7.0)])
def test_scalar_integrator_closed_form(q: float, r: float) -> None:
    sol = lqr([[0.0]], [[1.0]], [[q]], [[r]])
    assert sol.S[0, 0] == pytest.approx(math.sqrt(q * r), rel=1e-10)
    assert sol.K[0, 0] == pytest.approx(math.sqrt(q / r), rel=1e-10)


@pytest.mark.parametrize(("q1", "q2", "r"), [(1.0, 1.0, 1.0), (0.1, 2.0, 0.5), (9.0, 0.0, 3.0)])
def test_double_integrator_closed_form(q1: float, q2: float, r: float) -> None:
    A = [[0.0, 1.0], [0.0, 0.0]]
    B = [[0.0], [1.0]]
    Q, R = np.diag([q1, q2]), [[r]]
    sol = lqr(A, B, Q, R)
    k1 = math.sqrt(q1 / r)
    k2 = math.sqrt(q2 / r + 2.0 * k1)
    np.testing.assert_allclose(sol.K, [[k1, k2]], rtol=1e-9)
    assert riccati_residual(A, B, Q, R, sol.S) < 1e-10


def test_docking_lqr_structure_and_residual() -> None:
    q, r = (0.1, 1.0, 1.0), 1.0
    law = design_docking_lqr(q, r)
    assert law.K.shape == (3, 9)
    assert riccati_residual(law.A, law.B, law.Q, law.R, law.solution.S) < 1e-10
    # chain of integrators: the first gain is sqrt(q_1 / r) on every axis, axes decoupled
    np.testing.assert_allclose(law.K_i, math.sqrt(q[0] / r) * np.eye(3), atol=1e-10)
    for K in (law.K_p, law.K_d):
        np.testing.assert_allclose(K, K[0, 0] * np.eye(3), atol=1e-10)
        assert K[0, 0] > 0
    assert np.all(law.solution.poles.real < 0)
    # the per-axis 3-state problem gives the same gains
    one = lqr(law.A[::3, ::3], law.B[::3, :1], np.diag(q), [[r]])
    np.testing.assert_allclose(one.K[0], [law.K_i[0, 0], law.K_p[0, 0], law.K_d[0, 0]])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (([[0, 1], [0, 0]], [[0], [1]], [[1, 2], [0, 1]], [[1]]), "Q must be symmetric"),
        (([[0, 1], [0, 0]], [[0], [1]], np.eye(2), [[0.0]]), "R must be positive definite"),
        (([[0, 1], [0, 0]], [[0], [1]], -np.eye(2), [[1.0]]), "Q must be positive semi-def"),
        (([[0, 1], [0, 0]], [[0], [1]], np.eye(3), [[1.0]]), "Q must have shape (2, 2)"),
        (([[0, 1, 0]], [[0], [1]], np.eye(2), [[1.0]]), "A must be square"),
        (([[0, 1], [0, 0]], [[0], [1], [2]], np.eye(2), [[1.0]]), "B must have shape (2, m)"),
        (([[0, 1], [0, np.nan]], [[0], [1]], np.eye(2), [[1.0]]), "A must be finite"),
        (([[1, 0], [0, 1]], [[0], [0]], np.eye(2), [[1.0]]), "no stabilising"),
    ],
)
def test_lqr_bad_input_names_matrix(args: tuple[object, ...], message: str) -> None:
    with pytest.raises(LqrError) as info:
        lqr(*args)  # type: ignore[arg-type]
    assert message in str(info.value)


@pytest.mark.parametrize(
    ("q", "r", "message"),
    [((0.1, -1.0, 1.0), 1.0, "q must be 3 positive"), ((1, 1), 1.0, "q must be 3"),
     ((1.0, 1.0, 1.0), math.nan, "r must be a positive weight; got nan")],
)  # fmt: skip
def test_design_bad_weights(q: tuple[float, ...], r: float, message: str) -> None:
    with pytest.raises(LqrError, match=message):
        design_docking_lqr(q, r)  # type: ignore[arg-type]


# -- geometry --------------------------------------------------------------------------------
def test_relative_state_eq1_by_hand() -> None:
    tanker = BodyState([0.0, 0.0, -6000.0], [V_TANKER, 0.0, 0.0], [0.0, 0.0, 0.0])
    uav = BodyState([-50.0, 0.0, -5990.0], [V_TANKER + 1.0, 0.0, -0.5], [0.0, 0.0, 0.0])
    BR, BR_dot, psi0 = relative_state(uav, tanker, B_T, R_U)
    np.testing.assert_allclose(BR, [18.8, 0.0, -1.2], atol=1e-12)
    np.testing.assert_allclose(BR_dot, [-1.0, 0.0, 0.5], atol=1e-12)
    assert psi0 == 0.0


def test_relative_state_is_invariant_to_heading_and_uses_attitudes() -> None:
    rng = np.random.default_rng(0)
    psi = 0.7
    Rz = rotation_z(psi)
    off = np.array([-45.0, 2.0, 9.0])
    t_euler = [psi, 0.02, -0.01]
    u_euler = [psi + 0.05, 0.04, 0.03]
    for _ in range(5):
        p0 = rng.normal(0.0, 1000.0, 3)
        tanker = BodyState(p0, Rz @ [V_TANKER, 0, 0], t_euler)
        uav = BodyState(p0 + Rz @ off, Rz @ [V_TANKER, 0, 0], u_euler)
        BR, _, psi0 = relative_state(uav, tanker, B_T, R_U)
        assert psi0 == pytest.approx(psi)
        # by hand: B and R in E, then rotated into P
        B_e = p0 + tanker.R_e_b @ B_T
        R_e = uav.position_e + uav.R_e_b @ R_U
        np.testing.assert_allclose(BR, Rz.T @ (B_e - R_e), atol=1e-9)
        # and eq 1 the thesis' way, through the 4x4 transforms (C = U)
        P_T_T = invert_transform(E_T_P(psi0)) @ tanker.E_T_B
        eq1 = P_BR_indirect(P_T_T, tanker.E_T_B, uav.E_T_B, np.eye(4), B_T, R_U)
        np.testing.assert_allclose(BR, eq1, atol=1e-9)


def test_relative_rate_includes_rotation() -> None:
    tanker = BodyState([0.0, 0.0, 0.0], [V_TANKER, 0.0, 0.0], [0.0, 0.0, 0.0])
    uav = BodyState([-50.0, 0.0, 10.0], [V_TANKER, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.1, 0.0])
    _, BR_dot, _ = relative_state(uav, tanker, B_T, R_U, rotation_terms=True)
    # receptacle 4 m ahead, pitching up at 0.1 rad/s: it moves up (-z) at 0.4 m/s (+0.09 x)
    np.testing.assert_allclose(BR_dot, -np.cross([0.0, 0.1, 0.0], R_U), atol=1e-12)
    # off by default (gusty body rates times the lever arms; see the module docstring)
    np.testing.assert_allclose(relative_state(uav, tanker, B_T, R_U)[1], 0.0, atol=1e-12)


def test_path_reference_matches_eq40_and_goal() -> None:
    start, goal, T = np.array([18.8, 0.0, -1.2]), np.array([1.0, 2.0, 3.0]), 20.0
    for t in (0.0, 5.0, 10.0, 20.0, 25.0):
        ref = path_reference(t, start, goal, T)
        br, br_dot, br_ddot = docking_path(t, start - goal, T)
        np.testing.assert_allclose(ref.BR_des, br[0] + goal)
        np.testing.assert_allclose(ref.BR_dot_des, br_dot[0])
        np.testing.assert_allclose(ref.BR_ddot_des, br_ddot[0])
    np.testing.assert_allclose(path_reference(0.0, start, goal, T).BR_des, start)
    np.testing.assert_allclose(path_reference(T, start, goal, T).BR_des, goal)
    # zero-order hold: the mean acceleration over the coming period
    held = path_reference(3.0, start, goal, T, hold_s=0.1)
    v0, v1 = (path_reference(t, start, goal, T).BR_dot_des for t in (3.0, 3.1))
    np.testing.assert_allclose(held.BR_ddot_des, (v1 - v0) / 0.1, rtol=1e-12)
    with pytest.raises(GuidanceError, match="hold_s must be a finite period >= 0 s; got -1"):
        path_reference(0.0, start, goal, T, hold_s=-1.0)


# -- setpoints -------------------------------------------------------------------------------
def test_pack_setpoint_round_trip() -> None:
    sp = PositionTarget(123456, [1.5, -2.25, -6000.0], [200.0, 0.5, -0.25], [0.1, -0.2, 0.3])
    msg = pack_setpoint(sp, target_system=1, target_component=1)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    back = mav.decode(bytearray(msg.pack(mav)))
    assert back.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert back.time_boot_ms == 123456 and back.type_mask == TYPE_MASK_POS_VEL_ACC == 3072
    assert back.coordinate_frame == MAV_FRAME_LOCAL_NED == mavlink2.MAV_FRAME_LOCAL_NED
    assert (back.target_system, back.target_component) == (1, 1)
    got = [back.x, back.y, back.z, back.vx, back.vy, back.vz, back.afx, back.afy, back.afz]
    want = np.concatenate([sp.position_e, sp.velocity_e, sp.acceleration_e])
    np.testing.assert_allclose(got, want, rtol=1e-6)  # float32 on the wire


def test_setpoint_bad_input() -> None:
    with pytest.raises(GuidanceError, match="time_boot_ms .* got -1"):
        PositionTarget(-1, [0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(GuidanceError, match="position_e must have 3 components"):
        PositionTarget(0, [0, 0], [0, 0, 0], [0, 0, 0])
    bad = PositionTarget(0, [0, math.nan, 0], [0, 0, 0], [0, 0, 0])
    assert not bad.finite
    with pytest.raises(GuidanceError, match="non-finite setpoint"):
        pack_setpoint(bad, 1, 1)
    ok = PositionTarget(0, [0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(GuidanceError, match="target_system must be an integer 0..255; got 256"):
        pack_setpoint(ok, 256, 1)
    with pytest.raises(GuidanceError, match="time_boot_ms"):
        GuidanceInput(1.5, _tanker(0.0), _tanker(0.0))  # type: ignore[arg-type]


def test_advance_setpoint_extrapolates_like_the_autopilot() -> None:
    sp = PositionTarget(1000, [0.0, 0.0, -6000.0], [200.0, 1.0, 0.0], [0.0, 0.5, -1.0])
    later = advance_setpoint(sp, 1020)
    np.testing.assert_allclose(later.position_e, [4.0, 0.0201, -6000.0002], atol=1e-12)
    np.testing.assert_allclose(later.velocity_e, [200.0, 1.01, -0.02], atol=1e-12)
    np.testing.assert_allclose(later.acceleration_e, sp.acceleration_e)
    assert later.time_boot_ms == 1020 and later.type_mask == 3072
    back = advance_setpoint(later, 1000)
    np.testing.assert_allclose(back.position_e, sp.position_e, atol=1e-9)
    with pytest.raises(GuidanceError, match="got -5"):
        advance_setpoint(sp, -5)


def test_non_finite_estimate_gives_no_setpoint() -> None:
    law = design_docking_lqr((0.1, 1.0, 1.0), 1.0)
    uav = BodyState([math.nan, 0, 0], [0, 0, 0], [0, 0, 0])
    ref = path_reference(0.0, [10, 0, 0], [0, 0, 0], 30.0)
    state = GuidanceState(np.array([1.0, 2.0, 3.0]), 100)
    new, out = guidance_step(state, GuidanceInput(200, uav, _tanker(0.0)), ref, law, B_T, R_U)
    assert out.setpoint is None and "non-finite" in out.reason
    assert new is state


def test_setpoint_built_on_autopilot_position() -> None:
    law = design_docking_lqr((0.1, 1.0, 1.0), 1.0)
    tanker = _tanker(0.0)
    uav = BodyState([-50.0, 0, 10.0], tanker.velocity_e, [0, 0, 0])
    ap_p, ap_v = np.array([-48.0, 1.0, 11.0]), np.array([199.0, 0.0, 0.0])
    ref = path_reference(0.0, [18.8, 0, -1.2], [0, 0, 0], 30.0)
    _, out = guidance_step(
        GuidanceState(), GuidanceInput(0, uav, tanker, ap_p, ap_v), ref, law, B_T, R_U
    )
    assert out.setpoint is not None
    np.testing.assert_allclose(out.setpoint.position_e, ap_p)
    np.testing.assert_allclose(out.setpoint.velocity_e, ap_v)
    # on the path with zero error: the command is the path's own feed-forward acceleration
    np.testing.assert_allclose(out.error_p, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.accel_cmd_p, -ref.BR_ddot_des, atol=1e-12)


def test_docking_guidance_from_config() -> None:
    g = DockingGuidance(parse_config("[guidance]\nlqr_q = [0.2, 1.0, 1.0]").guidance)
    np.testing.assert_allclose(g.window_center_t, load_tanker_features().window_center_t)
    assert g.law.K_i[0, 0] == pytest.approx(math.sqrt(0.2 / 300.0))  # default lqr_r = 300
    assert g.config.setpoint_mode == "target"
    with pytest.raises(ConfigError, match="guidance.setpoint_mode = 'velocity'"):
        parse_config('[guidance]\nsetpoint_mode = "velocity"')


def test_target_mode_puts_the_error_into_position_and_velocity() -> None:
    law = design_docking_lqr((0.1, 1.0, 1.0), 300.0)
    psi = 0.5
    tanker = _tanker(0.0, psi)
    Rz = rotation_z(psi)
    uav = BodyState(Rz @ [-45.0, 1.0, 9.0], tanker.velocity_e + Rz @ [0.5, 0.0, 0.0], [psi, 0, 0])
    ref = path_reference(3.0, [18.8, 0, -1.2], [0, 0, 0], 30.0)
    inp = GuidanceInput(0, uav, tanker)
    _, tgt = guidance_step(GuidanceState(), inp, ref, law, B_T, R_U, mode="target")
    _, acc = guidance_step(GuidanceState(), inp, ref, law, B_T, R_U, mode="acceleration")
    assert tgt.setpoint is not None and acc.setpoint is not None
    np.testing.assert_allclose(acc.setpoint.position_e, uav.position_e)
    np.testing.assert_allclose(tgt.setpoint.position_e, uav.position_e + Rz @ tgt.error_p)
    np.testing.assert_allclose(
        tgt.setpoint.velocity_e, uav.velocity_e + Rz @ (tgt.BR_dot_p - ref.BR_dot_des)
    )
    np.testing.assert_allclose(tgt.setpoint.acceleration_e, acc.setpoint.acceleration_e)
    # the target is where the CG must be for the receptacle to sit on the path
    moved = BodyState(tgt.setpoint.position_e, uav.velocity_e, uav.euler)
    np.testing.assert_allclose(relative_state(moved, tanker, B_T, R_U)[0], ref.BR_des, atol=1e-9)
    with pytest.raises(GuidanceError, match="mode must be one of .* got 'position'"):
        guidance_step(GuidanceState(), inp, ref, law, B_T, R_U, mode="position")


# -- closed loop on the design model ---------------------------------------------------------
def _fly(
    psi: float,
    offset_e: np.ndarray,
    t_f: float,
    t_end: float,
    disturbance: np.ndarray | None = None,
    integrate: bool = True,
    rate_hz: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Dock on the ZOH double integrator; returns per-step errors and P_BR, (K, 3) each."""
    g = DockingGuidance(GuidanceSection(t_f_s=t_f, setpoint_mode="acceleration", lqr_r=1.0), B_T)
    h = 1.0 / rate_hz
    p = np.asarray(offset_e, dtype=np.float64).copy()
    v = _tanker(0.0, psi).velocity_e.copy()
    d = np.zeros(3) if disturbance is None else disturbance
    BR0, _, _ = g.relative(BodyState(p, v, [psi, 0, 0]), _tanker(0.0, psi))
    errors, brs = [], []
    for k in range(round(t_end * rate_hz) + 1):
        t = k * h
        uav = BodyState(p, v, [psi, 0.0, 0.0])
        ref = path_reference(t, BR0, np.zeros(3), t_f, hold_s=h)
        out = g.step(GuidanceInput(round(t * 1000), uav, _tanker(t, psi)), ref, integrate)
        assert out.setpoint is not None
        errors.append(out.error_p)
        brs.append(out.BR_p)
        a = out.setpoint.acceleration_e + d
        p = p + v * h + 0.5 * a * h * h
        v = v + a * h
    return np.array(errors), np.array(brs)


@pytest.mark.parametrize("psi", [0.0, 2.3])
def test_closed_loop_tracks_eq40_path_to_mm(psi: float) -> None:
    offset = rotation_z(psi) @ np.array([-50.0, 3.0, 10.0])
    errors, brs = _fly(psi, offset, t_f=30.0, t_end=40.0)
    assert np.abs(errors).max() < 1e-3  # m, whole path
    assert np.abs(brs[0]).max() > 10.0  # it did start far away
    assert np.abs(brs[-1]).max() < 1e-3  # contact: the receptacle at B


def test_integral_removes_constant_disturbance() -> None:
    dist = np.array([0.05, -0.03, 0.08])  # m/s^2, e.g. wake
    offset = np.array([-50.0, 0.0, 10.0])
    errors, _ = _fly(0.0, offset, t_f=30.0, t_end=70.0, disturbance=dist)
    errors_p, _ = _fly(0.0, offset, t_f=30.0, t_end=70.0, disturbance=dist, integrate=False)
    assert np.abs(errors[-1]).max() < 1e-3
    # without the integral the error settles at d / K_p (about 3 cm here)
    assert np.abs(errors_p[-1]).max() > 0.02
