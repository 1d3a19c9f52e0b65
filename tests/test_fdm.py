"""Tests of the JSBSim boundary (sitl.fdm): trim, SI/NED state, actuators, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.fdm import (
    DT_S,
    FT_M,
    Aircraft,
    FdmError,
    InvalidControlError,
    Origin,
    TrimError,
    UnknownControlError,
)
from sitl.turbulence import set_turbulence

MACH = 0.65
ALT_M = 6000.0
A_6000_MPS = 316.45  # m/s, speed of sound at 6000 m, US 1976 standard atmosphere


@pytest.fixture(scope="module")
def ice() -> Aircraft:
    ac = Aircraft("ICE101")
    ac.trim(MACH, ALT_M)
    return ac


@pytest.mark.parametrize("name", ["ICE101", "KC135"])
def test_trim_residual_below_1e3_g(name: str) -> None:
    tr = Aircraft(name).trim(MACH, ALT_M)
    assert tr.residual_g < 1e-3
    assert np.all(np.abs(tr.residual_rate_rps2) < 1e-3)  # rad/s^2
    assert tr.V_mps == pytest.approx(MACH * A_6000_MPS, abs=0.5)
    assert tr.altitude_m == pytest.approx(ALT_M, abs=0.01)
    assert abs(tr.phi_rad) < 1e-6 and abs(tr.beta_rad) < 1e-6
    # level flight: flight-path angle theta - alpha ~ 0
    assert tr.theta_rad - tr.alpha_rad == pytest.approx(0.0, abs=1e-4)
    assert 0.05 < tr.controls["throttle"] < 1.0


def test_ice101_trim_near_thesis_table13() -> None:
    tr = Aircraft("ICE101").trim(MACH, ALT_M)
    assert tr.alpha_rad == pytest.approx(0.077, abs=0.01)  # rad, Table 13
    assert tr.theta_rad == pytest.approx(0.077, abs=0.01)
    assert tr.V_mps == pytest.approx(205.0, abs=2.0)  # m/s


def test_trimmed_aircraft_stays_trimmed(ice: Aircraft) -> None:
    ice.trim(MACH, ALT_M)
    x0 = ice.state().thesis_vector()
    for _ in range(240):  # 2 s
        ice.step()
    x1 = ice.state().thesis_vector()
    assert x1[0] == pytest.approx(x0[0], abs=0.1)  # V, m/s
    assert np.all(np.abs(x1[1:9] - x0[1:9]) < 2e-3)  # angles (rad), rates (rad/s)
    assert x1[11] == pytest.approx(x0[11], abs=0.5)  # z, m
    assert x1[9] - x0[9] == pytest.approx(2.0 * x0[0], rel=1e-3)  # north run, m


def test_state_matches_raw_jsbsim_properties(ice: Aircraft) -> None:
    ice.trim(MACH, ALT_M, heading_rad=0.3)
    t0 = ice.time_s
    for _ in range(30):
        ice.step()
    st = ice.state()
    assert st.V_mps == pytest.approx(ice.get("velocities/vt-fps") * FT_M, rel=1e-12)
    assert st.alpha_rad == ice.get("aero/alpha-rad")
    assert st.psi_rad == pytest.approx(0.3, abs=1e-3)
    assert st.altitude_m == pytest.approx(ice.get("position/h-sl-ft") * FT_M, rel=1e-12)
    assert st.z_m == pytest.approx(-st.altitude_m, abs=1e-9)  # origin at sea level
    vned = [ice.get(f"velocities/v-{a}-fps") * FT_M for a in ("north", "east", "down")]
    np.testing.assert_allclose(st.velocity_ned_mps, vned, rtol=1e-12)
    # body velocity rotated to NED equals the NED velocity
    np.testing.assert_allclose(st.R_e_b() @ st.velocity_body_mps, st.velocity_ned_mps, atol=1e-6)
    assert st.t_s - t0 == pytest.approx(30 * DT_S, abs=1e-9)
    assert st.mass_kg == pytest.approx(17300.0, rel=1e-3)
    assert st.rho_kgm3 == pytest.approx(0.6601, rel=1e-3)  # kg/m^3 at 6000 m


def test_flight_state_equals_the_snapshot_bit_for_bit() -> None:
    """Aircraft.flight_state() gives AircraftState.flight_state()'s floats exactly (in
    turbulence, off the origin's latitude, heading wrapped)."""
    ac = Aircraft("ICE101", Origin(0.6, -1.2, 150.0), seed=3)
    ac.trim(MACH, ALT_M, heading_rad=3.1, position_ned=[120.0, -40.0])
    set_turbulence(ac, "moderate")
    for _ in range(3):
        for _ in range(40):
            ac.step()
        fast, full = ac.flight_state(), ac.state().flight_state()
        assert fast._fields == full._fields
        assert [v.hex() for v in fast] == [v.hex() for v in full]


