"""The refueling state machine: every transition, every breakaway cause, the hysteresis."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import GuidanceSection, parse_config
from companion.envelope import SafetyEnvelope
from companion.guidance import BodyState, DockingGuidance, GuidanceInput
from companion.phases import (
    Cause,
    Command,
    Phase,
    PhaseError,
    PhaseInputs,
    PhaseMachine,
    PhaseParams,
    phase_reference,
    window_contains,
)
from sitl.autopilot_tanker import tanker_autopilot_for
from sitl.autopilot_uav import guided_autopilot_for
from sitl.fdm import Aircraft
from sitl.setpoints import Setpoint, TankerPose
from sitl.state import AircraftState
from sitl.world import World, WorldConfig
from vision.reference_path import docking_path

CFG = GuidanceSection(
    t_f_s=10.0,
    precontact_t_s=2.0,
    precontact_settle_s=0.5,
    contact_confirm_s=1.0,
    window_exit_s=0.5,
    window_hysteresis_m=0.2,
    divergence_s=0.5,
    breakaway_t_s=3.0,
    docking_timeout_margin_s=5.0,
    estimate_timeout_s=1.0,
    max_sigma_m=2.0,
    max_nis=30.0,
)
PRE = np.array(CFG.precontact_br_m)


def _ok(t: float, BR: object = PRE, **kw: object) -> PhaseInputs:
    args: dict[str, object] = dict(
        time_s=t, link_ok=True, estimate_time_s=t, BR_p=BR, sigma_m=0.1, nis=1.0
    )
    args.update(kw)
    return PhaseInputs(**args)  # type: ignore[arg-type]


def _machine(cfg: GuidanceSection = CFG) -> PhaseMachine:
    return PhaseMachine.from_config(cfg)


def _drive(target: Phase, cfg: GuidanceSection = CFG) -> tuple[PhaseMachine, float]:
    """A machine brought to ``target`` along the nominal path; returns it and the time."""
    m = _machine(cfg)
    steps = [
        (0.0, PRE, Phase.PRE_CONTACT),
        (2.0, PRE, Phase.PRE_CONTACT),
        (2.5, PRE, Phase.DOCKING),
        (3.0, [0.1, 0.0, -0.1], Phase.CONTACT),
        (4.0, [0.1, 0.0, -0.1], Phase.HOLD),
    ]
    for t, BR, phase in steps:
        out = m.step(_ok(t, BR))
        assert out.phase is phase, (t, out)
        if phase is target:
            return m, t
    raise AssertionError(target)  # pragma: no cover


def test_nominal_sequence_with_reasons_and_logs() -> None:
    m = _machine()
    out = m.step(_ok(0.0))
    assert (out.previous, out.phase, out.changed) == (Phase.LINK_WAIT, Phase.PRE_CONTACT, True)
    assert out.reset_integral and "link_wait -> pre_contact" in out.log[-1]
    assert m.step(_ok(1.9)).changed is False  # the pre-contact path is still running
    assert m.step(_ok(2.0)).phase is Phase.PRE_CONTACT  # settle timer starts
    out = m.step(_ok(2.5))
    assert out.phase is Phase.DOCKING and not out.reset_integral
    assert "settled at pre-contact" in out.reasons[0]
    np.testing.assert_allclose(m.state.entry_BR_p, PRE)  # eq 38: P_BR_des(0) = P_BR(0)
    out = m.step(_ok(3.0, [0.4, -0.3, 0.45]))
    assert out.phase is Phase.CONTACT and "inside the window" in out.reasons[0]
    assert m.step(_ok(3.9, [0.4, -0.3, 0.45])).phase is Phase.CONTACT
    out = m.step(_ok(4.0, [0.0, 0.0, 0.0]))
    assert out.phase is Phase.HOLD and "for 1.00 s" in out.reasons[0]
    assert m.step(_ok(100.0, [0.3, 0.3, 0.3])).phase is Phase.HOLD


@pytest.mark.parametrize(
    "bad",
    [
        {"link_ok": False},
        {"estimate_time_s": None},
        {"BR_p": None},
        {"sigma_m": 5.0},
        {"sigma_m": math.nan},
    ],
)
def test_link_wait_needs_link_and_healthy_estimate(bad: dict[str, object]) -> None:
    m = _machine()
    out = m.step(_ok(0.0, **bad))
    assert out.phase is Phase.LINK_WAIT and not out.changed
    assert m.reference(0.0) is None  # no setpoints while waiting
    # an operator breakaway while waiting is logged and does not start an approach
    out = m.step(_ok(0.1, command=Command.BREAKAWAY))
    assert out.phase is Phase.LINK_WAIT and "ignored" in out.log[0]
    assert m.step(_ok(0.2)).phase is Phase.PRE_CONTACT


def test_precontact_settle_hysteresis_and_engage() -> None:
    m = _machine()
    m.step(_ok(0.0))
    m.step(_ok(2.0))
    # leaving the tolerance restarts the settle timer
    m.step(_ok(2.3, PRE + [CFG.precontact_tolerance_m + 0.1, 0.0, 0.0]))
    assert m.step(_ok(2.5)).phase is Phase.PRE_CONTACT
    assert m.step(_ok(3.0)).phase is Phase.DOCKING
    # auto_engage off: settled, but docking waits for the operator
    m = _machine(dataclasses.replace(CFG, auto_engage=False))
    for t in (0.0, 2.0, 2.5, 10.0):
        assert m.step(_ok(t)).phase is Phase.PRE_CONTACT
    out = m.step(_ok(10.1, command=Command.ENGAGE))
    assert out.phase is Phase.DOCKING and "operator engaged docking" in out.log


def test_contact_confirm_restarts_when_leaving_the_window() -> None:
    m, t = _drive(Phase.CONTACT)
    # just outside the window but inside the hysteresis band: no breakaway, timer restarts
    assert m.step(_ok(t + 0.6, [0.6, 0.0, 0.0])).phase is Phase.CONTACT
    assert m.step(_ok(t + 0.7, [0.1, 0.0, 0.0])).phase is Phase.CONTACT
    assert m.step(_ok(t + 1.6, [0.1, 0.0, 0.0])).phase is Phase.CONTACT
    assert m.step(_ok(t + 1.7, [0.1, 0.0, 0.0])).phase is Phase.HOLD


@pytest.mark.parametrize("phase", [Phase.CONTACT, Phase.HOLD])
def test_window_exit_with_hysteresis(phase: Phase) -> None:
    m, t = _drive(phase)
    band = [0.69, 0.0, 0.0]  # beyond 0.5 m, within 0.5 + 0.2 m
    for k in range(1, 20):
        assert m.step(_ok(t + 0.1 * k, band)).phase is phase
    t += 2.0
    out_br = [0.0, -0.75, 0.0]
    assert m.step(_ok(t, out_br)).phase is phase
    assert m.step(_ok(t + 0.3, [0.0, 0.0, 0.0])).phase is phase  # back in: timer cleared
    assert m.step(_ok(t + 0.4, out_br)).phase is phase
    assert m.step(_ok(t + 0.8, out_br)).phase is phase
    out = m.step(_ok(t + 0.9, out_br))
    assert out.phase is Phase.BREAKAWAY and out.causes == (Cause.WINDOW_EXIT,)
    assert "window_exit" in out.log[-1] and "out of the window" in out.reasons[0]


CAUSE_INPUTS = [
    (Cause.LINK_LOSS, {"link_ok": False}),
    (Cause.ESTIMATE_LOSS, {"estimate_time_s": -10.0}),
    (Cause.ESTIMATE_LOSS, {"BR_p": [math.nan, 0.0, 0.0]}),
    (Cause.ESTIMATE_LOSS, {"BR_p": None}),
    (Cause.COVARIANCE, {"sigma_m": 2.5}),
    (Cause.COVARIANCE, {"sigma_m": math.inf}),
    (Cause.OPERATOR, {"command": Command.BREAKAWAY}),
]


@pytest.mark.parametrize("phase", [Phase.PRE_CONTACT, Phase.DOCKING, Phase.CONTACT, Phase.HOLD])
@pytest.mark.parametrize(("cause", "bad"), CAUSE_INPUTS)
def test_every_breakaway_cause_from_every_phase(
    phase: Phase, cause: Cause, bad: dict[str, object]
) -> None:
    m, t = _drive(phase)
    BR = m.state.entry_BR_p if phase is not Phase.HOLD else np.zeros(3)
    kw = {"BR": BR, **bad}
    if "BR_p" in bad:
        kw["BR"] = kw.pop("BR_p")
    out = m.step(_ok(t + 0.1, **kw))  # type: ignore[arg-type]
    assert out.phase is Phase.BREAKAWAY and out.previous is phase
    assert cause in out.causes and out.reset_integral
    assert cause.value in out.log[-1]


@pytest.mark.parametrize("phase", [Phase.PRE_CONTACT, Phase.DOCKING, Phase.HOLD])
def test_innovation_divergence_needs_dwell(phase: Phase) -> None:
    m, t = _drive(phase)
    BR = m.state.entry_BR_p if phase is not Phase.HOLD else np.zeros(3)
    # one spike, then normal: no breakaway
    assert m.step(_ok(t + 0.1, BR, nis=100.0)).phase is phase
    assert m.step(_ok(t + 0.2, BR, nis=2.0)).phase is phase
    assert m.step(_ok(t + 0.8, BR, nis=100.0)).phase is phase
    assert m.step(_ok(t + 1.0, BR, nis=math.nan)).phase is phase  # no update: timer kept
    out = m.step(_ok(t + 1.3, BR, nis=100.0))
    assert out.phase is Phase.BREAKAWAY and out.causes == (Cause.INNOVATION,)
    assert "NIS 100 above 30 for 0.50 s" in out.reasons[0]


def test_docking_timeout() -> None:
    m, t = _drive(Phase.DOCKING)
    far = [5.0, 0.0, 0.0]
    assert m.step(_ok(t + 15.0, far)).phase is Phase.DOCKING  # t_f + margin = 15 s
    out = m.step(_ok(t + 15.1, far))
    assert out.phase is Phase.BREAKAWAY and out.causes == (Cause.DOCKING_TIMEOUT,)


def test_breakaway_retry_reset_and_estimate_return() -> None:
    m, t = _drive(Phase.HOLD)
    out = m.step(_ok(t + 0.1, np.zeros(3), command=Command.BREAKAWAY))
    assert out.phase is Phase.BREAKAWAY
    t0 = t + 0.1
    assert m.step(_ok(t0 + 2.9, [10.0, 0, -3])).phase is Phase.BREAKAWAY
    assert m.step(_ok(t0 + 3.1, [30.0, 0, -6], link_ok=False)).phase is Phase.BREAKAWAY
    out = m.step(_ok(t0 + 3.2, [30.0, 0, -6]))
    assert out.phase is Phase.PRE_CONTACT and "attempt 2" in out.reasons[0]
    assert m.state.attempts == 1 and out.reset_integral
    # no retry without auto_retry; RESET goes back to link wait; RESET elsewhere is ignored
    m, t = _drive(Phase.DOCKING, dataclasses.replace(CFG, auto_retry=False))
    out = m.step(_ok(t + 0.1, command=Command.RESET))
    assert out.phase is Phase.DOCKING and "reset ignored" in out.log[0]
    m.step(_ok(t + 0.2, link_ok=False))
    assert m.step(_ok(t + 60.0)).phase is Phase.BREAKAWAY
    out = m.step(_ok(t + 60.1, command=Command.RESET))
    assert out.phase is Phase.LINK_WAIT and "operator reset" in out.reasons[0]
    # breakaway entered without an estimate: its path starts when P_BR comes back
    m, t = _drive(Phase.DOCKING)
    m.step(_ok(t + 0.1, None))
    assert m.phase is Phase.BREAKAWAY and m.reference(t + 0.1) is None
    out = m.step(_ok(t + 2.0, [5.0, 0.0, -1.0]))
    assert out.phase is Phase.BREAKAWAY and "breakaway path starts" in out.log[0]
    ref = m.reference(t + 2.0)
    assert ref is not None
    np.testing.assert_allclose(ref.BR_des, [5.0, 0.0, -1.0])
    assert m.step(_ok(t + 4.9, [5.0, 0.0, -1.0])).phase is Phase.BREAKAWAY  # 3 s from 2.0
    assert m.step(_ok(t + 5.0, [5.0, 0.0, -1.0])).phase is Phase.PRE_CONTACT


def test_phase_references() -> None:
    m, t = _drive(Phase.DOCKING)
    for dt in (0.0, 2.5, 5.0, 10.0, 12.0):
        ref = m.reference(t + dt)
        assert ref is not None
        br, br_dot, _ = docking_path(dt, PRE, CFG.t_f_s)
        np.testing.assert_allclose(ref.BR_des, br[0])
        np.testing.assert_allclose(ref.BR_dot_des, br_dot[0])
    m.step(_ok(t + 10.0, [0.0, 0.0, 0.0]))
    ref = m.reference(t + 10.5)
    assert m.phase is Phase.CONTACT and ref is not None
    np.testing.assert_array_equal(ref.BR_des, 0.0)
    # pre-contact: from where it started to precontact_br_m in precontact_t_s
    m = _machine()
    m.step(_ok(5.0, [40.0, 3.0, -8.0]))
    params = PhaseParams.from_config(CFG)
    a, b = phase_reference(m.state, 5.0, params), phase_reference(m.state, 7.0, params)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.BR_des, [40.0, 3.0, -8.0])
    np.testing.assert_allclose(b.BR_des, PRE)


def test_time_going_back_shifts_timers() -> None:
    m, t = _drive(Phase.CONTACT)  # entered at 3.0, confirm after 1.0 s
    out = m.step(_ok(1.0, [0.1, 0.0, 0.0]))  # the autopilot rebooted: time 3.0 -> 1.0
    assert out.phase is Phase.CONTACT and "time went back" in out.log[0]
    assert m.step(_ok(1.9, [0.1, 0.0, 0.0])).phase is Phase.CONTACT
    assert m.step(_ok(2.0, [0.1, 0.0, 0.0])).phase is Phase.HOLD


def test_bad_inputs_and_config() -> None:
    with pytest.raises(PhaseError, match="time_s must be a finite autopilot time; got nan"):
        _ok(math.nan)
    with pytest.raises(PhaseError, match=r"BR_p must have 3 components; got \[1.0, 2.0\]"):
        _ok(0.0, [1.0, 2.0])
    with pytest.raises(PhaseError, match="command must be a Command; got 'breakaway'"):
        _ok(0.0, command="breakaway")
    params = PhaseParams.from_config(
        parse_config("[guidance]\nwindow_m = [0.4, 0.5, 0.6]").guidance
    )
    np.testing.assert_allclose(params.window_m, [0.4, 0.5, 0.6])
    assert window_contains([0.4, -0.5, 0.6], params.window_m)
    assert not window_contains([0.41, 0.0, 0.0], params.window_m)
    assert not window_contains([math.nan, 0.0, 0.0], params.window_m)


def test_full_approach_on_design_model() -> None:
    """Phases + guidance + envelope on the double integrator, default config, 10 Hz: from
    2 m off pre-contact to 30 s of hold, without one envelope correction."""
    cfg = GuidanceSection()
    machine, guidance = PhaseMachine.from_config(cfg), DockingGuidance(cfg)
    envelope = SafetyEnvelope.from_config(cfg)
    v_t = np.array([200.0, 0.0, 0.0])
    B_t, R_u = guidance.window_center_t, guidance.receptacle_u
    p = B_t - PRE - R_u + [2.0, -1.0, 1.0]  # UAV CG relative to the tanker CG
    v = np.zeros(3)  # relative velocity
    h, phases, hold_start = 0.1, [], None
    for k in range(900):
        t = k * h
        ms = round(t * 1000)
        tanker = BodyState(v_t * t, v_t, [0.0, 0.0, 0.0])
        uav = BodyState(v_t * t + p, v_t + v, [0.0, 0.0, 0.0])
        BR, _, _ = guidance.relative(uav, tanker)
        out = machine.step(PhaseInputs(t, True, t, BR, sigma_m=0.05, nis=1.0))
        if out.reset_integral:
            guidance.reset()
        phases.append(machine.phase)
        if machine.phase is Phase.HOLD and hold_start is None:
            hold_start = t
        ref = machine.reference(t, hold_s=h)
        assert ref is not None
        g = guidance.step(GuidanceInput(ms, uav, tanker), ref, integrate=True)
        safe = envelope.apply(g.setpoint, tanker, ms)
        assert safe.setpoint is not None
        a = safe.setpoint.acceleration_e
        p, v = p + v * h + 0.5 * a * h * h, v + a * h
    assert hold_start is not None and 90.0 - hold_start >= 30.0
    assert Phase.BREAKAWAY not in phases
    assert [ph for i, ph in enumerate(phases) if i == 0 or phases[i - 1] is not ph] == [
        Phase.PRE_CONTACT, Phase.DOCKING, Phase.CONTACT, Phase.HOLD
    ]  # fmt: skip
    assert np.abs(BR).max() < 1e-3  # the receptacle at the window centre
    assert envelope.violations == 0 and envelope.holds == 0


def test_full_approach_in_sitl_light_turbulence() -> None:
    """The same chain against the in-process SITL: JSBSim ICE-101 under the guided
    autopilot, KC-135 under its own, seeded light turbulence, true states in, 10 Hz
    setpoints: pre-contact -> docking -> contact -> 30 s of hold, no envelope correction,
    no refused setpoint."""
    mach, alt = 0.65, 6000.0
    world = World(
        WorldConfig(
            mach=mach,
            altitude_m=alt,
            precontact_prf_m=(-50.0, 0.0, 10.0),
            turbulence="light",
            seed=0,
        )
    )
    probe_t, probe_u = Aircraft("KC135"), Aircraft("ICE101")
    world.tanker.autopilot = tanker_autopilot_for(
        probe_t, probe_t.trim(mach, alt, world.tanker.trim.heading_rad)
    )
    wu = world.uav.trim
    tr_u = probe_u.trim(
        mach, wu.altitude_m, wu.heading_rad, np.asarray(wu.state.position_ned_m)[:2]
    )

    def tanker_pose() -> TankerPose:
        st = world.tanker_state()
        return TankerPose(
            st.position_ned_m, st.velocity_ned_mps, st.psi_rad, st.theta_rad, st.phi_rad
        )

    ap = guided_autopilot_for(probe_u, tr_u, tanker_pose, None)
    world.uav.autopilot = ap
    cfg = GuidanceSection()
    machine, guidance = PhaseMachine.from_config(cfg), DockingGuidance(cfg)
    envelope = SafetyEnvelope.from_config(cfg)

    def body(st: AircraftState) -> BodyState:
        return BodyState(st.position_ned_m, st.velocity_ned_mps, [st.psi, st.theta, st.phi])

    hold_start, hold_BR = None, []
    for k in range(85 * 120):
        if k % 12 == 0:
            t = world.time_s
            ms = round(t * 1000)
            uav, tanker = body(world.uav_state()), body(world.tanker_state())
            BR, _, _ = guidance.relative(uav, tanker)
            out = machine.step(PhaseInputs(t, True, t, BR, sigma_m=0.05, nis=1.0))
            assert machine.phase is not Phase.BREAKAWAY, out.log
            if out.reset_integral:
                guidance.reset()
            if machine.phase is Phase.HOLD:
                hold_start = t if hold_start is None else hold_start
                hold_BR.append(BR)
            ref = machine.reference(t, hold_s=0.1)
            assert ref is not None
            g = guidance.step(GuidanceInput(ms, uav, tanker), ref)
            sp = envelope.apply(g.setpoint, tanker, ms).setpoint
            assert sp is not None
            ap.submit(Setpoint(t, sp.position_e, sp.velocity_e, sp.acceleration_e))
        world.step()
    assert hold_start is not None and world.time_s - hold_start >= 30.0
    rms = np.sqrt(np.mean(np.array(hold_BR) ** 2, axis=0))
    assert np.all(rms < 0.3)  # m per axis during hold (measured about 0.05, 0.07, 0.19)
    assert envelope.violations == 0 and envelope.holds == 0 and ap.refused == 0


def test_breakaway_path_suspended_while_the_estimate_is_lost_and_restarted_after() -> None:
    # a breakaway for link loss keeps its estimate and starts its path at once
    m, t = _drive(Phase.DOCKING)
    out = m.step(_ok(t + 0.1, [5.0, 0.0, -1.0], link_ok=False))
    assert out.phase is Phase.BREAKAWAY and out.causes == (Cause.LINK_LOSS,)
    assert m.reference(t + 0.1) is not None
    # then a telemetry gap: the estimate is 4 s old; the path stops (the autopilot holds
    # formation meanwhile) instead of running on without the UAV
    out = m.step(_ok(t + 4.3, None, link_ok=False, estimate_time_s=t + 0.1, sigma_m=1e9))
    assert out.phase is Phase.BREAKAWAY and "breakaway path suspended" in out.log[0]
    assert "4.20 s old" in out.log[0]
    assert m.reference(t + 4.3) is None
    # the first trusted estimate restarts it from where the UAV is then
    out = m.step(_ok(t + 4.5, [6.0, 0.2, -1.5]))
    assert "breakaway path starts at P_BR = [6.0, 0.2, -1.5]" in out.log[0]
    ref = m.reference(t + 4.5)
    assert ref is not None
    np.testing.assert_allclose(ref.BR_des, [6.0, 0.2, -1.5])
    np.testing.assert_allclose(ref.BR_dot_des, 0.0, atol=1e-12)
    # and runs its full breakaway_t_s (3 s) from there before the retry
    assert m.step(_ok(t + 7.4, [30.0, 0.0, -6.0])).phase is Phase.BREAKAWAY
    assert m.step(_ok(t + 7.5, [30.0, 0.0, -6.0])).phase is Phase.PRE_CONTACT
