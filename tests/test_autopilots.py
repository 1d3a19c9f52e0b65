"""Guided-mode and tanker autopilots on the real JSBSim models (sitl/autopilot_*.py).

Short closed-loop runs (a few simulated seconds) at the refueling trim, Mach 0.65 / 6000 m.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from sitl import guided_law
from sitl.autopilot_tanker import tanker_autopilot_for
from sitl.autopilot_uav import (
    ICE101_MIXER,
    GuidedConfig,
    UavGuidedAutopilot,
    guided_autopilot_for,
)
from sitl.fdm import Aircraft, TrimResult
from sitl.setpoints import (
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    TYPE_MASK_FORCE,
    TYPE_MASK_POS_VEL_ACC,
    RefusalReason,
    Setpoint,
    SetpointError,
    SetpointLimits,
    TankerPose,
    validate_setpoint,
)
from vision.reference_path import docking_path

MACH, ALT = 0.65, 6000.0
TANKER_OFFSET = np.array([40.0, 0.0, -12.0])  # tanker CG relative to the UAV trim CG, ERF


class Formation:
    """A trimmed ICE-101 and a kinematic tanker flying its trim velocity ahead of it."""

    def __init__(self, config: GuidedConfig | None = None) -> None:
        self.ac = Aircraft("ICE101")
        self.trim: TrimResult = self.ac.trim(MACH, ALT)
        st = self.trim.state
        self.p0 = st.position_ned_m.copy()
        self.v = np.asarray(st.velocity_ned_mps, dtype=np.float64).copy()
        self.t = 0.0
        self.t0 = st.t_s
        self.ap: UavGuidedAutopilot = guided_autopilot_for(self.ac, self.trim, self.tanker, config)

    def tanker(self) -> TankerPose:
        return TankerPose(self.p0 + TANKER_OFFSET + self.v * self.t, self.v, 0.0, 0.0, 0.0)

    def nominal(self, t: float) -> np.ndarray:
        """UAV CG position of undisturbed trim flight at time t."""
        return np.asarray(self.p0 + self.v * t, dtype=np.float64)

    def fly(self, duration_s: float, setpoint_at: object = None) -> np.ndarray:
        """Fly; setpoints at 10 Hz from ``setpoint_at(t)`` (None: no stream). Returns the
        CG position minus the nominal trim path at the end (ERF, m)."""
        st = self.ac.state()
        for k in range(int(round(duration_s * 120))):
            self.t = st.t_s - self.t0
            if setpoint_at is not None and k % 12 == 0:
                self.ap.submit(setpoint_at(self.t))  # type: ignore[operator]
            self.ac.set_controls(self.ap.update(self.t, st))
            self.ac.step()
            st = self.ac.state()
        self.t = st.t_s - self.t0
        return np.asarray(st.position_ned_m - self.nominal(self.t), dtype=np.float64)


@pytest.fixture()
def formation() -> Formation:
    return Formation(GuidedConfig(timeout_s=0.5))


# -- setpoint type and validation (no simulation) -----------------------------------------


def _tanker_at_origin() -> TankerPose:
    return TankerPose(np.zeros(3), np.array([200.0, 0.0, 0.0]), 0.0, 0.0, 0.0)


def test_type_mask_bits() -> None:
    sp = Setpoint(0.0, np.zeros(3), type_mask=TYPE_MASK_POS_VEL_ACC)
    assert TYPE_MASK_POS_VEL_ACC == 3072
    assert sp.uses_position.all() and sp.uses_velocity.all() and sp.uses_acceleration.all()
    sp2 = Setpoint(0.0, np.zeros(3), type_mask=0b110 | IGNORE_VELOCITY)  # only x position
    np.testing.assert_array_equal(sp2.uses_position, [True, False, False])
    assert not sp2.uses_velocity.any()
    assert sp2.uses_acceleration.all()


def test_setpoint_construction_errors() -> None:
    with pytest.raises(SetpointError, match="position_e"):
        Setpoint(0.0, [1.0, 2.0])
    with pytest.raises(SetpointError, match="type_mask"):
        Setpoint(0.0, np.zeros(3), type_mask=True)
    with pytest.raises(SetpointError, match="max_range_m"):
        SetpointLimits(max_range_m=-1.0)
    with pytest.raises(SetpointError, match="keep-out"):
        SetpointLimits(keep_out_min_t=np.ones(3), keep_out_max_t=np.zeros(3))


@pytest.mark.parametrize(
    ("sp", "reason"),
    [
        (Setpoint(0.0, [np.nan, 0.0, 20.0]), RefusalReason.NON_FINITE),
        (Setpoint(0.0, [-50.0, 0.0, 20.0], [np.inf, 0, 0]), RefusalReason.NON_FINITE),
        (Setpoint(0.0, [-500.0, 0.0, 20.0], [200.0, 0, 0]), RefusalReason.POSITION_OUT_OF_RANGE),
        (Setpoint(0.0, [-50.0, 0.0, 20.0], [230.0, 0, 0]), RefusalReason.VELOCITY_OUT_OF_RANGE),
        (
            Setpoint(0.0, [-50.0, 0.0, 20.0], [200.0, 0, 0], [0.0, 0.0, 9.0]),
            RefusalReason.ACCELERATION_OUT_OF_RANGE,
        ),
        (Setpoint(0.0, [-5.0, 3.0, 0.5], [200.0, 0, 0]), RefusalReason.INSIDE_TANKER),
        (Setpoint(0.0, np.zeros(3), type_mask=0xFFF), RefusalReason.BAD_TYPE_MASK),
        (Setpoint(0.0, np.zeros(3), type_mask=TYPE_MASK_FORCE), RefusalReason.BAD_TYPE_MASK),
        (Setpoint(0.0, np.zeros(3), type_mask=1 << 12), RefusalReason.BAD_TYPE_MASK),
    ],
)
def test_validate_refuses(sp: Setpoint, reason: RefusalReason) -> None:
    ref = validate_setpoint(sp, _tanker_at_origin(), SetpointLimits())
    assert ref is not None and ref.reason is reason


def test_validate_accepts_refueling_window_and_ignores_masked_nan() -> None:
    tk = _tanker_at_origin()
    lim = SetpointLimits()
    # the KC-135 refueling window (27.2 m behind, 7.9 m below the tanker CG) is outside
    assert validate_setpoint(Setpoint(0.0, [-27.2, 0.0, 7.9], [200.0, 0, 0]), tk, lim) is None
    # a NaN in an ignored field is not looked at
    sp = Setpoint(0.0, [-50.0, 0.0, 10.0], [np.nan] * 3, type_mask=3072 | IGNORE_VELOCITY)
    assert validate_setpoint(sp, tk, lim) is None


_VALIDATION_CASES = [
    Setpoint(0.0, [-27.2, 0.0, 7.9], [200.0, 0, 0]),
    Setpoint(0.0, [-50.0, 0.0, 10.0], [205.0, 1.0, -0.5], [0.3, -0.2, 0.1]),
    Setpoint(0.0, [np.nan, 0.0, 20.0]),
    Setpoint(0.0, [-50.0, 0.0, 20.0], [np.inf, 0, 0]),
    Setpoint(0.0, [-50.0, 0.0, 20.0], [200.0, 0, 0], [0.0, -np.inf, 0.0]),
    Setpoint(0.0, [-500.0, 0.0, 20.0], [200.0, 0, 0]),
    Setpoint(0.0, [-50.0, 0.0, 20.0], [230.0, 0, 0]),
    Setpoint(0.0, [-50.0, 0.0, 20.0], [200.0, 0, 0], [0.0, 0.0, 9.0]),
    Setpoint(0.0, [-5.0, 3.0, 0.5], [200.0, 0, 0]),
]


@pytest.mark.parametrize("sp", _VALIDATION_CASES)
@pytest.mark.parametrize("mask", [TYPE_MASK_POS_VEL_ACC, 3072 | IGNORE_VELOCITY, 3072 | 0b101])
def test_validate_all_used_shortcut_agrees_with_compress(
    sp: Setpoint, mask: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """validate_setpoint takes a fully used 3-vector as it is (the companion's stream); with
    that shortcut disabled (every vector through itertools.compress) the verdict and the
    message are the same."""
    import sitl.setpoints as setpoints

    sp = dataclasses.replace(sp, type_mask=mask)
    tk, lim = _tanker_at_origin(), SetpointLimits()
    fast = validate_setpoint(sp, tk, lim)
    monkeypatch.setattr(setpoints, "_ALL_USED", (True, True, True))  # an equal, other tuple
    assert validate_setpoint(sp, tk, lim) == fast


def test_setpoint_type_mask_is_a_plain_int() -> None:
    assert type(Setpoint(0.0, np.zeros(3), type_mask=np.int64(3072)).type_mask) is int
    assert Setpoint(0.0, (1.0, 2.0, 3.0)).position_e.tolist() == [1.0, 2.0, 3.0]
    assert Setpoint(0.0, [[1.0, 2.0, 3.0]]).position_e.shape == (3,)
    with pytest.raises(SetpointError, match="type_mask"):
        Setpoint(0.0, np.zeros(3), type_mask=3072.0)  # type: ignore[arg-type]


def test_keep_out_box_follows_tanker_attitude() -> None:
    # 21.5 m west of the tanker CG: along the fuselage (inside) for heading 90 deg,
    # beyond the wing tip (outside) for heading 0
    sp = Setpoint(0.0, [0.0, -21.5, 0.0], [0.0, 200.0, 0.0])
    tk90 = TankerPose(np.zeros(3), np.array([0.0, 200.0, 0.0]), np.pi / 2, 0.0, 0.0)
    ref = validate_setpoint(sp, tk90, SetpointLimits())
    assert ref is not None and ref.reason is RefusalReason.INSIDE_TANKER
    tk0 = TankerPose(np.zeros(3), np.array([0.0, 200.0, 0.0]), 0.0, 0.0, 0.0)
    assert validate_setpoint(sp, tk0, SetpointLimits()) is None


def test_mixer_one_sided_pairs() -> None:
    trim = {
        n: 0.0 for n in ("throttle", "tee_r", "tee_l", "pf", "amt_r", "amt_l", "ssd_r", "ssd_l")
    }
    trim["throttle"] = 0.6
    out = ICE101_MIXER.controls([0.1, 0.2, 0.05, -0.1, 0.3, -0.4], trim)
    assert out["throttle"] == pytest.approx(0.7)
    assert out["tee_r"] == pytest.approx(0.25) and out["tee_l"] == pytest.approx(0.15)
    assert out["pf"] == pytest.approx(-0.1)
    assert out["amt_r"] == pytest.approx(0.3) and out["amt_l"] == 0.0
    assert out["ssd_l"] == pytest.approx(0.4) and out["ssd_r"] == 0.0


# -- guided mode on the real ICE-101 ------------------------------------------------------


def test_design_is_stable(formation: Formation) -> None:
    d = formation.ap.design
    m = len(d.model.input_names)
    # eq 28 state + integrals + commanded deflections + actuator outputs
    assert d.K.shape == (m, 15 + 2 * m)
    assert np.all(d.poles.real < -0.05)
    # feed-forward: the velocity map reproduces the commanded velocity offset through the
    # position rows of the model, with the dynamics rows at equilibrium
    M = np.hstack([d.model.A[:, :9], d.model.B])
    rhs = M @ d.F_v
    np.testing.assert_allclose(rhs[9:], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(rhs[:9], 0.0, atol=1e-9)


def test_refusals_logged_and_counted(
    formation: Formation, caplog: pytest.LogCaptureFixture
) -> None:
    ap = formation.ap
    tk = formation.tanker()
    caplog.set_level(logging.WARNING, logger="sitl.autopilot_uav")
    good = Setpoint(0.0, formation.nominal(0.0), formation.v)
    assert ap.submit(good)
    bad = [
        Setpoint(0.0, [np.nan, 0.0, 0.0], formation.v),
        Setpoint(0.0, tk.position_e + [0.0, 500.0, 0.0], formation.v),
        Setpoint(0.0, tk.position_e + [-5.0, 2.0, 0.0], formation.v),
    ]
    for sp in bad:
        assert not ap.submit(sp)
    assert ap.refused == 3 and ap.accepted == 1
    assert ap.refusals[RefusalReason.NON_FINITE] == 1
    assert ap.refusals[RefusalReason.POSITION_OUT_OF_RANGE] == 1
    assert ap.refusals[RefusalReason.INSIDE_TANKER] == 1
    msgs = [r.getMessage() for r in caplog.records if "refused setpoint" in r.getMessage()]
    assert len(msgs) == 3
    assert "nan" in msgs[0] and "keeping the previous target" in msgs[0]
    assert "500.0" in msgs[1] or "limit" in msgs[1]
    assert "keep-out" in msgs[2]
    # the previous (good) target is still the one tracked
    target = ap.target_at(0.0)
    assert target is not None
    np.testing.assert_allclose(target[0], good.position_e)


def test_type_mask_subsets_targets() -> None:
    formation = Formation(GuidedConfig(smoothing_s=0.0))  # setpoints applied at once
    ap = formation.ap
    tk = formation.tanker()
    p = formation.nominal(0.0) + [0.0, 1.0, 0.0]
    # position only: velocity defaults to the tanker's, the target moves with it
    assert ap.submit(Setpoint(0.0, p, [0.0, 0.0, 0.0], type_mask=3072 | IGNORE_VELOCITY | 0x1C0))
    target = ap.target_at(2.0)
    assert target is not None
    np.testing.assert_allclose(target[0], p + tk.velocity_e * 2.0)
    np.testing.assert_allclose(target[1], tk.velocity_e)
    # velocity only on top: position axes continue the previous extrapolation, no jump
    v_new = tk.velocity_e + [0.0, 0.5, 0.0]
    assert ap.submit(Setpoint(1.0, [np.nan] * 3, v_new, type_mask=3072 | IGNORE_POSITION))
    target = ap.target_at(3.0)
    assert target is not None
    np.testing.assert_allclose(target[0], p + tk.velocity_e * 1.0 + v_new * 2.0)
    # acceleration used
    a = np.array([0.0, 0.0, 0.2])
    assert ap.submit(Setpoint(1.0, p, tk.velocity_e, a))
    target = ap.target_at(2.0)
    assert target is not None
    np.testing.assert_allclose(target[0], p + tk.velocity_e + 0.5 * a)
    np.testing.assert_allclose(target[2], a)


def test_setpoint_jump_fades_in() -> None:
    f = Formation(GuidedConfig(smoothing_s=0.5))
    v = f.v
    p = f.nominal(0.0)
    assert f.ap.submit(Setpoint(0.0, p, v))
    jump = np.array([0.0, 1.0, 0.0])
    assert f.ap.submit(Setpoint(1.0, p + v + jump, v))
    for t, frac in ((1.0, 0.0), (1.5, 1.0 - np.exp(-1.0)), (4.0, 1.0 - np.exp(-6.0))):
        target = f.ap.target_at(t)
        assert target is not None
        np.testing.assert_allclose(target[0] - (p + v * t), frac * jump, atol=1e-9)
        np.testing.assert_allclose(target[1], v)


def test_small_setpoint_jump_applied_at_once() -> None:
    # jumps below smoothing_min_m are the update of a moving target: no fade
    f = Formation(GuidedConfig(smoothing_s=0.5, smoothing_min_m=0.1))
    v = f.v
    p = f.nominal(0.0)
    assert f.ap.submit(Setpoint(0.0, p, v))
    for jump_m, frac in (
        (0.05, 1.0),
        (0.15, 1.0 - np.exp(-0.25 / 0.25)),
        (0.3, 1.0 - np.exp(-0.5)),
    ):
        jump = np.array([0.0, 0.0, jump_m])
        t0 = 1.0 + jump_m
        base = p + v * t0
        assert f.ap.submit(Setpoint(t0, base + jump, v))
        target = f.ap.target_at(t0 + 0.25)
        assert target is not None
        np.testing.assert_allclose(target[0] - (base + v * 0.25), frac * jump, atol=1e-9)
        assert f.ap.submit(Setpoint(t0 + 0.001, base + v * 0.001, v))  # back on the line


def test_closed_loop_vertical_step() -> None:
    f = Formation()
    d = np.array([0.0, 0.0, 1.0])
    err = f.fly(4.0, lambda t: Setpoint(t, f.nominal(t) + d, f.v))
    # the 1 m down step settles in about 1.6 s (benchmark); after 4 s it is within 3 cm
    assert abs(err[2] - 1.0) < 0.03
    assert np.all(np.abs(err[:2]) < 0.1)


def test_closed_loop_lateral_step() -> None:
    f = Formation()
    d = np.array([0.0, 1.0, 0.0])
    err = f.fly(5.0, lambda t: Setpoint(t, f.nominal(t) + d, f.v))
    assert abs(err[1] - 1.0) < 0.05
    assert abs(err[2]) < 0.1


def test_setpoint_timeout_holds_formation(
    formation: Formation, caplog: pytest.LogCaptureFixture
) -> None:
    f = formation
    caplog.set_level(logging.WARNING, logger="sitl.autopilot_uav")
    offset = np.array([0.0, 0.5, 0.0])
    f.fly(1.0, lambda t: Setpoint(t, f.nominal(t) + offset, f.v))
    assert not f.ap.timed_out
    rel_last = f.nominal(f.t) + offset - f.tanker().position_e
    f.fly(0.4)  # silent, below the 0.5 s timeout (last setpoint was at t = 0.9 s)
    assert not f.ap.timed_out
    err = f.fly(3.0)  # silent well past the timeout
    assert f.ap.timed_out
    assert any("holding formation" in r.getMessage() for r in caplog.records)
    st = f.ac.state()
    rel = st.position_ned_m - f.tanker().position_e
    # keeps the tanker's velocity at the last accepted relative position, wings level
    np.testing.assert_allclose(rel, rel_last, atol=0.25)
    assert abs(st.phi_rad) < 0.02
    assert abs(err[1] - 0.5) < 0.25
    # a new setpoint ends the hold
    assert f.ap.submit(Setpoint(f.t, f.nominal(f.t) + offset, f.v))
    f.fly(0.1, lambda t: Setpoint(t, f.nominal(t) + offset, f.v))
    assert not f.ap.timed_out


def test_guided_config_checks() -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        GuidedConfig(timeout_s=0.0)
    with pytest.raises(ValueError, match="max_error_m"):
        GuidedConfig(max_error_m=float("nan"))
    with pytest.raises(ValueError, match="update_every"):
        GuidedConfig(update_every=0)
    with pytest.raises(ValueError, match="smoothing_s"):
        GuidedConfig(smoothing_s=-1.0)
    with pytest.raises(ValueError, match="smoothing_min_m.*-0.5"):
        GuidedConfig(smoothing_min_m=-0.5)
    with pytest.raises(ValueError, match="gust_feedforward.*nan"):
        GuidedConfig(gust_feedforward=float("nan"))
    with pytest.raises(ValueError, match="gust_filter_s.*-0.1"):
        GuidedConfig(gust_filter_s=-0.1)
    with pytest.raises(ValueError, match="gust_max_mps.*0.0"):
        GuidedConfig(gust_max_mps=0.0)
    with pytest.raises(ValueError, match="max_velocity_error_mps.*-1.0"):
        GuidedConfig(max_velocity_error_mps=-1.0)
    with pytest.raises(ValueError, match="max_accel_mps2.*inf"):
        GuidedConfig(max_accel_mps2=float("inf"))


def test_folded_gain_equals_the_explicit_law(formation: Formation) -> None:
    """The per-update product K_y y + w0 is eq 35 with the feed-forward offsets subtracted:
    K [x - x0 - dx_ff, e_P, int e_P, delta_c - u_ref, delta_a - u_ref], u_ref = u0 + u_ff."""
    ap = formation.ap
    d = ap.design
    m = len(d.model.input_names)
    rng = np.random.default_rng(3)
    dx = rng.normal(0.0, 0.01, 9)
    e, integ = rng.normal(0.0, 0.1, 3), rng.normal(0.0, 0.5, 3)
    c, act = rng.normal(0.0, 0.05, m), rng.normal(0.0, 0.05, m)
    v = d.model.v_trim_p + rng.normal(0.0, 1.0, 3)  # heading 0: ERF = PRF
    a, g = rng.normal(0.0, 0.5, 3), rng.normal(0.0, 1.0, 3)
    ff = d.F_v @ (v - d.model.v_trim_p) + d.F_a @ a + d.F_g @ g
    u_ref = d.model.u0 + ff[9:]
    z = np.concatenate([dx - ff[:9], e, integ, c - u_ref, act - u_ref])
    y = np.concatenate([dx, e, integ, c, act, v, a, g])
    np.testing.assert_allclose(ap._K_y @ y + ap._w0, d.K @ z, rtol=1e-9, atol=1e-9)


def test_update_mixes_as_the_mixer(formation: Formation) -> None:
    """The per-update mixing (two terms per control, more through the general path) gives
    Mixer.controls of the virtual inputs, for the ICE-101 mixer and one with a control
    driven by three terms."""
    f = formation
    three = dataclasses.replace(
        ICE101_MIXER,
        linear={**ICE101_MIXER.linear, "pitch_flap": (("pf", 1.0), ("tee_r", 0.5))},
    )
    for mixer in (ICE101_MIXER, three):
        ap = UavGuidedAutopilot(
            dataclasses.replace(f.ap.design, mixer=mixer), f.ap.config, f.tanker
        )
        ap.submit(Setpoint(0.0, f.nominal(0.0) + np.array([0.3, -0.2, 0.4]), f.v))
        st = f.ac.state()
        for k in range(3):  # the law runs at 0 and 2/120 s: the deflections move off trim
            out = ap.update(k / 120.0, st)
        expected = mixer.controls(ap.last_input, f.ap.design.model.trim_controls)
        assert np.any(ap.last_input != 0.0)
        assert out.keys() == expected.keys()
        for name, value in expected.items():
            assert out[name] == pytest.approx(value, abs=1e-15), name


def test_autopilot_update_runs_the_compiled_law_on_its_buffers(formation: Formation) -> None:
    """An autopilot's update gives what the interpreted law gives on the same buffers."""
    f = formation
    ap = f.ap
    ap.submit(Setpoint(0.0, f.nominal(0.0) + np.array([0.3, -0.2, 0.4]), f.v))
    st = f.ac.state()
    ap.update(0.0, st)
    ap.update(1 / 120.0, st)  # held: the law runs at every second call
    s_before = ap._s.copy()
    out = ap.update(2 / 120.0, st)
    s2, out2 = s_before.copy(), np.zeros_like(ap._out)
    guided_law.guided_update.py_func(ap._x, ap._c, s2, ap._lim, ap._K_y, ap._mix, out2)
    assert list(out) == list(ap.control_names)
    np.testing.assert_allclose(list(out.values()), out2[: len(out)], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ap._s, s2, rtol=1e-12, atol=1e-12)
    assert np.any(ap.last_input != 0.0)


def test_gust_feedforward_keeps_air_relative_angles_at_trim(formation: Formation) -> None:
    """F_g: a steady body-axis wind w maps to the equilibrium that keeps the air-relative
    alpha / beta at trim (updraft: nose down by w/V; side wind: crab by v/V), and a
    config without gust feed-forward has F_g = 0."""
    d = formation.ap.design
    V = float(d.model.x0[0])
    dz = d.F_g[:, 2]  # per m/s of wind along body z (a downdraft)
    assert dz[1] == pytest.approx(1.0 / V, rel=0.05)  # inertial alpha up: air alpha kept
    assert dz[7] == pytest.approx(1.0 / V, rel=0.05)  # theta with it: level flight
    dy = d.F_g[:, 1]  # per m/s of wind from the left (air moving right)
    assert dy[2] == pytest.approx(1.0 / V, rel=0.05)  # inertial beta = wind / V
    assert dy[6] == pytest.approx(-1.0 / V, rel=0.05)  # crab: course unchanged
    off = Formation(GuidedConfig(gust_feedforward=0.0))
    assert not np.any(off.ap.design.F_g)


# -- tanker ---------------------------------------------------------------------------------


def test_tanker_holds_after_upset() -> None:
    ac = Aircraft("KC135")
    tr = ac.trim(MACH, ALT)
    ap = tanker_autopilot_for(ac, tr)
    assert np.all(ap.poles.real < 0.0)
    st = ac.state()
    z0 = st.position_ned_m[2]
    # an upset: elevator and aileron kick for 0.5 s
    ac.set_controls({"elevator": tr.controls["elevator"] + 0.1, "aileron": 0.3})
    for _ in range(60):
        ac.step()
    st = ac.state()
    upset_dtheta = abs(st.theta_rad - tr.theta_rad)
    upset_phi = abs(st.phi_rad)
    t0 = st.t_s
    for _ in range(120 * 20):
        ac.set_controls(ap.update(st.t_s - t0, st))
        ac.step()
        st = ac.state()
    assert upset_phi > 0.01 and upset_dtheta > 1e-3  # the kick did something
    assert abs(st.phi_rad) < 1e-3
    assert abs(st.position_ned_m[2] - z0) < 0.05  # altitude back within 5 cm
    assert abs(st.V_mps - tr.V_mps) < 0.05
    assert abs((st.psi_rad - tr.heading_rad + np.pi) % (2 * np.pi) - np.pi) < 1e-3


def test_tanker_saturation_flag_is_any_limited_command() -> None:
    """The tanker law's saturation flag (set in its one loop over the controls) is true
    exactly when a range or rate limit changed one of u = u0 - K x."""
    ac = Aircraft("KC135")
    tr = ac.trim(MACH, ALT)
    ap = tanker_autopilot_for(ac, tr)
    ac.set_controls({"elevator": tr.controls["elevator"] + 0.1, "aileron": 0.3})
    for _ in range(60):
        ac.step()
    st, t0, seen = ac.state(), ac.state().t_s, set()
    for k in range(1200):
        ac.set_controls(ap.update(st.t_s - t0, st))
        if k % ap.config.update_every == 0:  # the law ran: x and the commands are fresh
            u = ap.u0 - ap.K @ ap.operand
            # (to rounding: the compiled sum may be ordered differently from numpy's)
            assert ap.saturated == bool(np.any(np.abs(ap.last_commands - u) > 1e-12))
            seen.add(ap.saturated)
        ac.step()
        st = ac.state()
    assert seen == {True, False}


def test_linearize_aircraft_matches_fdm_linearization() -> None:
    # sitl.lqr.linearize_aircraft (through a mixer) against Aircraft.linearize (direct)
    from sitl.lqr import linearize_aircraft

    ac = Aircraft("KC135")
    tr = ac.trim(MACH, ALT)
    names = ("throttle", "elevator", "aileron", "rudder")
    u0 = np.array([tr.controls[n] for n in names])
    A, B = linearize_aircraft(
        ac, tr, lambda v: dict(zip(names, v.tolist(), strict=True)), u0, np.full(4, 1e-3)
    )
    ref = ac.linearize(tr)
    cols = [ref.control_names.index(n) for n in names]
    scale_a = np.max(np.abs(ref.A))
    np.testing.assert_allclose(A, ref.A, atol=1e-6 * scale_a)
    np.testing.assert_allclose(B, ref.B[:, cols], atol=1e-6 * np.max(np.abs(ref.B)))
    # the short-period and phugoid are there: the longitudinal block has complex pairs
    ev = np.linalg.eigvals(A[np.ix_([0, 1, 4, 7], [0, 1, 4, 7])])
    assert np.sum(np.abs(ev.imag) > 1e-3) == 4
    # the aircraft is left trimmed and ready to step
    st = ac.state()
    assert abs(st.V_mps - tr.V_mps) < 1e-6


def _fly_recording(f: Formation, duration_s: float, setpoint_at: object) -> dict[str, float]:
    """Fly like :meth:`Formation.fly`, setpoints from ``setpoint_at(t)`` (None: silence);
    returns the peak pitch rate, roll and pitch deviation from trim (rad/s, rad) and the
    final CG error to the autopilot's target (m). Stops early on a departure."""
    st = f.ac.state()
    peak = {"q": 0.0, "phi": 0.0, "dtheta": 0.0}
    for k in range(int(round(duration_s * 120))):
        f.t = st.t_s - f.t0
        if k % 12 == 0:
            sp = setpoint_at(f.t)  # type: ignore[operator]
            if sp is not None:
                f.ap.submit(sp)
        f.ac.set_controls(f.ap.update(f.t, st))
        f.ac.step()
        st = f.ac.state()
        peak["q"] = max(peak["q"], abs(st.q_rps))
        peak["phi"] = max(peak["phi"], abs(st.phi_rad))
        peak["dtheta"] = max(peak["dtheta"], abs(st.theta_rad - f.trim.theta_rad))
        if peak["phi"] > 1.0:
            break
    f.t = st.t_s - f.t0
    target = f.ap.target_at(f.t)
    assert target is not None
    peak["error"] = float(np.linalg.norm(st.position_ned_m - target[0]))
    return peak


def _descending(f: Formation, vz: float, t0: float = 1.0) -> object:
    """A consistent stream: on the trim path, then descending at ``vz`` m/s from ``t0``."""

    def sp(t: float) -> Setpoint:
        s = max(t - t0, 0.0)
        dv = np.array([0.0, 0.0, vz if t >= t0 else 0.0])
        return Setpoint(t, f.nominal(t) + np.array([0.0, 0.0, vz * s]), f.v + dv)

    return sp


def test_velocity_leash_keeps_a_vertical_velocity_step_well_damped() -> None:
    # without the leash a 1.5 m/s step of the stream's vertical velocity rate-saturates
    # the pitch effectors into a divergent pitch oscillation (calm air)
    f = Formation(GuidedConfig(max_velocity_error_mps=0.0))
    unleashed = _fly_recording(f, 3.0, _descending(f, 1.5))
    assert unleashed["q"] > 1.0, unleashed
    for vz in (3.0, -3.0):
        f = Formation()  # default leash, 1 m/s
        out = _fly_recording(f, 6.0, _descending(f, vz))
        assert out["q"] < 0.6 and out["phi"] < 0.05 and out["dtheta"] < 0.15, (vz, out)
        # and it follows: on the 3 m/s descent (climb) within 0.3 m of the target at 6 s
        assert out["error"] < 0.3, (vz, out)


def test_formation_hold_starts_where_the_target_had_got_to() -> None:
    # the last setpoint moves 0.8 m/s faster than the tanker and accelerates 0.6 m/s^2:
    # extrapolated for the 0.5 s timeout it is 0.475 m ahead of its own relative position
    f = Formation(GuidedConfig(timeout_s=0.5))
    f.fly(0.5, lambda t: Setpoint(t, f.nominal(t), f.v))
    t_sp = f.t
    f.ap.submit(Setpoint(t_sp, f.nominal(t_sp), f.v + [0.8, 0.0, 0.0], np.array([0.6, 0, 0])))
    before: np.ndarray | None = None
    while not f.ap.timed_out:
        target = f.ap.target_at(f.t)
        assert target is not None
        before = target[0] - f.tanker().position_e
        f.fly(1.0 / 120.0)
    after = f.ap.target_at(f.t)
    assert after is not None and before is not None
    # no jump: the hold keeps the relative position the target had reached (one 120 Hz
    # step of 0.8-1.1 m/s relative motion apart), not the setpoint's 0.475 m behind it
    rel = after[0] - f.tanker().position_e
    assert np.linalg.norm(rel - before) < 0.02, (rel, before)
    rel_sp = f.nominal(t_sp) - (f.p0 + TANKER_OFFSET + f.v * t_sp)
    assert rel[0] - rel_sp[0] > 0.4
    np.testing.assert_allclose(after[1], f.v)  # then the tanker's velocity


def test_setpoint_jump_then_breakaway_path_does_not_depart_and_settles() -> None:
    """The whole-loop link-loss case, calm air: formation hold, then one setpoint 3.9 m off
    (velocity 2.3 m/s, acceleration 1.8 m/s^2 off), then a breakaway path from the UAV
    receding 2.2 m/s aft along an eq 40 profile."""
    f = Formation(GuidedConfig(timeout_s=0.5))
    f.fly(1.0)  # no setpoints: formation hold
    jump, dv = np.array([0.66, -0.63, -3.86]), np.array([2.25, 0.01, -1.33])
    acc = np.array([-1.83, -0.14, 0.46])
    start: dict[str, float | np.ndarray] = {}
    BREAK = np.array([17.0, 0.0, 0.0])

    def sp(t: float) -> Setpoint:
        st = f.ac.state()
        if not start:
            start.update(t=t, rel=st.position_ned_m - f.tanker().position_e)
            return Setpoint(t, st.position_ned_m + jump, st.velocity_ned_mps + dv, acc)
        # eq 40 from BR0 to 0 in 8 s, shifted: the offset runs from 0 to -BR0 (17 m aft)
        br, br_d, br_dd = docking_path(min(t - float(start["t"]), 8.0), BREAK, 8.0)
        tk = f.tanker()
        p = tk.position_e + start["rel"] + br[0] - BREAK
        return Setpoint(t, p, tk.velocity_e + br_d[0], br_dd[0])

    out = _fly_recording(f, 10.0, sp)
    # (0.45 rad/s; 0.51 before the hold and leash fixes, which survived this one in calm air)
    assert out["q"] < 0.5 and out["phi"] < 0.05 and out["dtheta"] < 0.1, out
    assert out["error"] < 0.1, out  # settled on the path's end