def test_specific_force_balances_gravity_at_trim(ice: Aircraft) -> None:
    ice.trim(MACH, ALT_M)
    st = ice.state()
    g = ice.get("accelerations/gravity-ft_sec2") * FT_M
    g_body = st.R_e_b().T @ np.array([0.0, 0.0, g])
    # m/s^2; the rest is the earth's rotation (centrifugal 0.034 m/s^2 at the equator)
    np.testing.assert_allclose(st.specific_force_body_mps2, -g_body, atol=0.05)


def test_position_ned_round_trip_with_origin() -> None:
    origin = Origin(lat_rad=math.radians(35.0), lon_rad=math.radians(-117.9), alt_m=700.0)
    ac = Aircraft("ICE101", origin)
    tr = ac.trim(MACH, ALT_M, heading_rad=1.0, position_ned=(1234.5, -678.9))
    np.testing.assert_allclose(tr.state.position_ned_m, [1234.5, -678.9, 700.0 - ALT_M], atol=1e-3)
    ac.step()
    p0 = ac.state().position_ned_m.copy()
    n = 120
    v = []
    for _ in range(n):
        ac.step()
        v.append(ac.state().velocity_ned_mps.copy())
    p1 = ac.state().position_ned_m
    # the NED chart is consistent with JSBSim's NED velocity (trapezoid of the samples)
    np.testing.assert_allclose((p1 - p0) / (n * DT_S), np.mean(v, axis=0), atol=0.05)
    geo = origin.to_geodetic(p1)
    np.testing.assert_allclose(origin.to_ned(*geo), p1, atol=1e-6)


def test_actuator_rate_and_position_limits(ice: Aircraft) -> None:
    tr = ice.trim(MACH, ALT_M)
    start = ice.state().effectors["tee_r"]
    ice.set_controls({"tee_r": 1.0})  # step to +30 deg
    pos = [start]
    for _ in range(60):  # 0.5 s
        ice.step()
        pos.append(ice.state().effectors["tee_r"])
    rates = np.diff(pos) / DT_S
    assert rates.max() <= math.radians(100.0) * 1.001  # rad/s, XML rate limit
    assert rates.max() >= math.radians(100.0) * 0.95  # the limit is reached
    assert pos[-1] == pytest.approx(math.radians(30.0), abs=2e-3)
    ice.set_controls({"tee_r": 5.0, "amt_l": -3.0})  # beyond range: clipped by the FCS
    for _ in range(60):
        ice.step()
    st = ice.state()
    assert st.effectors["tee_r"] == pytest.approx(math.radians(30.0), abs=1e-6)  # XML: 6 dp
    assert st.effectors["amt_l"] == pytest.approx(0.0, abs=1e-12)  # one-sided: 0..60 deg
    assert st.commands["tee_r"] == 5.0
    ice.trim(MACH, ALT_M)
    assert ice.state().commands["tee_r"] == pytest.approx(tr.controls["tee_r"], abs=1e-9)


def test_first_order_lag_below_rate_limit(ice: Aircraft) -> None:
    ice.trim(MACH, ALT_M)
    p0 = ice.state().effectors["pf"]
    cmd = ice.state().commands["pf"] + 0.01  # 0.3 deg step: rate limit not reached
    ice.set_controls({"pf": cmd})
    for _ in range(6):  # 0.05 s = one time constant (1/20 s)
        ice.step()
    p = ice.state().effectors["pf"]
    frac = (p - p0) / (0.01 * math.radians(30.0))
    assert frac == pytest.approx(1.0 - math.exp(-1.0), abs=0.05)


