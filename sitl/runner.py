"""One SITL run built from a scenario: world, autopilots, camera, MAVLink link, recorders.

:class:`SitlRun` wires the parts of the simulator together (``DESIGN.md``, SITL):

* :class:`sitl.world.World` at the scenario's flight condition, seed, Dryden turbulence and
  tanker wake; the KC-135 under :class:`sitl.autopilot_tanker.TankerAutopilot`, the ICE-101
  under the guided mode of :mod:`sitl.autopilot_uav` (which holds formation until the
  companion streams setpoints). Without a tanker (``tanker = false``, the collision
  scenario) the guided autopilot holds formation on a *virtual lead*: a point 100 m ahead
  of the UAV flying its trim velocity, so the UAV flies straight and level; the world's
  KC-135 (the world always has one) is parked 3 km above the UAV, not rendered and not on
  the link.
* intruders on 4-D waypoints: a straight, level, constant-speed track that the ICE-101 can
  trim at is flown by a JSBSim ICE-101 under guided mode following the track
  (:class:`WaypointAutopilot`, setpoints at 10 Hz); any other track (turns, climbs, or a
  speed the model cannot trim at, e.g. the shipped collision intruder at 60 m/s) is flown
  *kinematically* along the piecewise-linear track (:class:`WaypointTrack`). The mode is in
  :attr:`Intruder.mode` and in the truth log;
* balloons as static :class:`sitl.render.SceneObject` spheres;
* the camera: pose ``C_T_E = C_T_U (E_T_U)^-1`` from the UAV's true state and the
  scenario's mount, :class:`sitl.render.Renderer` with the scenario's intrinsics and image
  options (terrain at ``world.terrain_altitude_m``, or at sea level when not given);
* the link: :class:`sitl.mavlink_vehicle.MavlinkVehicle` (system 1) and
  :class:`sitl.mavlink_tanker.MavlinkTanker` (system 2) on one UDP (or TCP) transport;
* the recorders in ``out_dir``: ``run.tlog`` (all MAVLink traffic), ``truth.jsonl`` (true
  states beside the measurements, and per frame the true ``C_T_T``, the feature pixels with
  visibility, ``P_BR`` of eq 1, and every other object's pose in C) and optionally
  ``video.avi``.

Each iteration services the link (telemetry due at the current simulation time), renders
and sends a frame when the camera is due, then steps the world by 1/120 s. In lockstep mode
the run waits after each frame (bounded, ``lockstep_timeout_s`` of wall time) for a
setpoint stamped with that frame's ``time_boot_ms``; in real-time mode it is paced to the
wall clock times ``speed`` (:class:`sitl.clock.Pacer`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

import aircraft
from sitl.autopilot_tanker import tanker_autopilot_for
from sitl.autopilot_uav import UavGuidedAutopilot, guided_autopilot_for
from sitl.bench.guided import RECEPTACLE_U
from sitl.clock import Pacer
from sitl.fdm import DT_S, FdmError
from sitl.mavlink_tanker import MavlinkTanker, TankerConfig
from sitl.mavlink_vehicle import (
    MavlinkVehicle,
    TcpTransport,
    Transport,
    UdpTransport,
    VehicleConfig,
    VehicleProviders,
)
from sitl.mesh import Mesh, load_obj
from sitl.render import Frame, Renderer, RenderOptions, SceneObject
from sitl.scenario import IntruderConfig, Scenario
from sitl.sensors import GPS_ABSOLUTE, GPS_RELATIVE
from sitl.setpoints import Setpoint, TankerPose
from sitl.state import AircraftState
from sitl.tlog import TlogWriter, TruthLog, VideoLog
from sitl.viewpoints import boom_object
from sitl.world import Vehicle, World, WorldConfig, seed_for
from vision.camera import PinholeCamera, camera_mount
from vision.geometry import (
    FloatArray,
    P_BR_indirect,
    invert_transform,
    make_transform,
    rotation_z,
    transform_from_pose,
)

__all__ = [
    "Intruder",
    "RunOptions",
    "RunStatus",
    "RunnerError",
    "SitlRun",
    "WaypointAutopilot",
    "WaypointTrack",
]

#: Without a tanker the world's KC-135 is parked this far above the UAV, m.
PARKED_TANKER_ABOVE_M = 3000.0
#: Distance of the virtual lead ahead of the aircraft it guides, m.
VIRTUAL_LEAD_AHEAD_M = 100.0
#: Guided-mode setpoint period of the waypoint autopilot, world steps (10 Hz).
WAYPOINT_SETPOINT_STEPS = 12


class RunnerError(ValueError):
    """Bad run options (the message names the option and its value)."""


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario.

    Attributes
    ----------
    lockstep : bool
        Wait after every frame for the companion's setpoint stamped with its time.
    speed : float
        Real-time mode: simulated seconds per wall second (``inf``: unpaced).
    duration_s : float, s, optional
        Simulated duration (default: the scenario's ``world.duration_s``).
    out_dir : Path, optional
        Directory for ``run.tlog``, ``truth.jsonl`` (and ``video.avi``); None records nothing.
    transport : {"udp", "tcp"}
    host, port : str, int
        Where the autopilot link listens (port 0: any free port).
    remote : (host, port), optional
        UDP only: also send to this address (a companion listening with ``udpin``).
    lockstep_timeout_s : float, s
        Bound of the wall-clock wait for each frame's setpoint.
    video : bool
        Also write the frames to ``out_dir/video.avi``.
    camera_rate_hz : float, Hz, optional
        Override the scenario's camera rate.
    """

    lockstep: bool = False
    speed: float = 1.0
    duration_s: float | None = None
    out_dir: Path | None = None
    transport: str = "udp"
    host: str = "127.0.0.1"
    port: int = 14550
    remote: tuple[str, int] | None = None
    lockstep_timeout_s: float = 0.5
    video: bool = False
    camera_rate_hz: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.speed, bool) or not (
            isinstance(self.speed, int | float) and self.speed > 0.0
        ):
            raise RunnerError(f"speed = {self.speed!r}: must be a positive number")
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s > 0.0
        ):
            raise RunnerError(f"duration_s = {self.duration_s!r}: must be > 0")
        if self.transport not in ("udp", "tcp"):
            raise RunnerError(f"transport = {self.transport!r}: must be 'udp' or 'tcp'")
        if isinstance(self.port, bool) or not (
            isinstance(self.port, int) and 0 <= self.port <= 65535
        ):
            raise RunnerError(f"port = {self.port!r}: must be an integer in 0..65535")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s >= 0.0):
            raise RunnerError(f"lockstep_timeout_s = {self.lockstep_timeout_s!r}: must be >= 0")
        if self.camera_rate_hz is not None and not (0.0 < self.camera_rate_hz <= 120.0):
            raise RunnerError(f"camera_rate_hz = {self.camera_rate_hz!r}: must be in (0, 120]")
        if self.remote is not None and self.transport != "udp":
            raise RunnerError(f"remote = {self.remote!r}: only with the udp transport")


