"""The JSBSim boundary: one aircraft, SI units and local NED outside, English units inside.

This is the only module that talks to ``jsbsim`` and the only place with feet, pounds and
slugs. :class:`Aircraft` loads ``aircraft/<name>/<name>.xml`` from this repository (engines
from ``aircraft/engine/``), steps it at a fixed 120 Hz, trims it (JSBSim's full trim, with
the residual accelerations reported), and returns :class:`sitl.state.AircraftState`
snapshots (thesis eq 2) in SI and the NED earth frame E.

Position convention (thesis 2.1.1, flat-earth ERF): E is local NED at a scenario
:class:`Origin`. A geodetic position maps to E as arc lengths along the origin's meridian and
parallel, ``x = (lat - lat0) (M0 + h)``, ``y = (lon - lon0) (N0 + h) cos(lat0)``,
``z = -(h - h0)``, with M0, N0 the WGS-84 radii of curvature at the origin. The map is
exactly invertible, keeps constant-altitude flight at constant z, and its distortion is below
1e-4 of the distance within 50 km of the origin.

Controls are normalized commands by name (``Aircraft.control_names``): ``throttle`` 0..1,
two-sided surfaces -1..1, one-sided surfaces (ICE-101 all-moving tips, leading-edge flaps,
spoiler-slot deflectors) 0..1. Each drives a first-order actuator with rate and position
limits defined in the aircraft XML; the actuator outputs are ``AircraftState.effectors``.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import jsbsim
import numpy as np
from numpy.typing import ArrayLike, NDArray

from aircraft import AIRCRAFT_DIR
from sitl.state import THESIS_STATE_NAMES, AircraftState, FlightState

__all__ = [
    "DT_S",
    "G0_MPS2",
    "WAKE_COEFFICIENTS",
    "Aircraft",
    "ControlSpec",
    "FdmError",
    "InvalidControlError",
    "Linearization",
    "Origin",
    "TrimError",
    "TrimResult",
    "UnknownControlError",
]

DT_S = 1.0 / 120.0  # s, fixed integration step
G0_MPS2 = 9.80665  # m/s^2, standard gravity (residuals are reported in units of g0)
FT_M = 0.3048  # m per ft
LBF_N = 4.4482216152605  # N per lbf
SLUG_KG = 14.593902937  # kg per slug
PSF_PA = 47.880258889  # Pa per lbf/ft^2
_TWO_PI = 2.0 * math.pi
_WGS84_A = 6378137.0  # m
_WGS84_E2 = 6.69437999014e-3  # first eccentricity squared

#: Wake coefficient increments accepted by :meth:`Aircraft.set_wake` (thesis 2.2.3).
WAKE_COEFFICIENTS = ("dCD", "dCY", "dCL", "dCl", "dCm", "dCn")


class FdmError(ValueError):
    """Bad input at the JSBSim boundary (message carries the bad value)."""


class UnknownControlError(FdmError):
    """A control name the aircraft does not have."""


class InvalidControlError(FdmError):
    """A control value that is NaN, infinite or not a number."""


class TrimError(FdmError):
    """JSBSim could not trim the aircraft at the requested condition."""


@dataclass(frozen=True)
class Origin:
    """Scenario origin of the NED frame E: geodetic latitude/longitude (rad), altitude (m)."""

    lat_rad: float = 0.0
    lon_rad: float = 0.0
    alt_m: float = 0.0

    m0: float = field(init=False, repr=False)  # meridian radius of curvature at lat0, m
    n0: float = field(init=False, repr=False)  # prime-vertical radius of curvature, m
    cos_lat: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("lat_rad", "lon_rad", "alt_m"):
            _finite(getattr(self, name), f"origin {name}")
        if abs(self.lat_rad) > math.radians(85.0):
            raise FdmError(f"origin latitude must be within +-85 deg, got {self.lat_rad} rad")
        w = 1.0 - _WGS84_E2 * math.sin(self.lat_rad) ** 2
        object.__setattr__(self, "m0", _WGS84_A * (1.0 - _WGS84_E2) / w**1.5)
        object.__setattr__(self, "n0", _WGS84_A / math.sqrt(w))
        object.__setattr__(self, "cos_lat", math.cos(self.lat_rad))

    def to_geodetic(self, position_ned_m: ArrayLike) -> tuple[float, float, float]:
        """(lat_rad, lon_rad, h_m) of a point in E (shape (3,), metres)."""
        x, y, z = np.asarray(position_ned_m, dtype=np.float64).reshape(3)
        m0, n0 = self.m0, self.n0
        h = self.alt_m - z
        return (
            self.lat_rad + x / (m0 + h),
            self.lon_rad + y / ((n0 + h) * self.cos_lat),
            h,
        )

    def to_ned(self, lat_rad: float, lon_rad: float, h_m: float) -> NDArray[np.float64]:
        """Point in E (shape (3,), metres) of a geodetic position."""
        return np.array(self.ned_floats(lat_rad, lon_rad, h_m))

    def ned_floats(self, lat_rad: float, lon_rad: float, h_m: float) -> tuple[float, float, float]:
        """:meth:`to_ned` as three Python floats (the 120 Hz state reads make no numpy call)."""
        return (
            (lat_rad - self.lat_rad) * (self.m0 + h_m),
            (lon_rad - self.lon_rad) * (self.n0 + h_m) * self.cos_lat,
            self.alt_m - h_m,
        )


@dataclass(frozen=True)
class ControlSpec:
    """One normalized control channel.

    ``cmd`` are the JSBSim command properties written (several for a multi-engine throttle),
    ``total`` the property holding the channel's command after trim mixing (moved into
    ``cmd`` after a trim), ``pos`` the actuator output, ``lo``/``hi`` the normalized range.
    """

    name: str
    cmd: tuple[str, ...]
    pos: str
    lo: float
    hi: float
    total: str | None = None


def _surface(name: str, lo: float) -> ControlSpec:
    jsb = name.replace("_", "-")
    return ControlSpec(
        name,
        (f"fcs/{jsb}-cmd-norm",),
        f"fcs/{jsb}-pos-rad",
        lo,
        1.0,
        f"fcs/{jsb}-cmd-sum-norm",
    )


_ICE101_CONTROLS = (
    ControlSpec("throttle", ("fcs/throttle-cmd-norm[0]",), "fcs/throttle-pos-norm[0]", 0.0, 1.0),
    _surface("amt_r", 0.0),
    _surface("amt_l", 0.0),
    _surface("tee_r", -1.0),
    _surface("tee_l", -1.0),
    _surface("lef_l", 0.0),
    _surface("lef_r", 0.0),
    _surface("pf", -1.0),
    _surface("ssd_l", 0.0),
    _surface("ssd_r", 0.0),
)
_KC135_CONTROLS = (
    ControlSpec(
        "throttle",
        tuple(f"fcs/throttle-cmd-norm[{i}]" for i in range(4)),
        "fcs/throttle-pos-norm[0]",
        0.0,
        1.0,
    ),
    ControlSpec(
        "elevator",
        ("fcs/elevator-cmd-norm",),
        "fcs/elevator-pos-rad",
        -1.0,
        1.0,
        "fcs/elevator-cmd-sum-norm",
    ),
    ControlSpec(
        "aileron",
        ("fcs/aileron-cmd-norm",),
        "fcs/aileron-pos-rad",
        -1.0,
        1.0,
        "fcs/aileron-cmd-sum-norm",
    ),
    ControlSpec(
        "rudder",
        ("fcs/rudder-cmd-norm",),
        "fcs/rudder-pos-rad",
        -1.0,
        1.0,
        "fcs/rudder-cmd-sum-norm",
    ),
)
_CONTROLS = {"ICE101": _ICE101_CONTROLS, "KC135": _KC135_CONTROLS}
# Pilot/trim properties that only exist so JSBSim's trim has its usual controls; zeroed
# after their trimmed values are moved into the channels above.
_TRIM_ONLY = {
    "ICE101": (
        "fcs/elevator-cmd-norm",
        "fcs/pitch-trim-cmd-norm",
        "fcs/aileron-cmd-norm",
        "fcs/rudder-cmd-norm",
    ),
    "KC135": ("fcs/pitch-trim-cmd-norm", "fcs/roll-trim-cmd-norm", "fcs/yaw-trim-cmd-norm"),
}

# State read list: (property, scale to SI). Order is relied on by Aircraft.state() and
# Aircraft.flight_state() (the first _N_FLIGHT entries).
_STATE_PROPS = (
    ("velocities/vt-fps", FT_M),  # 0
    ("aero/alpha-rad", 1.0),
    ("aero/beta-rad", 1.0),
    ("velocities/p-rad_sec", 1.0),  # 3
    ("velocities/q-rad_sec", 1.0),
    ("velocities/r-rad_sec", 1.0),
    ("attitude/psi-rad", 1.0),  # 6
    ("attitude/theta-rad", 1.0),
    ("attitude/phi-rad", 1.0),
    ("position/lat-geod-rad", 1.0),  # 9
    ("position/long-gc-rad", 1.0),
    ("position/h-sl-ft", FT_M),
    ("velocities/v-north-fps", FT_M),  # 12
    ("velocities/v-east-fps", FT_M),
    ("velocities/v-down-fps", FT_M),
    ("velocities/u-fps", FT_M),  # 15
    ("velocities/v-fps", FT_M),
    ("velocities/w-fps", FT_M),
    ("accelerations/udot-ft_sec2", FT_M),  # 18
    ("accelerations/vdot-ft_sec2", FT_M),
    ("accelerations/wdot-ft_sec2", FT_M),
    ("accelerations/pdot-rad_sec2", 1.0),  # 21
    ("accelerations/qdot-rad_sec2", 1.0),
    ("accelerations/rdot-rad_sec2", 1.0),
    ("atmosphere/total-wind-north-fps", FT_M),  # 24
    ("atmosphere/total-wind-east-fps", FT_M),
    ("atmosphere/total-wind-down-fps", FT_M),
    ("velocities/mach", 1.0),  # 27
    ("aero/qbar-psf", PSF_PA),
    ("inertia/mass-slugs", SLUG_KG),
    # JSBSim's total non-gravitational force (FGAircraft: aero + propulsion + ground +
    # external + buoyant), body axes: the specific force times the mass.
    ("forces/fbx-total-lbs", LBF_N),  # 30
    ("forces/fby-total-lbs", LBF_N),
    ("forces/fbz-total-lbs", LBF_N),
    ("simulation/sim-time-sec", 1.0),  # 33
    ("atmosphere/rho-slugs_ft3", SLUG_KG / FT_M**3),  # 34
)
_STATE_SCALE = tuple(s for _, s in _STATE_PROPS)
_GET_DOUBLE = jsbsim.FGPropertyNode.get_double_value  # unbound: map() over the state nodes
_N_STATE = len(_STATE_PROPS)
_N_FLIGHT = 18  # the _STATE_PROPS read by Aircraft.flight_state(): V .. body velocity
_TUPLE_NEW = tuple.__new__


@dataclass(frozen=True)
class TrimResult:
    """Outcome of :meth:`Aircraft.trim` (SI units).

    ``residual_accel_mps2`` are the body-axis (udot, vdot, wdot) left after the trim,
    ``residual_g`` their norm in units of g0, ``residual_rate_rps2`` (pdot, qdot, rdot).
    ``controls`` are the trimmed normalized commands, by control name.
    """

    aircraft: str
    mach: float
    altitude_m: float
    heading_rad: float
    V_mps: float
    alpha_rad: float
    beta_rad: float
    theta_rad: float
    phi_rad: float
    controls: dict[str, float]
    residual_accel_mps2: NDArray[np.float64]
    residual_g: float
    residual_rate_rps2: NDArray[np.float64]
    state: AircraftState


@dataclass(frozen=True)
class Linearization:
    """Finite-difference linearization ``x_dot = A x + B u`` about a trim (thesis eq 31).

    ``x`` is the thesis eq 2 state (names ``state_names``: V, alpha, beta, p, q, r, psi,
    theta, phi, x, y, z in m/s, rad, rad/s, m); ``u`` the normalized controls
    (``control_names``). ``x0``/``u0`` are the trim point.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    x0: NDArray[np.float64]
    u0: NDArray[np.float64]
    state_names: tuple[str, ...] = field(default=THESIS_STATE_NAMES)
    control_names: tuple[str, ...] = ()