def test_unknown_and_nan_controls_refused(ice: Aircraft) -> None:
    before = dict(ice.state().commands)
    with pytest.raises(UnknownControlError, match="elevator"):
        ice.set_controls({"tee_r": 0.1, "elevator": 0.2})
    with pytest.raises(InvalidControlError, match="nan"):
        ice.set_controls({"pf": float("nan")})
    with pytest.raises(InvalidControlError, match="inf"):
        ice.set_controls({"throttle": float("inf")})
    with pytest.raises(InvalidControlError, match="'abc'"):
        ice.set_controls({"throttle": "abc"})  # type: ignore[dict-item]
    assert dict(ice.state().commands) == before  # nothing was applied
    assert issubclass(UnknownControlError, ValueError)
    assert issubclass(InvalidControlError, ValueError)


@pytest.mark.parametrize(
    ("controls", "error", "match"),
    [
        ({"tee_r": 0.1, "elevator": 0.2}, UnknownControlError, "'elevator'"),
        ({"elevator": 0.2, "pf": float("nan")}, UnknownControlError, "'elevator'"),
        ({"pf": float("nan"), "elevator": 0.2}, InvalidControlError, "'pf'.*nan"),
        ({"tee_r": 0.1, "pf": float("inf"), "tee_l": -float("inf")}, InvalidControlError, "'pf'"),
        ({"throttle": 0.5, "tee_l": "abc", "pf": float("nan")}, InvalidControlError, "'abc'"),
        ({"throttle": None}, InvalidControlError, "None"),
    ],
)
def test_set_controls_fast_check_raises_the_per_name_error(
    ice: Aircraft, controls: dict[str, object], error: type, match: str
) -> None:
    """The one-pass check of set_controls refuses exactly what the check per name refuses,
    with the error naming the first bad entry, and sets nothing."""
    before = dict(ice.state().commands)
    with pytest.raises(error, match=match):
        ice.set_controls(controls)  # type: ignore[arg-type]
    assert dict(ice.state().commands) == before


def test_set_controls_accepts_what_the_per_name_check_accepts() -> None:
    """Values whose sum overflows (finite each) and numbers of other types (as float())
    pass, through the per-name check, and are set."""
    ac = Aircraft("ICE101")
    ac.trim(0.65, 6000.0)
    ac.set_controls({"tee_r": 1e308, "tee_l": 1e308, "pf": np.float32(0.25), "throttle": 1})
    cmd = ac.state().commands
    assert cmd["tee_r"] == 1e308 and cmd["tee_l"] == 1e308
    assert cmd["pf"] == 0.25 and type(cmd["pf"]) is float and cmd["throttle"] == 1.0
    assert ac.get("fcs/tee-r-cmd-norm") == 1e308 and ac.get("fcs/pf-cmd-norm") == 0.25


def test_control_writer_sets_as_set_controls_and_refuses_the_same() -> None:
    """write(values) by position has set_controls' effect (every engine of a multi-engine
    throttle included) and refuses bad values naming them, setting nothing."""
    a, b = Aircraft("KC135"), Aircraft("KC135")
    names = ("throttle", "elevator", "aileron", "rudder")
    values = [0.8, -0.1, 0.05, -0.02]
    a.control_writer(names)(values)
    b.set_controls(dict(zip(names, values, strict=True)))
    assert a.state().commands == b.state().commands
    throttles = [a.get(f"fcs/throttle-cmd-norm[{i}]") for i in range(4)]
    assert throttles == [0.8] * 4
    write = a.control_writer(names[:2])
    before = dict(a.state().commands)
    with pytest.raises(InvalidControlError, match="'elevator'.*nan"):
        write([0.5, float("nan")])
    with pytest.raises(InvalidControlError, match="2 values"):
        write([0.5])
    assert dict(a.state().commands) == before
    with pytest.raises(UnknownControlError, match="'pf'"):
        a.control_writer(("throttle", "pf"))


