"""The tanker's datalink: MAVLink 2 system 2 broadcasting its state (``DESIGN.md``).

The KC-135 is a separate MAVLink system on the link the companion listens to. It sends
HEARTBEAT (fixed wing, generic autopilot), ATTITUDE, GLOBAL_POSITION_INT and
LOCAL_POSITION_NED, each at its own rate, stamped with simulation time. It takes no
commands.

Noise. The tanker's reported position carries its own GPS error. With
``common_gps_error`` set to the UAV's current GPS error (``MavlinkVehicle.gps_error_ned_m``)
and the default :data:`sitl.sensors.GPS_RELATIVE` profile, the reported position is
``truth + e_uav + e_rel``: the tanker-minus-UAV difference then has exactly the
differential-GPS error of thesis 2.12.2.2 (common-mode errors cancel), while each absolute
position looks like a single receiver's. Attitude and rates get white noise of a
navigation-grade INS (:class:`TankerConfig`: 0.1 deg and 0.2 deg/s by default, far
below the Table 12 figures of the UAV's sensors).

The datalink can share the vehicle's transport (one link, two systems; the vehicle is the
only reader) or own one; with ``drain_input`` it reads and discards whatever arrives on
its own transport, with a log line.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sitl.image_tx import pack
from sitl.mavlink_vehicle import (
    MavlinkVehicleError,
    Measurement,
    NoiseModel,
    RateLimitedLog,
    StreamScheduler,
    Transport,
    attitude_msg,
    global_position_int_msg,
    heartbeat_msg,
    local_position_ned_msg,
    measure,
)
from sitl.mavlink_vehicle.telemetry import FloatArray
from sitl.sensors import GPS_RELATIVE, INS_EXTRA_VARIANCE, TABLE12_VARIANCE, GpsNoiseConfig
from sitl.state import AircraftState
from sitl.tlog import TlogWriter, TruthLog

__all__ = ["TANKER_RATES_HZ", "MavlinkTanker", "TankerConfig"]

log = logging.getLogger(__name__)

#: Default rates of the tanker's streams, Hz.
TANKER_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 10.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
}


@dataclass
class TankerConfig:
    """Identity, rates and noise of the tanker datalink.

    Attributes
    ----------
    sysid, compid : int
        The tanker's MAVLink identity (system 2, component 1).
    rates_hz : dict
        Stream rates by message name (keys of :data:`TANKER_RATES_HZ`), Hz; 0 is off.
    noise : bool
        Add sensor noise to what is sent.
    gps : GpsNoiseConfig
        Profile of the tanker's own GPS error (added to ``common_gps_error``).
    seed : int
        Seed of the noise.
    attitude_sigma_rad, rate_sigma_rps : float
        White noise on the broadcast Euler angles and body rates. The thesis' tanker data
        are "pre-filtered for noise reduction" (2.12.3) and come from a navigation-grade
        INS, so they are far below the receiver's Table 12 figures (2.6 deg, which over
        the 27 m lever to the refueling window would be 1.2 m of noise): 0.1 deg and
        0.2 deg/s by default.
    drain_input : bool
        Read and discard input on the transport (only when the datalink owns it).
    """

    sysid: int = 2
    compid: int = mavlink2.MAV_COMP_ID_AUTOPILOT1
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(TANKER_RATES_HZ))
    noise: bool = True
    gps: GpsNoiseConfig = GPS_RELATIVE
    seed: int = 1
    attitude_sigma_rad: float = math.radians(0.1)
    rate_sigma_rps: float = math.radians(0.2)
    drain_input: bool = False

    def __post_init__(self) -> None:
        for name in ("sysid", "compid"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
                raise MavlinkVehicleError(f"tanker {name} must be an integer 1..255; got {v!r}")
        unknown = set(self.rates_hz) - set(TANKER_RATES_HZ)
        if unknown:
            raise MavlinkVehicleError(
                f"tanker rates_hz has unknown streams {sorted(unknown)}; "
                f"known: {sorted(TANKER_RATES_HZ)}"
            )


class MavlinkTanker:
    """The tanker datalink on a transport.

    Parameters
    ----------
    transport : Transport
        Usually the vehicle's (same link).
    tanker : callable () -> AircraftState
        Current true state of the tanker.
    clock : callable () -> float
        Simulation time, s.
    config : TankerConfig, optional
    common_gps_error : callable () -> ndarray (3,), optional
        GPS error (metres NED) shared with the UAV's receiver (see the module docstring).
    tlog, truth : optional
        Recorders (every packet sent; the true state at each measurement).
    """

    def __init__(
        self,
        transport: Transport,
        tanker: Callable[[], AircraftState],
        clock: Callable[[], float],
        config: TankerConfig | None = None,
        common_gps_error: Callable[[], FloatArray] | None = None,
        tlog: TlogWriter | None = None,
        truth: TruthLog | None = None,
    ) -> None:
        self.config = cfg = config if config is not None else TankerConfig()
        self.transport = transport
        self._tanker = tanker
        self._clock = clock
        self._common = common_gps_error
        self.tlog = tlog
        self.truth = truth
        self.mav = mavlink2.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.streams = StreamScheduler({**dict.fromkeys(TANKER_RATES_HZ, 0.0), **cfg.rates_hz})
        variance = dict(TABLE12_VARIANCE | INS_EXTRA_VARIANCE)
        variance.update(dict.fromkeys(("psi", "theta", "phi"), cfg.attitude_sigma_rad**2))
        variance.update(dict.fromkeys(("p", "q", "r"), cfg.rate_sigma_rps**2))
        self._noise = NoiseModel(cfg.noise, cfg.gps, cfg.seed, variance)
        self._meas: Measurement | None = None
        self._meas_state: AircraftState | None = None
        self._warn = RateLimitedLog(log)
        self.ignored = self._warn.counts

    def _measurement(self) -> Measurement:
        state = self._tanker()
        if self._meas is None or state is not self._meas_state or self._meas.t_s != state.t_s:
            err = self._noise.gps_error(state.t_s)
            if self._common is not None:
                err = err + np.asarray(self._common(), dtype=np.float64).reshape(3)
            self._meas = measure(state, self._noise.white, err)
            self._meas_state = state
            if self.truth is not None:
                self.truth.record(
                    self._clock(),
                    "tanker",
                    state,
                    measured={
                        "position_ned_m": self._meas.position_ned_m,
                        "euler_rad": [self._meas.phi_rad, self._meas.theta_rad, self._meas.psi_rad],
                        "gps_error_ned_m": err,
                    },
                )
        return self._meas

    def build(self, name: str) -> mavlink2.MAVLink_message:
        """The stream message ``name`` for the current tanker state."""
        if name == "HEARTBEAT":
            return heartbeat_msg(armed=True, guided=False)
        m = self._measurement()
        if name == "ATTITUDE":
            return attitude_msg(m)
        if name == "GLOBAL_POSITION_INT":
            return global_position_int_msg(m)
        if name == "LOCAL_POSITION_NED":
            return local_position_ned_msg(m)
        raise MavlinkVehicleError(f"no tanker stream {name!r}; known: {sorted(TANKER_RATES_HZ)}")

    def service(self, timeout_s: float = 0.0) -> int:
        """Send the streams due at the current simulation time; returns how many.

        With ``drain_input`` it first reads (up to ``timeout_s``) and discards input.
        """
        if self.config.drain_input:
            for key, data in self.transport.receive(timeout_s):
                self._warn.warning(
                    "input", "tanker datalink: %d bytes from %s ignored (it takes no input)",
                    len(data), key,
                )  # fmt: skip
        t = self._clock()
        msgs = [self.build(name) for name in self.streams.due(t)]
        if msgs:
            packets = [pack(self.mav, m) for m in msgs]
            if self.tlog is not None:
                for p in packets:
                    self.tlog.write(p, t)
            self.transport.send(packets)
        return len(msgs)