def _finite(value: object, what: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise FdmError(f"{what} must be a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise FdmError(f"{what} must be finite, got {v}")
    return v


class Aircraft:
    """One JSBSim aircraft at the SI/NED boundary.

    Parameters
    ----------
    name : {"ICE101", "KC135"}
        Model under ``aircraft/<name>/<name>.xml``.
    origin : Origin, optional
        Scenario origin of E (default: 0 deg N, 0 deg E, sea level).
    seed : int, optional
        JSBSim random seed (``simulation/randomseed``; drives its Dryden turbulence).

    Notes
    -----
    Fuel burn is frozen (``propulsion/fuel_freeze``) so a trim stays valid over a scenario.
    The step is fixed at :data:`DT_S` (1/120 s).
    """

    def __init__(self, name: str, origin: Origin | None = None, seed: int = 0) -> None:
        if name not in _CONTROLS:
            raise FdmError(f"unknown aircraft {name!r}; known: {sorted(_CONTROLS)}")
        self.name = name
        self.origin = origin if origin is not None else Origin()
        jsbsim.FGJSBBase().debug_lvl = 0  # silence the banner and load chatter
        fdm = jsbsim.FGFDMExec(str(AIRCRAFT_DIR.parent), None)
        fdm.set_debug_level(0)
        fdm.set_aircraft_path(str(AIRCRAFT_DIR))
        fdm.set_engine_path(str(AIRCRAFT_DIR / "engine"))
        fdm.set_systems_path(str(AIRCRAFT_DIR / "systems"))
        if not fdm.load_model(name):
            raise FdmError(f"JSBSim could not load {AIRCRAFT_DIR / name / (name + '.xml')}")
        fdm.set_dt(DT_S)
        self._fdm = fdm
        self._specs = {s.name: s for s in _CONTROLS[name]}
        pm = fdm.get_property_manager()
        self._state_nodes = [self._node(pm, p) for p, _ in _STATE_PROPS]
        self._pos_nodes = [(s.name, self._node(pm, s.pos)) for s in _CONTROLS[name]]
        self._read_nodes = self._state_nodes + [n for _, n in self._pos_nodes]
        self._flight_nodes = self._state_nodes[:_N_FLIGHT]
        # the command nodes' setters, by control name (a multi-engine throttle has several)
        self._cmd_set = {
            s.name: tuple(self._node(pm, c).set_double_value for c in s.cmd)
            for s in _CONTROLS[name]
        }
        self._commands: dict[str, float] = {s.name: 0.0 for s in _CONTROLS[name]}
        self.set("simulation/randomseed", int(seed))
        self.set("propulsion/fuel_freeze", 1.0)
        self.trim_result: TrimResult | None = None

    @staticmethod
    def _node(pm: jsbsim.FGPropertyManager, prop: str) -> jsbsim.FGPropertyNode:
        node = pm.get_node(prop)
        if node is None:
            raise FdmError(f"the aircraft model lacks the property {prop!r}")
        return node

    # -- raw access ---------------------------------------------------------------------
    def get(self, prop: str) -> float:
        """Raw JSBSim property value (JSBSim units)."""
        return float(self._fdm.get_property_value(prop))

    def set(self, prop: str, value: float) -> None:
        """Set a raw JSBSim property (JSBSim units). Refuses non-finite values."""
        self._fdm.set_property_value(prop, _finite(value, f"property {prop}"))

    @property
    def control_names(self) -> tuple[str, ...]:
        """Names accepted by :meth:`set_controls`, in the thesis eq 3-4 order."""
        return tuple(self._specs)

    def control_range(self, name: str) -> tuple[float, float]:
        """Normalized (lo, hi) range of a control; commands outside are clipped by the FCS."""
        if name not in self._specs:
            raise UnknownControlError(f"{self.name} has no control {name!r}")
        s = self._specs[name]
        return s.lo, s.hi

    @property
    def time_s(self) -> float:
        """Simulation time, s."""
        return self.get("simulation/sim-time-sec")

    # -- controls and disturbances ------------------------------------------------------
    def set_controls(self, controls: Mapping[str, float]) -> None:
        """Set normalized commands by name; unnamed controls keep their last command.

        Raises :class:`UnknownControlError` for a name the aircraft lacks and
        :class:`InvalidControlError` for NaN/inf/non-numbers; nothing is set then.
        Values outside :meth:`control_range` are clipped by the aircraft's FCS.
        """
        cmd_set, commands = self._cmd_set, self._commands
        for key, v in zip(controls, self._checked_values(controls), strict=True):
            for set_value in cmd_set[key]:
                set_value(v)
            commands[key] = v

    def control_writer(self, names: Sequence[str]) -> Callable[[Sequence[float]], None]:
        """A setter of the controls ``names`` by position: ``write(values)`` is
        ``set_controls(dict(zip(names, values)))`` with the names looked up once (the
        world's path for the autopilots' 30-60 Hz commands).

        Raises :class:`UnknownControlError` here for a name the aircraft lacks; ``write``
        raises what :meth:`set_controls` raises for a bad value (nothing is set then) or
        for a number of values other than ``len(names)``.
        """
        keys = tuple(names)
        for key in keys:
            if key not in self._cmd_set:
                raise self._unknown(key)
        setters = [self._cmd_set[key] for key in keys]
        commands, n = self._commands, len(keys)

        def write(values: Sequence[float]) -> None:
            try:
                vals = list(map(float, values))
            except (TypeError, ValueError):
                vals = []
            if len(vals) != n or not math.isfinite(sum(vals)):  # the checks, with the message
                if len(values) != n:
                    raise InvalidControlError(f"{n} values for {keys}, got {len(values)}")
                self.set_controls(dict(zip(keys, values, strict=True)))
                return
            for fns, v in zip(setters, vals, strict=True):
                for set_value in fns:
                    set_value(v)
            commands.update(zip(keys, vals, strict=True))

        return write

    def _unknown(self, key: str) -> UnknownControlError:
        known = list(self._specs)
        return UnknownControlError(f"{self.name} has no control {key!r}; known: {known}")

    def _checked_values(self, controls: Mapping[str, float]) -> list[float]:
        """The values of ``controls`` as floats, in order, or the error for the first bad entry.

        The autopilots set every control at 60 / 30 Hz, so the usual case is checked in
        three C-level passes: one conversion of all values, one set inclusion of the names
        and the finiteness of their sum (inf or NaN if any value is; a finite sum that
        overflows only takes the slow path). When one of them fails, the check per name
        runs: it raises the error naming the first bad entry (or, after an overflowing sum,
        passes the same values).
        """
        try:
            values = list(map(float, controls.values()))
        except (TypeError, ValueError):
            pass
        else:
            if controls.keys() <= self._cmd_set.keys() and math.isfinite(sum(values)):
                return values
        checked: list[float] = []
        for key, value in controls.items():
            if key not in self._cmd_set:
                raise self._unknown(key)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise InvalidControlError(
                    f"control {key!r} must be a number, got {value!r}"
                ) from None
            if not math.isfinite(v):
                raise InvalidControlError(f"control {key!r} must be finite, got {v}")
            checked.append(v)
        return checked

    def set_wind_ned(self, wind_ned_mps: ArrayLike) -> None:
        """Steady wind (air-mass velocity) at the aircraft, NED, m/s, shape (3,).

        Turbulence (:mod:`sitl.turbulence`) adds to it. A wake model sets the induced
        velocity here each step.
        """
        w = np.asarray(wind_ned_mps, dtype=np.float64).reshape(-1)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise FdmError(f"wind_ned_mps must be 3 finite numbers, got {wind_ned_mps!r}")
        fdm = self._fdm
        fdm.set_property_value("atmosphere/wind-north-fps", w[0] / FT_M)
        fdm.set_property_value("atmosphere/wind-east-fps", w[1] / FT_M)
        fdm.set_property_value("atmosphere/wind-down-fps", w[2] / FT_M)

    def set_wake(self, coefficients: Mapping[str, float]) -> None:
        """Aerodynamic coefficient increments (thesis 2.2.3 wake model), by name.

        Keys from :data:`WAKE_COEFFICIENTS`: ``dCD, dCY, dCL`` (wind-axis forces, JSBSim
        sign: drag +, side force + right, lift + up) and ``dCl, dCm, dCn`` (body moments
        about the CG, referenced to span, chord, span). They act like the aircraft's own
        coefficients (scaled by qbar S b|c), so they are the body-rate disturbance hook.
        """
        for key, value in coefficients.items():
            if key not in WAKE_COEFFICIENTS:
                raise FdmError(f"unknown wake coefficient {key!r}; known: {WAKE_COEFFICIENTS}")
            self._fdm.set_property_value(f"aero/wake/{key}", _finite(value, key))

    # -- stepping and state ---------------------------------------------------------------
    def step(self) -> None:
        """Advance one fixed step of :data:`DT_S` seconds."""
        self._fdm.run()

    def state(self) -> AircraftState:
        """Snapshot of the current state in SI units and E (see :class:`AircraftState`)."""
        # Python floats and one array, whose slices are the vector fields: in the 120 Hz loop,
        # between the JSBSim runs, every numpy call costs microseconds (a cold cache).
        values = list(map(_GET_DOUBLE, self._read_nodes))  # ~2x a Python loop over nodes
        raw = list(map(operator.mul, values, _STATE_SCALE))  # the _STATE_PROPS, SI
        mass = raw[29]
        lat, lon, h = raw[9], raw[10], raw[11]
        vectors = np.array(
            [
                *self.origin.ned_floats(lat, lon, h),
                *raw[12:27],  # NED velocity, body velocity, accelerations, wind
                raw[30] / mass,  # specific force
                raw[31] / mass,
                raw[32] / mass,
            ]
        )
        pos, v_ned, v_body = vectors[0:3], vectors[3:6], vectors[6:9]
        accel, angular_accel, wind = vectors[9:12], vectors[12:15], vectors[15:18]
        specific_force = vectors[18:21]
        return AircraftState(
            self.name,
            raw[33],
            raw[0],
            raw[1],
            raw[2],
            raw[3],
            raw[4],
            raw[5],
            math.remainder(raw[6], _TWO_PI),  # psi wrapped to [-pi, pi]
            raw[7],
            raw[8],
            pos,
            v_ned,
            v_body,
            accel,
            specific_force,
            angular_accel,
            wind,
            raw[27],
            raw[28],
            h,
            raw[34],
            lat,
            lon,
            mass,
            dict(self._commands),
            dict(zip(self._specs, values[_N_STATE:], strict=True)),
        )

    def flight_state(self) -> FlightState:
        """The autopilots' inputs, as :meth:`state` would give them (the same floats, bit for
        bit), read without building the snapshot: 18 properties instead of the state's 45, no
        arrays, no dictionaries.
        """
        v = list(map(_GET_DOUBLE, self._flight_nodes))
        x, y, z = self.origin.ned_floats(v[9], v[10], v[11] * FT_M)
        # tuple.__new__ on the one tuple: the NamedTuple's generated __new__ is a Python call
        # with 18 arguments that only does the same
        return _TUPLE_NEW(
            FlightState,
            (
                v[0] * FT_M,
                v[1],
                v[2],
                v[3],
                v[4],
                v[5],
                math.remainder(v[6], _TWO_PI),  # psi wrapped to [-pi, pi]
                v[7],
                v[8],
                x,
                y,
                z,
                v[12] * FT_M,
                v[13] * FT_M,
                v[14] * FT_M,
                v[15] * FT_M,
                v[16] * FT_M,
                v[17] * FT_M,
            ),
        )

    # -- trim -----------------------------------------------------------------------------
    def _set_ic_position(self, position_ned_m: NDArray[np.float64]) -> None:
        lat, lon, h = self.origin.to_geodetic(position_ned_m)
        fdm = self._fdm
        fdm.set_property_value("ic/lat-geod-rad", lat)
        fdm.set_property_value("ic/long-gc-rad", lon)
        fdm.set_property_value("ic/h-sl-ft", h / FT_M)

    def trim(
        self,
        mach: float,
        altitude_m: float,
        heading_rad: float = 0.0,
        position_ned: ArrayLike | None = None,
    ) -> TrimResult:
        """Trim in straight and level flight with JSBSim's full trim.

        Parameters
        ----------
        mach : float
            Mach number (0.1..0.95).
        altitude_m : float
            Altitude above sea level, m.
        heading_rad : float
            True heading psi, rad.
        position_ned : array_like, shape (2,) or (3,), optional
            North/east position in E, m (default the origin). A third (down) component must
            equal ``-(altitude_m - origin.alt_m)`` within 1 mm.

        Returns
        -------
        TrimResult
            Trimmed condition, commands and residual accelerations. The trimmed commands
            are moved into the per-channel commands, so the aircraft continues from the
            trim when stepped.

        Raises
        ------
        TrimError
            When JSBSim's trim fails (message carries the condition).
        """
        mach = _finite(mach, "mach")
        altitude_m = _finite(altitude_m, "altitude_m")
        heading_rad = _finite(heading_rad, "heading_rad")
        if not 0.1 <= mach <= 0.95:
            raise FdmError(f"mach must be in [0.1, 0.95], got {mach}")
        if not -300.0 <= altitude_m <= 15000.0:
            raise FdmError(f"altitude_m must be in [-300, 15000], got {altitude_m}")
        z = -(altitude_m - self.origin.alt_m)
        pos = np.array([0.0, 0.0, z])
        if position_ned is not None:
            p = np.asarray(position_ned, dtype=np.float64).reshape(-1)
            if p.shape not in ((2,), (3,)) or not np.all(np.isfinite(p)):
                raise FdmError(f"position_ned must be 2 or 3 finite numbers, got {position_ned!r}")
            if p.shape == (3,) and abs(p[2] - z) > 1e-3:
                raise FdmError(
                    f"position_ned down component {p[2]} disagrees with altitude_m "
                    f"{altitude_m} (expected {z})"
                )
            pos[:2] = p[:2]
        fdm = self._fdm
        for spec in self._specs.values():
            for prop in spec.cmd:
                fdm.set_property_value(prop, 0.0)
            self._commands[spec.name] = 0.0
        for prop in _TRIM_ONLY[self.name]:
            fdm.set_property_value(prop, 0.0)
        self._set_ic_position(pos)
        fdm.set_property_value("ic/mach", mach)
        fdm.set_property_value("ic/psi-true-rad", heading_rad)
        fdm.set_property_value("ic/phi-rad", 0.0)
        fdm.set_property_value("ic/beta-rad", 0.0)
        fdm.set_property_value("ic/gamma-rad", 0.0)
        for ax in ("p", "q", "r"):
            fdm.set_property_value(f"ic/{ax}-rad_sec", 0.0)
        fdm.set_property_value("propulsion/set-running", -1)
        fdm.run_ic()
        try:
            fdm.do_trim(1)
        except Exception as exc:  # JSBSim raises its own TrimFailureException
            raise TrimError(
                f"{self.name}: JSBSim trim failed at Mach {mach}, {altitude_m} m, "
                f"heading {heading_rad} rad: {exc}"
            ) from None
        self._move_trim_into_channels()
        # Evaluate the derivatives at the trimmed state without advancing time.
        fdm.suspend_integration()
        fdm.run()
        fdm.resume_integration()
        st = self.state()
        res = np.asarray(st.accel_body_mps2, dtype=np.float64).copy()
        result = TrimResult(
            aircraft=self.name,
            mach=float(st.mach),
            altitude_m=st.altitude_m,
            heading_rad=st.psi_rad,
            V_mps=st.V_mps,
            alpha_rad=st.alpha_rad,
            beta_rad=st.beta_rad,
            theta_rad=st.theta_rad,
            phi_rad=st.phi_rad,
            controls=dict(self._commands),
            residual_accel_mps2=res,
            residual_g=float(np.linalg.norm(res) / G0_MPS2),
            residual_rate_rps2=np.asarray(st.angular_accel_body_rps2).copy(),
            state=st,
        )
        self.trim_result = result
        return result

    def _move_trim_into_channels(self) -> None:
        fdm = self._fdm
        totals = {
            s.name: fdm.get_property_value(s.total if s.total else s.cmd[0])
            for s in self._specs.values()
        }
        for prop in _TRIM_ONLY[self.name]:
            fdm.set_property_value(prop, 0.0)
        for name, v in totals.items():
            for prop in self._specs[name].cmd:
                fdm.set_property_value(prop, v)
            self._commands[name] = float(v)

    # -- derivatives and linearization (for the LQR designs, thesis eq 31) ----------------
    def derivatives(
        self,
        x: ArrayLike,
        controls: Mapping[str, float],
        wind_ned_mps: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Time derivative of the thesis eq 2 state at a given state and control.

        Parameters
        ----------
        x : array_like, shape (12,)
            ``[V, alpha, beta, p, q, r, psi, theta, phi, x, y, z]`` (m/s, rad, rad/s, m; E).
        controls : mapping
            Normalized commands by name; missing names keep their current command. The
            actuators are taken as settled (position = command) and the engine spool as
            steady (JSBSim trim semantics), so throttle acts through its static thrust map.
        wind_ned_mps : array_like, shape (3,), optional
            Steady wind (air-mass velocity, NED, m/s) to evaluate the forces in; default
            still air. ``V, alpha, beta`` of ``x`` and of the result are then the
            earth-relative ones (what the guided-mode model uses), the aerodynamics sees
            the air-relative velocity: the derivative with respect to this argument is the
            gust input matrix of the linear model (:mod:`sitl.autopilot_uav`).

        Returns
        -------
        ndarray, shape (12,)
            ``d/dt`` of the same vector (m/s^2, rad/s, rad/s^2, rad/s, m/s).

        Notes
        -----
        This re-initializes the JSBSim state: call :meth:`trim` again before stepping, or
        use a separate :class:`Aircraft` for linearization. Steady wind, turbulence and wake
        are zeroed during the evaluation (``wind_ned_mps`` set, when given) and restored
        afterwards. JSBSim's initialization does not run its wind model, so a wind is
        applied by one more model pass with the integration suspended (time, position and
        velocities unchanged; forces re-evaluated).
        """
        xs = np.asarray(x, dtype=np.float64).reshape(-1)
        if xs.shape != (12,) or not np.all(np.isfinite(xs)):
            raise FdmError(f"x must be 12 finite numbers (thesis eq 2), got {x!r}")
        wind: NDArray[np.float64] | None = None
        if wind_ned_mps is not None:
            wind = np.asarray(wind_ned_mps, dtype=np.float64).reshape(-1)
            if wind.shape != (3,) or not np.all(np.isfinite(wind)):
                raise FdmError(f"wind_ned_mps must be 3 finite numbers, got {wind_ned_mps!r}")
        V, alpha, beta, p, q, r, psi, theta, phi = xs[:9]
        if V <= 1.0:
            raise FdmError(f"airspeed V must be > 1 m/s, got {V}")
        fdm = self._fdm
        saved = {
            prop: fdm.get_property_value(prop)
            for prop in (
                "atmosphere/wind-north-fps",
                "atmosphere/wind-east-fps",
                "atmosphere/wind-down-fps",
                "atmosphere/turb-type",
                *(f"aero/wake/{k}" for k in WAKE_COEFFICIENTS),
            )
        }
        for prop in saved:
            fdm.set_property_value(prop, 0.0)
        self.set_controls(controls)
        self._set_ic_position(xs[9:12])
        fdm.set_property_value("ic/psi-true-rad", psi)
        fdm.set_property_value("ic/theta-rad", theta)
        fdm.set_property_value("ic/phi-rad", phi)
        ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
        fdm.set_property_value("ic/u-fps", V * ca * cb / FT_M)
        fdm.set_property_value("ic/v-fps", V * sb / FT_M)
        fdm.set_property_value("ic/w-fps", V * sa * cb / FT_M)
        fdm.set_property_value("ic/p-rad_sec", p)
        fdm.set_property_value("ic/q-rad_sec", q)
        fdm.set_property_value("ic/r-rad_sec", r)
        fdm.set_trim_status(True)
        try:
            fdm.run_ic()
            if wind is not None:
                fdm.set_trim_status(False)
                for k, ax in enumerate(("north", "east", "down")):
                    fdm.set_property_value(f"atmosphere/wind-{ax}-fps", wind[k] / FT_M)
                fdm.suspend_integration()
                try:
                    fdm.run()
                finally:
                    fdm.resume_integration()
        finally:
            fdm.set_trim_status(False)
            for prop, v in saved.items():
                fdm.set_property_value(prop, v)
        st = self.state()
        u, v, w = st.velocity_body_mps
        ud, vd, wd = st.accel_body_mps2
        Vm = math.sqrt(u * u + v * v + w * w)
        Vd = (u * ud + v * vd + w * wd) / Vm
        uw2 = u * u + w * w
        alpha_d = (u * wd - w * ud) / uw2
        beta_d = (vd * Vm - v * Vd) / (Vm * math.sqrt(uw2))
        psi_d, theta_d, phi_d = (
            self.get(f"velocities/{a}dot-rad_sec") for a in ("psi", "theta", "phi")
        )
        return np.array(
            [
                Vd,
                alpha_d,
                beta_d,
                *st.angular_accel_body_rps2,
                psi_d,
                theta_d,
                phi_d,
                *st.velocity_ned_mps,
            ]
        )

    def linearize(
        self,
        trim: TrimResult | None = None,
        eps_x: ArrayLike | None = None,
        eps_u: float = 1e-3,
    ) -> Linearization:
        """Central-difference A, B of the thesis eq 2 state about a trim (thesis eq 31).

        Parameters
        ----------
        trim : TrimResult, optional
            Trim point (default: the last :meth:`trim`). The aircraft is re-trimmed at the
            same condition afterwards, so it can be stepped from the trim again.
        eps_x : array_like, shape (12,), optional
            State perturbations (default 0.1 m/s, 1e-4 rad, 1e-4 rad/s, 1 m).
        eps_u : float
            Control perturbation, normalized units. One-sided controls at 0 are
            differenced forward (they cannot go negative).

        Returns
        -------
        Linearization
        """
        tr = trim if trim is not None else self.trim_result
        if tr is None:
            raise FdmError("linearize needs a trim: call trim() first")
        x0 = tr.state.thesis_vector()
        names = self.control_names
        u0 = np.array([tr.controls[n] for n in names])
        ex = (
            np.array([0.1] + [1e-4] * 8 + [1.0] * 3)
            if eps_x is None
            else np.asarray(eps_x, dtype=np.float64).reshape(12)
        )
        base = dict(zip(names, u0, strict=True))
        A = np.zeros((12, 12))
        for i in range(12):
            dx = np.zeros(12)
            dx[i] = ex[i]
            A[:, i] = (self.derivatives(x0 + dx, base) - self.derivatives(x0 - dx, base)) / (
                2 * ex[i]
            )
        B = np.zeros((12, len(names)))
        for j, n in enumerate(names):
            lo, hi = self.control_range(n)
            up = dict(base, **{n: min(u0[j] + eps_u, hi)})
            dn = dict(base, **{n: max(u0[j] - eps_u, lo)})
            B[:, j] = (self.derivatives(x0, up) - self.derivatives(x0, dn)) / (up[n] - dn[n])
        self.trim(tr.mach, tr.altitude_m, tr.heading_rad, tr.state.position_ned_m[:2])
        return Linearization(A=A, B=B, x0=x0, u0=u0, control_names=names)