def test_bad_inputs_refused(ice: Aircraft) -> None:
    with pytest.raises(FdmError, match="B52"):
        Aircraft("B52")
    with pytest.raises(FdmError, match="2.5"):
        ice.trim(2.5, ALT_M)
    with pytest.raises(FdmError, match="nan"):
        ice.trim(MACH, float("nan"))
    with pytest.raises(FdmError, match="disagrees"):
        ice.trim(MACH, ALT_M, 0.0, (0.0, 0.0, -100.0))
    with pytest.raises(FdmError, match="wind_ned_mps"):
        ice.set_wind_ned([1.0, 2.0])
    with pytest.raises(FdmError, match="nan"):
        ice.set_wind_ned([1.0, float("nan"), 0.0])
    with pytest.raises(FdmError, match="dCX"):
        ice.set_wake({"dCX": 0.1})
    with pytest.raises(FdmError, match="12 finite"):
        ice.derivatives(np.zeros(11), {})
    with pytest.raises(FdmError, match="turbulence level 'severe'"):
        set_turbulence(ice, "severe")
    with pytest.raises(FdmError, match="latitude"):
        Origin(lat_rad=2.0)


def test_trim_failure_is_reported() -> None:
    ac = Aircraft("KC135")
    with pytest.raises(TrimError, match="Mach 0.1"):
        ac.trim(0.1, 0.0)  # far below the KC-135's minimum speed at this weight


def test_wind_and_wake_hooks_change_air_data(ice: Aircraft) -> None:
    ice.trim(MACH, ALT_M)
    ice.set_wind_ned([0.0, 0.0, 5.0])  # downdraft, m/s
    ice.step()
    st = ice.state()
    np.testing.assert_allclose(st.wind_ned_mps, [0.0, 0.0, 5.0], atol=1e-9)
    assert st.alpha_rad < ice.trim_result.alpha_rad - 0.02  # type: ignore[union-attr]
    ice.set_wind_ned([0.0, 0.0, 0.0])
    ice.trim(MACH, ALT_M)
    ice.set_wake({"dCl": 0.01})
    ice.step()
    assert ice.state().angular_accel_body_rps2[0] > 0.5  # rad/s^2, right wing down
    ice.set_wake({"dCl": 0.0})


def test_derivatives_and_linearization(ice: Aircraft) -> None:
    tr = ice.trim(MACH, ALT_M)
    x0 = tr.state.thesis_vector()
    f0 = ice.derivatives(x0, tr.controls)
    assert np.all(np.abs(f0[:9]) < 1e-3)
    np.testing.assert_allclose(f0[9:], [x0[0], 0.0, 0.0], atol=1e-3)  # flying north
    lin = ice.linearize()
    A, B = lin.A, lin.B
    assert A[7, 4] == pytest.approx(1.0, abs=1e-3)  # theta_dot / q
    assert A[8, 3] == pytest.approx(1.0, abs=1e-3)  # phi_dot / p
    assert A[0, 7] == pytest.approx(-ice.get("accelerations/gravity-ft_sec2") * FT_M, rel=1e-2)
    j = lin.control_names.index
    assert B[0, j("throttle")] > 1.0  # m/s^2 per unit throttle
    assert B[4, j("tee_r")] < 0 and B[4, j("pf")] < 0  # TE down: nose down
    assert B[3, j("ssd_r")] > 0 and B[5, j("amt_r")] > 0  # roll/yaw toward the side
    ev = np.linalg.eigvals(A[:9, :9])
    assert np.all(ev.real < 1e-6)  # the open-loop model is stable (see ICE101.xml header)
    # linearize() re-trims, so the aircraft continues from the trim
    np.testing.assert_allclose(ice.state().thesis_vector(), x0, atol=1e-6)


