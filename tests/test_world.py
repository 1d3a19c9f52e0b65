"""Tests of the deterministic world loop (sitl.world) and the Dryden turbulence switch."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from sitl.fdm import DT_S, FdmError
from sitl.held_law import HeldLaw
from sitl.state import AircraftState, FlightState
from sitl.world import World, WorldConfig, seed_for


def _trajectory(world: World, seconds: float) -> np.ndarray:
    rows = []
    for _ in range(int(round(seconds / DT_S))):
        world.step()
        rows.append(
            np.concatenate(
                [world.tanker_state().thesis_vector(), world.uav_state().thesis_vector()]
            )
        )
    return np.array(rows)


def test_initial_geometry_is_the_thesis_precontact_position() -> None:
    w = World(WorldConfig(heading_rad=0.5))
    t, u = w.tanker_state(), w.uav_state()
    R = np.array([[np.cos(0.5), -np.sin(0.5), 0.0], [np.sin(0.5), np.cos(0.5), 0.0], [0, 0, 1]])
    np.testing.assert_allclose(
        R.T @ (u.position_ned_m - t.position_ned_m), [-50.0, 0.0, 10.0], atol=1e-6
    )
    assert t.altitude_m == pytest.approx(6000.0, abs=0.01)
    assert t.V_mps == pytest.approx(u.V_mps, abs=0.05)  # same Mach, 10 m apart in height
    assert t.psi_rad == pytest.approx(0.5, abs=1e-6) and u.psi_rad == pytest.approx(0.5, abs=1e-6)
    assert w.tanker.trim.residual_g < 1e-3 and w.uav.trim.residual_g < 1e-3
    assert w.time_s == 0.0


def test_formation_holds_open_loop_in_calm_air() -> None:
    w = World()
    rel0 = w.relative_position_t()
    w.run(3.0)
    assert w.n_steps == 360 and w.time_s == pytest.approx(3.0, abs=1e-12)
    # both trimmed at the same speed and heading: relative drift well below a metre
    assert np.linalg.norm(w.relative_position_t() - rel0) < 0.5


def test_same_seed_same_trajectory_different_seed_different() -> None:
    a = _trajectory(World(WorldConfig(turbulence="light", seed=7)), 1.5)
    b = _trajectory(World(WorldConfig(turbulence="light", seed=7)), 1.5)
    c = _trajectory(World(WorldConfig(turbulence="light", seed=8)), 1.5)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3
    assert seed_for(7, 0) != seed_for(7, 1) and seed_for(7, 0) == seed_for(7, 0)


def test_turbulence_levels_change_the_state_variance() -> None:
    var = {}
    gust = {}
    for level in ("none", "light", "moderate"):
        w = World(WorldConfig(turbulence=level, seed=3))
        alpha, wind = [], []
        for _ in range(480):  # 4 s
            w.step()
            st = w.uav_state()
            alpha.append(st.alpha_rad)
            wind.append(st.wind_ned_mps)
        var[level] = float(np.var(alpha))
        gust[level] = float(np.sqrt(np.mean(np.square(wind))))
    assert var["none"] < 1e-10 and gust["none"] < 1e-9
    assert var["light"] > 100 * var["none"] + 1e-8
    assert var["moderate"] > 2.0 * var["light"]
    # MIL-F-8785C at 6000 m: moderate (1e-3 exceedance) about twice light (1e-2), m/s
    assert 0.3 < gust["light"] < 2.0
    assert 1.4 < gust["moderate"] / gust["light"] < 3.0


class ConstantPitchFlap:
    """A real (trivial) autopilot: holds the trim and adds a fixed pitch-flap command."""

    def __init__(self, trim: Mapping[str, float], delta: float) -> None:
        self.trim = dict(trim)
        self.delta = delta
        self.calls: list[tuple[float, float]] = []

    def update(self, t: float, state: AircraftState) -> dict[str, float]:
        self.calls.append((t, state.t_s))
        return {**self.trim, "pf": self.trim["pf"] + self.delta}


def test_autopilot_is_called_each_step_with_the_current_state() -> None:
    w = World()
    ap = ConstantPitchFlap(w.uav.trim.controls, -0.2)
    w.uav.autopilot = ap
    t_uav0 = w.uav_state().t_s
    w.run(1.0)
    assert len(ap.calls) == 120
    ts = np.array([c[0] for c in ap.calls])
    np.testing.assert_allclose(ts, np.arange(120) * DT_S, atol=1e-12)
    np.testing.assert_allclose([c[1] - t_uav0 for c in ap.calls], ts, atol=1e-9)
    assert w.uav_state().q_rps > 0.01  # pitch flap trailing edge up: nose up, rad/s


class HoldingPitchFlap(ConstantPitchFlap):
    """Runs its "law" every third call and offers the held commands in between."""

    def __init__(self, trim: Mapping[str, float], delta: float) -> None:
        super().__init__(trim, delta)
        self.n = 0
        self.last: dict[str, float] | None = None

    def update(self, t: float, state: AircraftState) -> dict[str, float]:
        self.n += 1
        self.last = {**super().update(t, state), "pf": self.trim["pf"] + self.delta * self.n}
        return self.last

    def held_commands(self, t: float) -> dict[str, float] | None:
        if self.last is not None and len(self.calls) % 3 != 0:
            self.calls.append((t, float("nan")))  # counted, no state looked at
            return self.last
        return None


def test_held_commands_skip_the_state_read_and_keep_the_trajectory() -> None:
    held = World(WorldConfig(turbulence="light"))
    ap = HoldingPitchFlap(held.uav.trim.controls, -0.01)
    held.uav.autopilot = ap
    plain = World(WorldConfig(turbulence="light"))
    ref = HoldingPitchFlap(plain.uav.trim.controls, -0.01)

    class UpdateOnly:  # the same law, held through update() alone
        def __init__(self) -> None:
            self.k = 0

        def update(self, t: float, state: AircraftState) -> dict[str, float]:
            self.k += 1
            if (self.k - 1) % 3 == 0 or ref.last is None:
                return ref.update(t, state)
            return ref.last

    plain.uav.autopilot = UpdateOnly()
    a, b = _trajectory(held, 0.5), _trajectory(plain, 0.5)
    assert len(ap.calls) == 60 and ap.n == 20  # 60 steps, the law ran on every third
    assert np.all(np.isnan([c[1] for c in ap.calls[1::3]]))  # held steps: no state
    np.testing.assert_array_equal(a, b)  # bit-identical trajectories
    assert abs(a[-1, 12 + 4]) > 1e-3  # the ramped pitch flap did pitch the UAV (rad/s)


class CountingLaw(HeldLaw):
    """A HeldLaw whose evaluation is its count, on the pitch flap."""

    def __init__(self, every: int) -> None:
        self._init_held(("pf", "throttle"), every)
        self.evaluations = 0

    def _evaluate(self, t: float, flight: FlightState) -> list[float]:
        self.evaluations += 1
        return [-0.001 * self.evaluations, 0.8]


def test_held_law_holds_one_list_and_one_mapping_per_evaluation() -> None:
    """Held steps return the very list (and mapping) of the update they hold; the world
    writes the list by position and skips held steps; update_every is checked."""
    w = World()
    law = CountingLaw(3)
    w.uav.autopilot = law
    w.run(0.1)  # 12 steps: evaluations at steps 0, 3, 6, 9
    assert law.evaluations == 4 and law._calls == 12
    assert w.uav.aircraft.state().commands["pf"] == -0.004
    assert law.held_values(w.time_s) is None  # call 13 is due (not counted when None)
    values = law.update_values(w.time_s, w.flight_state(w.uav))  # call 13: evaluation 5
    assert law.evaluations == 5 and law.held_values(w.time_s) is values  # call 14: held
    m = law.held_commands(w.time_s)  # call 15: held, the mapping of that evaluation
    assert m == {"pf": -0.005, "throttle": 0.8} and m is law._as_map(values)
    assert law.held_commands(w.time_s) is None  # call 16 is due
    assert law.update_values(w.time_s, w.flight_state(w.uav)) is not values
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="update_every"):
            CountingLaw(bad)  # type: ignore[arg-type]


def test_flight_autopilots_fly_as_through_the_snapshot() -> None:
    """The world hands the autopilots with update_flight the FlightState floats and
    writes their command lists by position (ValuesAutopilot); the trajectory equals the
    one through update(t, state) and set_controls, bit for bit."""
    from sitl.bench.dynamics import _autopilots, _tanker_autopilot

    class SnapshotOnly:  # the same autopilot without update_flight
        def __init__(self, ap: object) -> None:
            self.ap = ap

        def update(self, t: float, state: AircraftState) -> Mapping[str, float]:
            return self.ap.update(t, state)  # type: ignore[attr-defined, no-any-return]

    trajectories = []
    for wrap in (False, True):
        w = World(WorldConfig(turbulence="light"))
        w.tanker.autopilot = _tanker_autopilot(w)
        w.uav.autopilot, feed = _autopilots(w)
        assert feed is not None and hasattr(w.uav.autopilot, "update_values")
        if wrap:
            w.tanker.autopilot = SnapshotOnly(w.tanker.autopilot)
            w.uav.autopilot = SnapshotOnly(w.uav.autopilot)
        rows = []
        for k in range(240):
            feed(k)
            w.step()
            if k % 12 == 5:  # cached snapshots on the next step, direct reads otherwise
                t, u = w.tanker_state(), w.uav_state()
                rows.append(np.concatenate([t.thesis_vector(), u.thesis_vector(), u.wind_ned_mps]))
        trajectories.append(np.array(rows))
    np.testing.assert_array_equal(trajectories[0], trajectories[1])


def test_flight_state_is_read_once_per_step_and_equals_the_snapshot() -> None:
    w = World(WorldConfig(turbulence="light"))
    w.run(0.1)
    f = w.flight_state(w.tanker)
    assert w.flight_state(w.tanker) is f  # one read per step, shared
    assert tuple(f) == tuple(w.tanker.aircraft.flight_state())
    assert tuple(f) == tuple(w.tanker_state().flight_state())  # bit for bit
    w.step()
    g = w.flight_state(w.tanker)
    assert g is not f and g.x_m != f.x_m  # a new read after the step
    st = w.uav_state()  # a cached snapshot supplies the floats
    assert tuple(w.flight_state(w.uav)) == tuple(st.flight_state())


def test_a_reassigned_autopilot_takes_over_at_the_next_step() -> None:
    """The world looks an autopilot's methods up once; another object (a different
    autopilot, or one without held_commands) is looked up again."""
    w = World()
    first = HoldingPitchFlap(w.uav.trim.controls, -0.01)
    w.uav.autopilot = first
    w.run(0.05)
    second = ConstantPitchFlap(w.uav.trim.controls, 0.01)  # update() only
    w.uav.autopilot = second
    w.run(0.05)
    assert len(first.calls) == 6 and len(second.calls) == 6
    assert w.uav_state().commands["pf"] == pytest.approx(w.uav.trim.controls["pf"] + 0.01)
    w.uav.autopilot = None
    w.run(0.05)
    assert len(second.calls) == 6


def test_intruder_is_trimmed_and_stepped() -> None:
    w = World()
    v = w.add_intruder([2000.0, 500.0, -6100.0], heading_rad=3.0, mach=0.6)
    assert v.trim.residual_g < 1e-3
    p0 = w.state(v).position_ned_m.copy()
    w.run(1.0)
    d = w.state(v).position_ned_m - p0
    assert np.linalg.norm(d) == pytest.approx(v.trim.V_mps, rel=0.01)
    assert d[0] < 0  # heading 3 rad: flying roughly south


def test_wake_pushes_the_uav_down_behind_the_tanker() -> None:
    pytest.importorskip("sitl.wake")
    w = World(WorldConfig(wake=True))
    w.step()
    wind = w.uav_state().wind_ned_mps
    assert wind[2] > 0.5  # m/s downwash at the pre-contact position (50 m aft, 10 m below)
    calm = World()
    calm.step()
    assert abs(calm.uav_state().wind_ned_mps[2]) < 1e-9


def test_bad_world_inputs_refused() -> None:
    with pytest.raises(FdmError, match="'stormy'"):
        WorldConfig(turbulence="stormy")
    with pytest.raises(FdmError, match="precontact_prf_m"):
        WorldConfig(precontact_prf_m=(1.0, float("nan"), 0.0))
    w = World()
    with pytest.raises(FdmError, match="-1"):
        w.run(-1.0)
    with pytest.raises(ValueError, match="tee_x"):
        w.uav.autopilot = ConstantPitchFlap({"tee_x": 0.0, "pf": 0.0}, 0.0)
        w.step()


def test_boom_operator_reaches_for_a_receptacle_in_the_window() -> None:
    boom_mod = pytest.importorskip("sitl.boom")
    receptacle_u = np.array([4.0, 0.0, -0.9])  # m, URF (ahead of the UAV CG, on its back)
    w0 = World(WorldConfig(precontact_prf_m=(-33.0, 0.0, 11.0)))
    t, u = w0.tanker_state(), w0.uav_state()
    rec_t = t.R_e_b().T @ (u.position_ned_m + u.R_e_b() @ receptacle_u - t.position_ned_m)
    boom = boom_mod.Boom()
    op = boom_mod.BoomOperator(window_center_t=rec_t, window_half_size=np.array([2.0, 2.0, 2.0]))
    w = World(
        WorldConfig(precontact_prf_m=(-33.0, 0.0, 11.0)),
        boom=boom,
        boom_operator=op,
        receptacle_u=receptacle_u,
    )
    gap0 = np.linalg.norm(boom.tip_t() - rec_t)
    w.run(4.0)
    assert gap0 > 2.0  # m, the boom starts at its trail position
    assert op.phase == boom_mod.BoomPhase.CONTACT
    assert np.linalg.norm(boom.tip_t() - w.boom_receptacle_t()) < 0.15  # m


def test_wake_period_is_checked() -> None:
    with pytest.raises(FdmError, match="wake_period_steps"):
        WorldConfig(wake_period_steps=0)
