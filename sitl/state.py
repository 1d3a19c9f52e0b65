"""Aircraft state in SI units and the NED earth frame E (thesis eq 2).

An :class:`AircraftState` is a frozen snapshot taken by :meth:`sitl.fdm.Aircraft.state` after a
simulation step. It carries the thesis state vector (eq 2: V, alpha, beta, p, q, r, psi,
theta, phi, x, y, z) plus what sensor models and autopilots need (NED velocity, body
accelerations, specific force, wind, air data, effector positions). Everything is SI:
metres, seconds, radians, kilograms; positions are local NED relative to the scenario origin.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from vision.geometry import rotation_from_euler, transform_from_pose

__all__ = ["THESIS_STATE_NAMES", "AircraftState", "FlightState"]

#: Names of the thesis eq 2 state vector, in order.
THESIS_STATE_NAMES = ("V", "alpha", "beta", "p", "q", "r", "psi", "theta", "phi", "x", "y", "z")


class FlightState(NamedTuple):
    """The flight variables an autopilot reads, as Python floats (SI, E; see
    :class:`AircraftState` for their meaning).

    :meth:`sitl.fdm.Aircraft.flight_state` reads them without building the
    :class:`AircraftState` (no arrays, no dictionaries: the 60 Hz / 30 Hz autopilot laws make
    no numpy call for their input); :meth:`AircraftState.flight_state` gives the same values
    from a snapshot.
    """

    V_mps: float
    alpha_rad: float
    beta_rad: float
    p_rps: float
    q_rps: float
    r_rps: float
    psi_rad: float
    theta_rad: float
    phi_rad: float
    x_m: float  # position_ned_m
    y_m: float
    z_m: float
    v_north_mps: float  # velocity_ned_mps
    v_east_mps: float
    v_down_mps: float
    u_mps: float  # velocity_body_mps
    v_mps: float
    w_mps: float


@dataclass(slots=True)
class AircraftState:
    """Snapshot of one aircraft, SI units, NED earth frame E.

    A plain (non-frozen) slotted dataclass because one is built every 1/120 s per aircraft
    and frozen construction costs several microseconds; treat it as read-only.

    Attributes
    ----------
    name : str
        Aircraft model name (``"ICE101"``, ``"KC135"``).
    t_s : float
        Simulation time, s.
    V_mps, alpha_rad, beta_rad : float
        True airspeed (m/s), angle of attack and sideslip (rad), relative to the air mass
        (wind and turbulence included): the stability-axis triple of thesis eq 2.
    p_rps, q_rps, r_rps : float
        Body angular velocity relative to the earth, rad/s, body axes (x fwd, y right, z down).
    psi_rad, theta_rad, phi_rad : float
        Euler angles (3-2-1) of the body relative to NED, rad; psi in [-pi, pi].
    position_ned_m : ndarray, shape (3,)
        CG position in E (local NED at the scenario origin), m. ``z = -(h - h_origin)``.
    velocity_ned_mps : ndarray, shape (3,)
        CG velocity relative to the earth, NED components, m/s.
    velocity_body_mps : ndarray, shape (3,)
        The same velocity in body axes (u, v, w), m/s.
    accel_body_mps2 : ndarray, shape (3,)
        Time derivative of the body-axis velocity (udot, vdot, wdot), m/s^2.
    specific_force_body_mps2 : ndarray, shape (3,)
        Non-gravitational force per unit mass at the CG, body axes, m/s^2 (what an ideal
        accelerometer at the CG reads; about (0, 0, -9.8) in level flight).
    angular_accel_body_rps2 : ndarray, shape (3,)
        (pdot, qdot, rdot), rad/s^2.
    wind_ned_mps : ndarray, shape (3,)
        Total wind at the aircraft (steady + turbulence + wake), NED, m/s (air-mass velocity).
    mach, qbar_pa, altitude_m : float
        Mach number, dynamic pressure (Pa), altitude above sea level (m).
    rho_kgm3 : float
        Air density at the aircraft, kg/m^3.
    lat_rad, lon_rad : float
        Geodetic latitude and longitude, rad.
    mass_kg : float
        Current mass, kg.
    commands : Mapping[str, float]
        Last normalized control commands, by control name (see ``Aircraft.control_names``).
    effectors : Mapping[str, float]
        Actuator outputs by control name: rad for surfaces, 0..1 for ``throttle``.
    """

    name: str
    t_s: float
    V_mps: float
    alpha_rad: float
    beta_rad: float
    p_rps: float
    q_rps: float
    r_rps: float
    psi_rad: float
    theta_rad: float
    phi_rad: float
    position_ned_m: NDArray[np.float64]
    velocity_ned_mps: NDArray[np.float64]
    velocity_body_mps: NDArray[np.float64]
    accel_body_mps2: NDArray[np.float64]
    specific_force_body_mps2: NDArray[np.float64]
    angular_accel_body_rps2: NDArray[np.float64]
    wind_ned_mps: NDArray[np.float64]
    mach: float
    qbar_pa: float
    altitude_m: float
    rho_kgm3: float
    lat_rad: float
    lon_rad: float
    mass_kg: float
    commands: Mapping[str, float] = field(default_factory=dict)
    effectors: Mapping[str, float] = field(default_factory=dict)

    # Thesis eq 2 short names (read-only aliases of the unit-suffixed fields).
    @property
    def V(self) -> float:
        """True airspeed V, m/s (thesis eq 2)."""
        return self.V_mps

    @property
    def alpha(self) -> float:
        """Angle of attack, rad."""
        return self.alpha_rad

    @property
    def beta(self) -> float:
        """Sideslip, rad."""
        return self.beta_rad

    @property
    def p(self) -> float:
        """Roll rate, rad/s."""
        return self.p_rps

    @property
    def q(self) -> float:
        """Pitch rate, rad/s."""
        return self.q_rps

    @property
    def r(self) -> float:
        """Yaw rate, rad/s."""
        return self.r_rps

    @property
    def psi(self) -> float:
        """Yaw, rad."""
        return self.psi_rad

    @property
    def theta(self) -> float:
        """Pitch, rad."""
        return self.theta_rad

    @property
    def phi(self) -> float:
        """Roll, rad."""
        return self.phi_rad

    @property
    def position_e(self) -> NDArray[np.float64]:
        """CG position in E, shape (3,), m (alias of ``position_ned_m``)."""
        return self.position_ned_m

    @property
    def velocity_e(self) -> NDArray[np.float64]:
        """CG velocity in E, shape (3,), m/s (alias of ``velocity_ned_mps``)."""
        return self.velocity_ned_mps

    @property
    def x_m(self) -> float:
        """North position in E, m."""
        return float(self.position_ned_m[0])

    @property
    def y_m(self) -> float:
        """East position in E, m."""
        return float(self.position_ned_m[1])

    @property
    def z_m(self) -> float:
        """Down position in E, m."""
        return float(self.position_ned_m[2])

    def flight_state(self) -> FlightState:
        """The autopilots' inputs from this snapshot, as Python floats (:class:`FlightState`)."""
        return FlightState(
            *(getattr(self, name) for name in FlightState._fields[:9]),  # V .. phi: the same
            *self.position_ned_m.tolist(),
            *self.velocity_ned_mps.tolist(),
            *self.velocity_body_mps.tolist(),
        )

    def thesis_vector(self) -> NDArray[np.float64]:
        """The thesis eq 2 state vector.

        Returns
        -------
        ndarray, shape (12,)
            ``[V, alpha, beta, p, q, r, psi, theta, phi, x, y, z]`` (m/s, rad, rad/s, m),
            order :data:`THESIS_STATE_NAMES`.
        """
        return np.array(
            [
                self.V_mps,
                self.alpha_rad,
                self.beta_rad,
                self.p_rps,
                self.q_rps,
                self.r_rps,
                self.psi_rad,
                self.theta_rad,
                self.phi_rad,
                *self.position_ned_m,
            ]
        )

    def R_e_b(self) -> NDArray[np.float64]:
        """Rotation body -> NED, shape (3, 3) (``v_e = R_e_b @ v_b``)."""
        return rotation_from_euler(self.psi_rad, self.theta_rad, self.phi_rad)

    def E_T_B(self) -> NDArray[np.float64]:
        """Homogeneous transform body -> E (4x4), thesis ``^E T_U`` / ``^E T_T``."""
        return transform_from_pose(self.position_ned_m, self.psi_rad, self.theta_rad, self.phi_rad)