def test_derivatives_in_a_steady_wind(ice: Aircraft) -> None:
    """An updraft (air moving up) at the trim state: more lift, upward acceleration
    (alpha_dot < 0 in earth-relative terms) of about V * d(alpha_air) * CL_alpha-ish; the
    gust matrix of sitl.lqr is its derivative, and None / zero wind give still air."""
    from sitl.lqr import LqrError, linearize_gust

    tr = ice.trim(MACH, ALT_M)
    x0 = tr.state.thesis_vector()
    f0 = ice.derivatives(x0, tr.controls)
    np.testing.assert_allclose(ice.derivatives(x0, tr.controls, np.zeros(3)), f0, atol=1e-9)
    up = ice.derivatives(x0, tr.controls, [0.0, 0.0, -1.0])  # NED: wind-down -1 m/s
    assert up[1] < -1e-3  # rad/s: the aircraft accelerates upward, inertial alpha drops
    assert up[4] < 0.0  # stable pitching moment: nose down into the updraft
    np.testing.assert_allclose(up[9:], f0[9:], atol=1e-9)  # position rates unchanged
    B_w = linearize_gust(ice, tr, tr.controls)
    R = tr.state.R_e_b()
    np.testing.assert_allclose(B_w @ (R.T @ [0.0, 0.0, -1.0]), up - f0, rtol=0.05, atol=1e-6)
    with pytest.raises(FdmError, match="wind_ned_mps"):
        ice.derivatives(x0, tr.controls, [0.0, float("nan"), 0.0])
    with pytest.raises(LqrError, match="dw_mps.*-0.1"):
        linearize_gust(ice, tr, tr.controls, -0.1)
    # derivatives() leaves the aircraft re-initialized; continue from the trim
    ice.trim(MACH, ALT_M)
    np.testing.assert_allclose(ice.state().thesis_vector(), x0, atol=1e-6)


def test_turbulence_switches_on_and_off_and_follows_the_seed() -> None:
    def gusts(seed: int) -> np.ndarray:
        ac = Aircraft("ICE101", seed=seed)
        ac.trim(MACH, ALT_M)
        set_turbulence(ac, "light")
        out = []
        for _ in range(120):
            ac.step()
            out.append(ac.state().wind_ned_mps)
        set_turbulence(ac, "none")
        ac.step()
        ac.step()
        out.append(ac.state().wind_ned_mps)
        return np.array(out)

    a, b, c = gusts(5), gusts(5), gusts(6)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a[:-1] - c[:-1])) > 0.1  # m/s
    assert np.max(np.abs(a[:-1])) > 0.1
    assert np.max(np.abs(a[-1])) < 1e-9  # switched off


def test_derivatives_agree_with_a_simulated_step() -> None:
    ac = Aircraft("ICE101")
    tr = ac.trim(MACH, ALT_M)
    x = tr.state.thesis_vector() + np.array(
        [3.0, 0.02, 0.03, 0.05, -0.02, 0.03, 0.1, 0.05, 0.2, 0.0, 0.0, 0.0]
    )
    f = ac.derivatives(x, {**tr.controls, "tee_l": 0.3, "ssd_r": 0.2})
    x_sim0 = ac.state().thesis_vector()
    np.testing.assert_allclose(x_sim0[:9], x[:9], atol=1e-9)  # the state was set
    ac.step()  # JSBSim's first step after an initialization is an Euler step
    xdot_sim = (ac.state().thesis_vector() - x_sim0) / DT_S
    # relative agreement; the residue is second order in dt (V, alpha, beta, Euler angles
    # are nonlinear in JSBSim's integrated u, v, w and quaternion)
    assert np.all(np.abs(xdot_sim - f) / (np.abs(f) + 1e-3) < 5e-3)


@pytest.mark.parametrize("name", ["ICE101", "KC135"])
def test_specific_force_is_the_sum_of_the_non_gravitational_forces(name: str) -> None:
    # state() reads JSBSim's total force; it must equal aero + propulsion + gear +
    # external (N) over the mass, also away from trim (gusts, a control kick)
    ac = Aircraft(name, seed=3)
    ac.trim(MACH, ALT_M)
    set_turbulence(ac, "moderate")
    first = ac.control_names[1]
    ac.set_controls({first: ac.state().commands[first] + 0.2})
    for _ in range(60):
        ac.step()
    st = ac.state()
    lbf_n = 4.4482216152605
    parts = sum(
        np.array([ac.get(f"forces/fb{a}-{kind}-lbs") for a in "xyz"])
        for kind in ("aero", "prop", "gear", "external")
    )
    np.testing.assert_allclose(
        st.specific_force_body_mps2 * st.mass_kg, parts * lbf_n, rtol=1e-12, atol=1e-6
    )
    assert np.linalg.norm(st.specific_force_body_mps2 - [0.0, 0.0, -9.8]) > 0.05  # off trim
