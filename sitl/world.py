"""The deterministic simulation loop: tanker, UAV (and intruders) stepped together at 120 Hz.

One :class:`World` owns a KC-135 tanker and an ICE-101 UAV (:class:`sitl.fdm.Aircraft`),
trims both at the refuelling condition (thesis 2.12.3: Mach 0.65, 6000 m; the UAV at the
pre-contact position 50 m behind and 10 m below the tanker, same speed and heading), and
advances them in lockstep with a fixed step of 1/120 s. Each step, in this order:

1. every aircraft's autopilot (if any) gets ``update(t, state)`` with the state at time t
   and returns normalized commands, which are applied. An autopilot whose law runs slower
   than the world (both autopilots here run at 60 / 30 Hz and hold their commands in
   between) may also offer ``held_commands(t)`` (:class:`HoldingAutopilot`): on the steps
   where it returns the commands it holds, the world neither reads that aircraft's state
   nor re-applies the unchanged commands (the state read is about a third of a step's
   cost); the trajectory is the same, bit for bit. An autopilot with
   ``update_flight(t, flight)`` (:class:`FlightAutopilot`) gets the
   :class:`sitl.state.FlightState` floats instead of the full snapshot (read with
   ``Aircraft.flight_state``, or taken from the cached snapshot when something has read
   it this step): the same numbers, without the snapshot's arrays and dictionaries. One
   that also gives its commands as a list in a fixed order (:class:`ValuesAutopilot`, as
   both autopilots here do through :class:`sitl.held_law.HeldLaw`) has them written by
   position (``Aircraft.control_writer``), without a mapping per update;
2. the tanker's wake (if enabled) is evaluated at the UAV's position relative to the
   tanker and applied to the UAV as a wind (induced velocity) and a rolling-moment
   coefficient (``Aircraft.set_wind_ned`` / ``set_wake``; thesis 2.2.3);
3. every aircraft advances one step;
4. the boom (if any) advances one step under its operator.

Every random source is seeded from the one ``seed`` (JSBSim's turbulence generators through
``numpy.random.SeedSequence`` children), so the same seed gives bit-identical trajectories.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl.fdm import DT_S, Aircraft, FdmError, Origin, TrimResult
from sitl.state import AircraftState, FlightState
from sitl.turbulence import TURBULENCE_LEVELS, set_turbulence
from vision.geometry import rotation_from_euler, rotation_z

__all__ = [
    "Autopilot",
    "FlightAutopilot",
    "HoldingAutopilot",
    "ValuesAutopilot",
    "Vehicle",
    "World",
    "WorldConfig",
    "seed_for",
]


class Autopilot(Protocol):
    """What the world needs from an autopilot (engine B's tanker and UAV autopilots)."""

    def update(self, t: float, state: AircraftState) -> Mapping[str, float]:
        """Normalized commands by control name for the step starting at ``t`` (s)."""
        ...


class FlightAutopilot(Autopilot, Protocol):
    """An :class:`Autopilot` whose law reads only the :class:`sitl.state.FlightState` floats."""

    def update_flight(self, t: float, flight: FlightState) -> Mapping[str, float]:
        """``update(t, state)`` on ``state.flight_state()``: the same commands."""
        ...


class HoldingAutopilot(Autopilot, Protocol):
    """An :class:`Autopilot` that can tell the world it holds its last commands this step."""

    def held_commands(self, t: float) -> Mapping[str, float] | None:
        """The commands held for the step starting at ``t`` (s), or None to be updated.

        A non-None return counts as that step's call (as if ``update`` had been called and
        returned the same commands) and must be the mapping its last ``update`` returned.
        """
        ...


class ValuesAutopilot(HoldingAutopilot, Protocol):
    """A :class:`HoldingAutopilot` that also gives its commands as a list in a fixed order
    (:class:`sitl.held_law.HeldLaw`): the world then writes them by position
    (``Aircraft.control_writer``), without a mapping per update."""

    control_names: tuple[str, ...]

    def update_values(self, t: float, flight: FlightState) -> list[float]:
        """``update_flight(t, flight)``'s values, in :attr:`control_names` order."""
        ...

    def held_values(self, t: float) -> list[float] | None:
        """``held_commands(t)``'s values (the same list as the last update), or None."""
        ...


@dataclass
class WorldConfig:
    """Scenario of the refuelling world (SI units, radians).

    ``precontact_prf_m`` is the UAV CG relative to the tanker CG in the tanker's planar
    frame P (x along the tanker's heading, z down): thesis 2.12.3, 50 m behind, 10 m below.
    ``turbulence`` is a :data:`sitl.turbulence.TURBULENCE_LEVELS` key, applied to every
    aircraft; ``wake`` switches the tanker wake on the UAV (needs :mod:`sitl.wake`),
    re-evaluated every ``wake_period_steps`` steps (1: every step; the wake field changes
    slowly with the relative position, so 4, i.e. 30 Hz, trades little accuracy for speed).
    """

    mach: float = 0.65
    altitude_m: float = 6000.0
    heading_rad: float = 0.0
    precontact_prf_m: tuple[float, float, float] = (-50.0, 0.0, 10.0)
    turbulence: str = "none"
    wake: bool = False
    wake_period_steps: int = 1
    seed: int = 0
    origin: Origin = field(default_factory=Origin)

    def __post_init__(self) -> None:
        if self.turbulence not in TURBULENCE_LEVELS:
            raise FdmError(
                f"unknown turbulence level {self.turbulence!r}; known: {list(TURBULENCE_LEVELS)}"
            )
        p = np.asarray(self.precontact_prf_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise FdmError(f"precontact_prf_m must be 3 finite numbers, got {p!r}")
        if isinstance(self.wake_period_steps, bool) or not (
            isinstance(self.wake_period_steps, int) and self.wake_period_steps >= 1
        ):
            raise FdmError(
                f"wake_period_steps must be an integer >= 1, got {self.wake_period_steps!r}"
            )
        if not math.isfinite(self.heading_rad):
            raise FdmError(f"heading_rad must be finite, got {self.heading_rad}")


def seed_for(seed: int, index: int) -> int:
    """JSBSim random seed of aircraft ``index`` derived from the world seed (31-bit int)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


class _Bound(NamedTuple):
    """An autopilot with its optional protocol methods, looked up once (not every step).

    :meth:`World.step` keeps one per vehicle and builds it again when the vehicle's
    ``autopilot`` is another object.
    """

    autopilot: Autopilot
    held_commands: Callable[[float], Mapping[str, float] | None] | None
    update_flight: Callable[[float, FlightState], Mapping[str, float]] | None
    #: a :class:`ValuesAutopilot`'s ``held_values`` and ``update_values``, and the
    #: aircraft's writer of its controls (None for other autopilots)
    values: (
        tuple[
            Callable[[float], list[float] | None],
            Callable[[float, FlightState], list[float]],
            Callable[[Sequence[float]], None],
        ]
        | None
    )

    @classmethod
    def of(cls, ap: Autopilot, aircraft: Aircraft) -> _Bound:
        held_values = getattr(ap, "held_values", None)
        update_values = getattr(ap, "update_values", None)
        names = getattr(ap, "control_names", None)
        values = None
        if held_values is not None and update_values is not None and names is not None:
            values = (held_values, update_values, aircraft.control_writer(names))
        return cls(
            ap, getattr(ap, "held_commands", None), getattr(ap, "update_flight", None), values
        )


@dataclass
class Vehicle:
    """One aircraft in the world with its optional autopilot and last trim."""

    aircraft: Aircraft
    trim: TrimResult
    autopilot: Autopilot | None = None


class World:
    """Tanker + UAV (+ intruders) in one deterministic 120 Hz loop.

    Parameters
    ----------
    config : WorldConfig, optional
        Scenario (default: thesis refuelling condition, calm air, no wake, seed 0).
    tanker_autopilot, uav_autopilot : Autopilot, optional
        Objects with ``update(t, state) -> dict[str, float]``; without one the aircraft
        holds its trimmed commands (both models are open-loop stable at the trim).
    wake : object, optional
        A wake model with ``effect_on_receiver(position_t, R_t_u, rho, airspeed)`` returning
        an object with ``wind_t`` (3,) m/s TRF and ``rolling_moment_coeff``, e.g.
        :class:`sitl.wake.HorseshoeWake`. Default: that model when ``config.wake`` is true.
    boom, boom_operator : optional
        :class:`sitl.boom.Boom` and :class:`sitl.boom.BoomOperator`; stepped with the
        tanker when both are given, with the UAV receptacle at ``receptacle_u``.
    receptacle_u : array_like, shape (3,), optional
        Fuel receptacle in the UAV body frame U, metres (needed with a boom).
    """

    def __init__(
        self,
        config: WorldConfig | None = None,
        tanker_autopilot: Autopilot | None = None,
        uav_autopilot: Autopilot | None = None,
        wake: Any = None,
        boom: Any = None,
        boom_operator: Any = None,
        receptacle_u: ArrayLike | None = None,
    ) -> None:
        self.config = cfg = config if config is not None else WorldConfig()
        self._n_steps = 0
        tanker = Aircraft("KC135", cfg.origin, seed=seed_for(cfg.seed, 0))
        uav = Aircraft("ICE101", cfg.origin, seed=seed_for(cfg.seed, 1))
        p_tanker = np.array([0.0, 0.0, -(cfg.altitude_m - cfg.origin.alt_m)])
        offset_e = rotation_z(cfg.heading_rad) @ np.asarray(cfg.precontact_prf_m, dtype=float)
        p_uav = p_tanker + offset_e
        tr_t = tanker.trim(cfg.mach, cfg.altitude_m, cfg.heading_rad, p_tanker)
        tr_u = uav.trim(cfg.mach, cfg.origin.alt_m - p_uav[2], cfg.heading_rad, p_uav)
        self.tanker = Vehicle(tanker, tr_t, tanker_autopilot)
        self.uav = Vehicle(uav, tr_u, uav_autopilot)
        self.intruders: list[Vehicle] = []
        for ac in (tanker, uav):
            set_turbulence(ac, cfg.turbulence)
        if wake is None and cfg.wake:
            from sitl.wake import HorseshoeWake

            wake = HorseshoeWake(
                span_m=39.88, weight_n=tr_t.state.mass_kg * 9.80665, x_bound_m=-2.0
            )
        self.wake = wake
        self.boom = boom
        self.boom_operator = boom_operator
        if boom is not None and boom_operator is not None and receptacle_u is None:
            raise FdmError("a boom needs receptacle_u (the receptacle in the UAV body frame)")
        self.receptacle_u = (
            None if receptacle_u is None else np.asarray(receptacle_u, dtype=np.float64)
        )
        self._states: dict[int, AircraftState] = {}
        self._flights: dict[int, FlightState] = {}
        # the last commands set, by vehicle (a mapping, or a ValuesAutopilot's list)
        self._applied: dict[int, Mapping[str, float] | list[float]] = {}
        self._bound: dict[int, _Bound] = {}  # each vehicle's autopilot methods, by vehicle

    # -- composition ----------------------------------------------------------------------
    @property
    def vehicles(self) -> list[Vehicle]:
        """Tanker, UAV, then intruders, in stepping order."""
        return [self.tanker, self.uav, *self.intruders]

    def add_intruder(
        self,
        position_ned_m: ArrayLike,
        heading_rad: float,
        mach: float,
        autopilot: Autopilot | None = None,
        name: str = "ICE101",
    ) -> Vehicle:
        """Add a trimmed aircraft (default another ICE-101) at a position in E."""
        cfg = self.config
        p = np.asarray(position_ned_m, dtype=np.float64).reshape(3)
        ac = Aircraft(name, cfg.origin, seed=seed_for(cfg.seed, 2 + len(self.intruders)))
        tr = ac.trim(mach, cfg.origin.alt_m - p[2], heading_rad, p)
        set_turbulence(ac, cfg.turbulence)
        v = Vehicle(ac, tr, autopilot)
        self.intruders.append(v)
        self._states.clear()
        self._flights.clear()
        return v

    # -- time and state -------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """World time, s (an exact multiple of the 1/120 s step)."""
        return self._n_steps * DT_S

    @property
    def n_steps(self) -> int:
        """Steps taken since the trim."""
        return self._n_steps

    def state(self, vehicle: Vehicle) -> AircraftState:
        """Current state of a vehicle (cached until the next step)."""
        key = id(vehicle)
        st = self._states.get(key)
        if st is None:
            st = vehicle.aircraft.state()
            self._states[key] = st
        return st

    def flight_state(self, vehicle: Vehicle) -> FlightState:
        """Current flight variables of a vehicle (:class:`sitl.state.FlightState`), cached
        until the next step: the cached snapshot's floats if :meth:`state` was read this step,
        else ``Aircraft.flight_state()`` (the same floats, bit for bit, without the snapshot).

        The autopilot laws, a setpoint stream and a datalink pose may all read the tanker at
        the same step; they share one read.
        """
        key = id(vehicle)
        f = self._flights.get(key)
        if f is None:
            st = self._states.get(key)
            f = vehicle.aircraft.flight_state() if st is None else st.flight_state()
            self._flights[key] = f
        return f

    def tanker_state(self) -> AircraftState:
        """Current tanker state."""
        return self.state(self.tanker)

    def uav_state(self) -> AircraftState:
        """Current UAV state."""
        return self.state(self.uav)

    def relative_position_t(self) -> NDArray[np.float64]:
        """UAV CG relative to the tanker CG in the tanker body frame T, shape (3,), m."""
        t, u = self.tanker_state(), self.uav_state()
        return np.asarray(t.R_e_b().T @ (u.position_ned_m - t.position_ned_m))

    # -- stepping -------------------------------------------------------------------------
    def step(self) -> None:
        """Advance the world by one 1/120 s step (autopilots, wake, aircraft, boom)."""
        t = self._n_steps * DT_S  # time_s
        vehicles = self.vehicles
        applied, bound = self._applied, self._bound
        for v in vehicles:
            ap = v.autopilot
            if ap is None:
                continue
            key = id(v)
            b = bound.get(key)
            if b is None or b.autopilot is not ap:
                b = bound[key] = _Bound.of(ap, v.aircraft)
            if b.values is not None:  # a ValuesAutopilot: its list, written by position
                held_values, update_values, write = b.values
                values = held_values(t)
                if values is None:
                    values = update_values(t, self.flight_state(v))
                elif applied.get(key) is values:
                    continue  # the same commands are already set: no state read, no write
                write(values)
                applied[key] = values
                continue
            hold = b.held_commands
            cmd = hold(t) if hold is not None else None
            if cmd is None:
                update_flight = b.update_flight
                if update_flight is None:
                    cmd = ap.update(t, self.state(v))
                else:  # the floats it reads, without building the snapshot (unless cached)
                    cmd = update_flight(t, self.flight_state(v))
            elif applied.get(key) is cmd:
                continue  # the same commands are already set: no state read, no set
            v.aircraft.set_controls(cmd)
            applied[key] = cmd
        if self.wake is not None and self._n_steps % self.config.wake_period_steps == 0:
            self._apply_wake()
        boom_inputs = self._boom_inputs() if self._has_boom() else None
        for v in vehicles:
            v.aircraft.step()
        self._states.clear()
        self._flights.clear()
        self._n_steps += 1
        if boom_inputs is not None:
            self.boom.step(DT_S, **boom_inputs)

    def run(self, duration_s: float) -> None:
        """Step for ``duration_s`` seconds (rounded to whole steps)."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise FdmError(f"duration_s must be a finite non-negative number, got {duration_s}")
        for _ in range(int(round(duration_s / DT_S))):
            self.step()

    # -- disturbances ---------------------------------------------------------------------
    def _apply_wake(self) -> None:
        t, u = self.tanker_state(), self.uav_state()
        R_e_t = rotation_from_euler(t.psi_rad, t.theta_rad, t.phi_rad)
        R_e_u = rotation_from_euler(u.psi_rad, u.theta_rad, u.phi_rad)
        rel_t = R_e_t.T @ (u.position_ned_m - t.position_ned_m)
        eff = self.wake.effect_on_receiver(rel_t, R_e_t.T @ R_e_u, t.rho_kgm3, t.V_mps)
        self.uav.aircraft.set_wind_ned(R_e_t @ np.asarray(eff.wind_t, dtype=np.float64))
        self.uav.aircraft.set_wake({"dCl": float(eff.rolling_moment_coeff)})

    def _has_boom(self) -> bool:
        return self.boom is not None and self.boom_operator is not None

    def boom_receptacle_t(self) -> NDArray[np.float64]:
        """The UAV's receptacle in the tanker frame T, shape (3,), m."""
        t, u = self.tanker_state(), self.uav_state()
        rec_u = self.receptacle_u if self.receptacle_u is not None else np.zeros(3)
        rec_e = u.position_ned_m + u.R_e_b() @ rec_u
        return np.asarray(t.R_e_b().T @ (rec_e - t.position_ned_m))

    def _boom_inputs(self) -> dict[str, Any]:
        t = self.tanker_state()
        R_t_e = t.R_e_b().T
        g_t = R_t_e @ np.array([0.0, 0.0, 9.80665])
        wind_t = R_t_e @ (t.wind_ned_mps - t.velocity_ned_mps)
        rec_t = self.boom_receptacle_t()
        rudd, ext = self.boom_operator.command(self.boom, rec_t, g_t, wind_t, t.rho_kgm3)
        return {
            "g_t": g_t,
            "wind_t": wind_t,
            "rho": t.rho_kgm3,
            "ruddevator": rudd,
            "extension_force": ext,
        }