@dataclass(frozen=True)
class RunStatus:
    """Progress of a run (what the one-line display shows).

    Attributes
    ----------
    t_s : float, s
        Simulation time.
    wall_s : float, s
        Wall time since the start.
    realtime_factor : float
        Simulated seconds per wall second.
    range_to_tanker_m : float or None, m
        Distance UAV CG to tanker CG (None without a tanker).
    frames, setpoints, lockstep_timeouts : int
        Frames sent, setpoints accepted, lockstep waits that timed out.
    """

    t_s: float
    wall_s: float
    realtime_factor: float
    range_to_tanker_m: float | None
    frames: int
    setpoints: int
    lockstep_timeouts: int

    def line(self) -> str:
        """The one-line progress display."""
        rng = "   -   " if self.range_to_tanker_m is None else f"{self.range_to_tanker_m:7.1f}"
        return (
            f"t {self.t_s:8.2f} s | x{self.realtime_factor:6.2f} real time | "
            f"range {rng} m | frames {self.frames:6d} | setpoints {self.setpoints:6d} | "
            f"timeouts {self.lockstep_timeouts}"
        )


class WaypointTrack:
    """Piecewise-linear 4-D track through waypoints ``[t_s, x_m, y_m, z_m]`` (NED, E).

    Before the first waypoint the first leg is extrapolated backwards, after the last the
    last leg forwards (constant velocity).

    Parameters
    ----------
    waypoints : array_like, shape (K, 4), K >= 2, strictly increasing times
    """

    def __init__(self, waypoints: ArrayLike) -> None:
        w = np.asarray(waypoints, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 4 or len(w) < 2 or not np.all(np.isfinite(w)):
            raise RunnerError(f"waypoints = {w.tolist()}: need (K >= 2, 4) finite numbers")
        if not np.all(np.diff(w[:, 0]) > 0):
            raise RunnerError(f"waypoint times = {w[:, 0].tolist()}: must increase")
        self.times = w[:, 0].copy()
        self.points = w[:, 1:].copy()
        self.leg_velocities = np.diff(self.points, axis=0) / np.diff(self.times)[:, None]

    def at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Position (3,) m and velocity (3,) m/s at time ``t`` (s), ERF."""
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        v = self.leg_velocities[k]
        return self.points[k] + v * (t - self.times[k]), v.copy()

    def is_straight_level(self, tol: float = 0.02) -> bool:
        """One velocity on every leg (within ``tol`` of the speed) and no climb."""
        v0 = self.leg_velocities[0]
        speed = float(np.linalg.norm(v0))
        if speed <= 0.0:
            return False
        same = np.linalg.norm(self.leg_velocities - v0, axis=1) <= tol * speed
        return bool(np.all(same) and abs(v0[2]) <= tol * speed)


def _lead(p: FloatArray, v: FloatArray) -> TankerPose:
    """A virtual lead ``VIRTUAL_LEAD_AHEAD_M`` ahead of ``p`` along ``v`` (level, no roll)."""
    speed = float(np.linalg.norm(v))
    ahead = v / speed * VIRTUAL_LEAD_AHEAD_M if speed > 0 else np.zeros(3)
    return TankerPose(p + ahead, v, math.atan2(v[1], v[0]), 0.0, 0.0)


class WaypointAutopilot:
    """Guided mode following a :class:`WaypointTrack` (an intruder's autopilot).

    Every ``period_steps`` updates it submits the track's position and velocity as a
    setpoint to the guided autopilot (whose formation reference is the virtual lead on the
    track), then returns the guided autopilot's commands.
    """

    def __init__(
        self,
        guided: UavGuidedAutopilot,
        track: WaypointTrack,
        period_steps: int = WAYPOINT_SETPOINT_STEPS,
    ) -> None:
        self.guided = guided
        self.track = track
        self.period_steps = period_steps
        self._calls = 0

    def held_commands(self, t: float) -> dict[str, float] | None:
        """The guided autopilot's held commands on a step without a new setpoint, or None
        (:class:`sitl.world.HoldingAutopilot`; a non-None return counts as a call)."""
        hold = getattr(self.guided, "held_commands", None)
        if hold is None or self._calls % self.period_steps == 0:
            return None
        cmd: dict[str, float] | None = hold(t)
        if cmd is not None:
            self._calls += 1
        return cmd

    def update(self, t: float, state: AircraftState) -> dict[str, float]:
        """Commands for the step starting at ``t`` (s)."""
        if self._calls % self.period_steps == 0:
            p, v = self.track.at(t)
            self.guided.submit(Setpoint(t, p, v, np.zeros(3)))
        self._calls += 1
        return self.guided.update(t, state)


class NavigationAutopilot:
    """The UAV autopilot flying on its own navigation solution, as a real one does.

    A real autopilot closes its guidance loops on its GPS/INS estimate, not on the truth,
    so the GPS error it reports is also the error of where it flies; a companion that
    commands setpoints relative to the tanker's broadcast position (which carries the
    common-mode part of the same GPS error) then cancels it. This adapter hands the guided
    autopilot the true state shifted by the navigation error: the vehicle's reported GPS
    error low-passed with ``tau_s`` (GPS/INS fusion keeps the slow drift and jumps and
    smooths the white part). Everything else is delegated unchanged.
    """

    def __init__(
        self, inner: UavGuidedAutopilot, gps_error: Callable[[], FloatArray], tau_s: float = 2.0
    ) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0):
            raise RunnerError(f"navigation filter tau_s must be > 0; got {tau_s}")
        self.inner = inner
        self._gps_error = gps_error
        self._tau_s = tau_s
        self._error: FloatArray | None = None
        self._t: float | None = None

    def navigation_error(self, t: float) -> FloatArray:
        """The navigation position error (m, NED) at ``t``: low-passed GPS error."""
        e = np.asarray(self._gps_error(), dtype=np.float64)
        if self._error is None or self._t is None:
            self._error = e.copy()
        else:
            a = math.exp(-max(0.0, t - self._t) / self._tau_s)
            self._error = a * self._error + (1.0 - a) * e
        self._t = t
        return self._error

    def held_commands(self, t: float) -> Any:
        return self.inner.held_commands(t)

    def update(self, t: float, state: AircraftState) -> Any:
        nav = replace(state, position_ned_m=state.position_ned_m + self.navigation_error(t))
        return self.inner.update(t, nav)


@dataclass
class Intruder:
    """An intruder: its track, and the JSBSim vehicle flying it (None: kinematic)."""

    name: str
    track: WaypointTrack
    vehicle: Vehicle | None
    mesh: Mesh

    @property
    def mode(self) -> str:
        """``"guided"`` (JSBSim under guided mode) or ``"kinematic"`` (on the track)."""
        return "kinematic" if self.vehicle is None else "guided"


def _speed_of_sound(alt_m: float) -> float:
    """ISA troposphere speed of sound, m/s."""
    T = 288.15 - 0.0065 * min(alt_m, 11_000.0)
    return math.sqrt(1.4 * 287.053 * T)


def _pose(state: AircraftState) -> FloatArray:
    """``E_T_B`` of an aircraft state."""
    return make_transform(state.R_e_b(), state.position_ned_m)


def _stamp_ms(t_s: float) -> int:
    """``time_boot_ms`` of simulation time ``t_s`` as the vehicle stamps it."""
    return int(round(t_s * 1e3)) & 0xFFFFFFFF


@dataclass
class _Counters:
    """Counts and wall seconds spent per part of the frame path (for benchmarks)."""

    frames: int = 0
    lockstep_timeouts: int = 0
    steps: int = 0
    render_s: float = 0.0
    send_s: float = 0.0
    truth_s: float = 0.0
    wait_s: float = 0.0
    last_frame: Frame | None = field(default=None, repr=False)


class SitlRun:
    """A scenario wired into a runnable simulation (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    options : RunOptions, optional
    """

    def __init__(self, scenario: Scenario, options: RunOptions | None = None) -> None:
        self.scenario = sc = scenario
        self.options = opts = options if options is not None else RunOptions()
        self.duration_s = opts.duration_s if opts.duration_s is not None else sc.world.duration_s
        rate = opts.camera_rate_hz if opts.camera_rate_hz is not None else sc.camera.rate_hz
        self.camera_period_s = 1.0 / rate
        self.has_tanker = sc.tanker
        self._build_world()
        self._build_scene()
        self._build_link()
        self.pacer = Pacer(opts.speed, opts.lockstep)
        self.counters = _Counters()
        self._next_frame_t = 0.0
        self._closed = False

    # -- construction ---------------------------------------------------------------------
    def _build_world(self) -> None:
        sc = self.scenario
        w = sc.world
        heading = math.radians(w.heading_deg)
        if self.has_tanker:
            altitude, offset = w.altitude_m, w.uav_offset_p_m
        else:  # world.altitude_m is the UAV's; the KC-135 is parked above it
            altitude = w.altitude_m + PARKED_TANKER_ABOVE_M
            offset = (0.0, 0.0, PARKED_TANKER_ABOVE_M)
        try:
            self.world = world = World(
                WorldConfig(
                    mach=w.mach,
                    altitude_m=altitude,
                    heading_rad=heading,
                    precontact_prf_m=offset,
                    turbulence=sc.atmosphere.turbulence,
                    wake=sc.atmosphere.wake and self.has_tanker,
                    wake_period_steps=4,
                    seed=sc.seed,
                )
            )
        except FdmError as e:
            raise RunnerError(f"scenario {sc.name!r}: cannot build the world: {e}") from e
        if self.has_tanker:
            world.tanker.autopilot = tanker_autopilot_for(world.tanker.aircraft, world.tanker.trim)
            tanker_pose: Callable[[], TankerPose] = self._tanker_pose
        else:
            st = world.uav.trim.state
            p0 = np.asarray(st.position_ned_m, dtype=np.float64).copy()
            v0 = np.asarray(st.velocity_ned_mps, dtype=np.float64).copy()

            def tanker_pose() -> TankerPose:
                return _lead(p0 + v0 * world.time_s, v0)

        self.uav_autopilot = guided_autopilot_for(world.uav.aircraft, world.uav.trim, tanker_pose)
        world.uav.autopilot = self.uav_autopilot
        self.intruders = [self._add_intruder(i, cfg) for i, cfg in enumerate(sc.intruder)]

    def _tanker_pose(self) -> TankerPose:
        s = self.world.tanker_state()
        return TankerPose(s.position_ned_m, s.velocity_ned_mps, s.psi_rad, s.theta_rad, s.phi_rad)

    def _add_intruder(self, index: int, cfg: IntruderConfig) -> Intruder:
        track = WaypointTrack(cfg.waypoints)
        mesh = load_obj(aircraft.data_path(cfg.model, "mesh.obj"))
        name = f"intruder{index}"
        vehicle = None
        if track.is_straight_level():
            p0, v0 = track.at(0.0)
            speed = float(np.linalg.norm(v0))
            alt = self.world.config.origin.alt_m - p0[2]
            mach = speed / _speed_of_sound(alt)
            world = self.world
            try:
                vehicle = world.add_intruder(p0, math.atan2(v0[1], v0[0]), mach, name=cfg.model)
            except FdmError:
                vehicle = None  # not trimmable at this speed: flown kinematically
            if vehicle is not None:

                def lead(track: WaypointTrack = track) -> TankerPose:
                    return _lead(*track.at(world.time_s))

                guided = guided_autopilot_for(vehicle.aircraft, vehicle.trim, lead)
                vehicle.autopilot = WaypointAutopilot(guided, track)
        return Intruder(name, track, vehicle, mesh)

    def _build_scene(self) -> None:
        sc = self.scenario
        cam = sc.camera
        self.camera = PinholeCamera(cam.focal_px, cam.width, cam.height)
        terrain = sc.world.terrain_altitude_m
        opts = RenderOptions(
            terrain_altitude_m=0.0 if terrain is None else terrain,
            markers=cam.markers,
            noise_sigma=cam.noise_sigma,
            blur_sigma_px=cam.blur_sigma_px,
        )
        self.renderer = Renderer(self.camera, opts, seed=sc.seed)
        psi, th, ph = (math.radians(a) for a in cam.mount_euler_deg)
        self.C_T_U = camera_mount(cam.mount_position_u_m, psi, th, ph)
        self.features = aircraft.load_tanker_features()
        self.tanker_mesh = load_obj(aircraft.data_path("KC135", "mesh.obj"))
        base = load_obj(aircraft.data_path("balloon", "mesh.obj"))
        base_r = float(np.max(np.linalg.norm(base.vertices, axis=1)))
        self.balloons = [
            SceneObject(
                f"balloon{i}",
                Mesh(base.vertices * (b.radius_m / base_r), base.faces, base.colors),
                make_transform(np.eye(3), b.position_m),
            )
            for i, b in enumerate(sc.balloon)
        ]

    def _build_link(self) -> None:
        sc, opts = self.scenario, self.options
        if opts.transport == "tcp":
            self.transport: Transport = TcpTransport((opts.host, opts.port))
        else:
            self.transport = UdpTransport((opts.host, opts.port), remote=opts.remote)
        out = opts.out_dir
        try:
            self.tlog = TlogWriter(out / "run.tlog") if out is not None else None
            self.truth = TruthLog(out / "truth.jsonl") if out is not None else None
            self.video = (
                VideoLog(out / "video.avi", 1.0 / self.camera_period_s)
                if out is not None and opts.video
                else None
            )
        except OSError:
            self.transport.close()
            raise
        world, ap = self.world, self.uav_autopilot
        gps = GPS_ABSOLUTE if sc.sensors.gps == "absolute" else GPS_RELATIVE
        self.vehicle = MavlinkVehicle(
            self.transport,
            VehicleProviders(
                uav=world.uav_state,
                clock=lambda: world.time_s,
                setpoint_sink=ap.submit,
                target=ap.target_at,
                timed_out=lambda: ap.timed_out,
            ),
            VehicleConfig(
                noise=sc.sensors.noise,
                gps=gps,
                seed=seed_for(sc.seed, 100),
                jpeg_quality=sc.camera.jpeg_quality,
            ),
            tlog=self.tlog,
            truth=self.truth,
            video=self.video,
        )
        self.tanker_link = (
            MavlinkTanker(
                self.transport,
                world.tanker_state,
                lambda: world.time_s,
                TankerConfig(noise=sc.sensors.noise, seed=seed_for(sc.seed, 101)),
                common_gps_error=self.vehicle.gps_error_ned_m,
                tlog=self.tlog,
                truth=self.truth,
            )
            if self.has_tanker
            else None
        )
        if self.has_tanker:
            world.uav.autopilot = NavigationAutopilot(ap, self.vehicle.gps_error_ned_m)
        if self.truth is not None:
            self.truth.record(
                0.0,
                "run",
                scenario=sc.name,
                seed=sc.seed,
                lockstep=opts.lockstep,
                camera_rate_hz=1.0 / self.camera_period_s,
                C_T_U=self.C_T_U,
                window_center_t=self.features.window_center_t,
                receptacle_u=RECEPTACLE_U,
                intruders=[{"name": i.name, "mode": i.mode} for i in self.intruders],
            )

    # -- scene ----------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the autopilot link listens on."""
        return self.transport.address  # type: ignore[attr-defined]

    def scene_objects(self) -> list[SceneObject]:
        """Scene objects at the current time: tanker (index 0, if any), intruders, balloons,
        and last the tanker's boom (posed from the world's boom state, else at its nominal
        trail)."""
        objs: list[SceneObject] = []
        boom: list[SceneObject] = []
        if self.has_tanker:
            E_T_T = _pose(self.world.tanker_state())
            objs.append(
                SceneObject(
                    "tanker",
                    self.tanker_mesh,
                    E_T_T,
                    self.features.points_t,
                    self.features.hue,
                    self.features.normals_t,
                    self.features.view_cos,
                )
            )
            q = None if self.world.boom is None else self.world.boom.q
            boom.append(boom_object(E_T_T, q))
        for intr in self.intruders:
            if intr.vehicle is not None:
                E_T_B = _pose(self.world.state(intr.vehicle))
            else:
                p, v = intr.track.at(self.world.time_s)
                psi = math.atan2(v[1], v[0])
                theta = -math.atan2(v[2], math.hypot(v[0], v[1]))
                E_T_B = transform_from_pose(p, psi, theta, 0.0)
            objs.append(SceneObject(intr.name, intr.mesh, E_T_B))
        return objs + self.balloons + boom

    def camera_pose(self) -> FloatArray:
        """``C_T_E`` of the UAV camera now (true UAV state and the scenario's mount)."""
        return self.C_T_U @ invert_transform(_pose(self.world.uav_state()))

    def _frame(self) -> None:
        """Render, send and record the frame of the current time; lockstep wait."""
        c = self.counters
        t = self.world.time_s
        t0 = time.perf_counter()
        C_T_E = self.camera_pose()
        objs = self.scene_objects()
        frame = self.renderer.render(C_T_E, objs, truth=False)
        t1 = time.perf_counter()
        index = self.vehicle.send_image(frame.image)
        t2 = time.perf_counter()
        c.frames += 1
        c.last_frame = frame
        if self.options.lockstep:
            # wait first: simulation time stands still, so the truth is the same, and its
            # work then does not share the cores with the companion's frame
            ok = self.vehicle.wait_for_setpoint(_stamp_ms(t), self.options.lockstep_timeout_s)
            if not ok:
                c.lockstep_timeouts += 1
        t3 = time.perf_counter()
        if self.truth is not None:
            self._record_frame(t, index, C_T_E, objs)
        c.render_s += t1 - t0
        c.send_s += t2 - t1
        c.wait_s += t3 - t2
        c.truth_s += time.perf_counter() - t3

    def _record_frame(
        self, t: float, index: int, C_T_E: FloatArray, objs: list[SceneObject]
    ) -> None:
        assert self.truth is not None
        rec: dict[str, Any] = {"image_index": index, "time_boot_ms": _stamp_ms(t), "C_T_E": C_T_E}
        first = 0
        if self.has_tanker:
            first = 1
            E_T_T = objs[0].E_T_B
            px, vis = self.renderer.feature_truth(C_T_E, objs, 0)
            tk = self.world.tanker_state()
            P_T_T = make_transform(rotation_z(self.world.config.heading_rad).T, np.zeros(3))
            P_T_T = P_T_T @ make_transform(tk.R_e_b(), np.zeros(3))
            rec["C_T_T"] = C_T_E @ E_T_T
            rec["feature_px"] = px
            rec["feature_visible"] = vis
            rec["P_BR_m"] = P_BR_indirect(
                P_T_T,
                E_T_T,
                _pose(self.world.uav_state()),
                self.C_T_U,
                self.features.window_center_t,
                RECEPTACLE_U,
            )
        others = []
        for obj in objs[first:]:
            C_T_B = C_T_E @ obj.E_T_B
            centre_px = self.camera.project(C_T_B[:3, 3])[0]
            others.append(
                {
                    "name": obj.name,
                    "C_T_B": C_T_B,
                    "centre_px": centre_px,
                    "range_m": float(np.linalg.norm(C_T_B[:3, 3])),
                }
            )
        rec["objects"] = others
        self.truth.record(t, "frame", **rec)

    # -- running --------------------------------------------------------------------------
    def wait_for_client(self, timeout_s: float, guided: bool = False) -> bool:
        """Service the link (no simulation) until a peer's HEARTBEAT arrived (and, with
        ``guided``, until the vehicle is in guided mode); False after ``timeout_s`` of wall
        time."""
        deadline = self.pacer.wall_elapsed_s() + max(timeout_s, 0.0)
        while not self.vehicle.peers or (guided and not self.vehicle.guided):
            left = deadline - self.pacer.wall_elapsed_s()
            if left <= 0.0:
                return False
            self.vehicle.service(min(left, 0.1))
        # The t = 0 HEARTBEAT went out before anyone listened, and simulation time stands
        # still until now: greet the new peer at once rather than at t = 1 s.
        hb = self.vehicle.build("HEARTBEAT", self.world.time_s)
        if hb is not None:
            self.vehicle.send(hb)
        return True

    def step(self) -> None:
        """One iteration: service the link, a frame if due, one world step."""
        self.vehicle.service()
        if self.tanker_link is not None:
            self.tanker_link.service()
        t = self.world.time_s
        if t >= self._next_frame_t - 1e-9:
            self._frame()
            self._next_frame_t += self.camera_period_s
        self.world.step()
        self.counters.steps += 1

    def status(self) -> RunStatus:
        """Progress now."""
        t = self.world.time_s
        rng = None
        if self.has_tanker:
            d = self.world.uav_state().position_ned_m - self.world.tanker_state().position_ned_m
            rng = float(np.linalg.norm(d))
        return RunStatus(
            t_s=t,
            wall_s=self.pacer.wall_elapsed_s(),
            realtime_factor=self.pacer.realtime_factor(t),
            range_to_tanker_m=rng,
            frames=self.counters.frames,
            setpoints=self.vehicle.setpoints_accepted,
            lockstep_timeouts=self.counters.lockstep_timeouts,
        )

    def run(
        self,
        progress: Callable[[RunStatus], None] | None = None,
        progress_period_s: float = 0.25,
        stop: Callable[[], bool] | None = None,
    ) -> RunStatus:
        """Run for the duration; returns the final status.

        Parameters
        ----------
        progress : callable (RunStatus) -> None, optional
            Called every ``progress_period_s`` of wall time and at the end.
        stop : callable () -> bool, optional
            Polled every step; True ends the run early.
        """
        n_steps = int(round(self.duration_s / DT_S))
        self.pacer.start(self.world.time_s)
        next_report = progress_period_s
        for _ in range(n_steps):
            if stop is not None and stop():
                break
            self.step()
            while (left := self.pacer.time_left_s(self.world.time_s)) > 0.0:
                self.vehicle.service(min(left, 0.05))
            if progress is not None and self.pacer.wall_elapsed_s() >= next_report:
                next_report = self.pacer.wall_elapsed_s() + progress_period_s
                progress(self.status())
        self.vehicle.service()
        status = self.status()
        if progress is not None:
            progress(status)
        return status

    def close(self) -> None:
        """Close the link and the recorders (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.vehicle.close()
        for rec in (self.tlog, self.truth, self.video):
            if rec is not None:
                rec.close()

    def __enter__(self) -> SitlRun:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
