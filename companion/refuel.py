"""The refueling hook of the main loop: telemetry -> EKF, frame -> chain -> EKF -> guidance.

:class:`RefuelLoop` is a :data:`companion.service.FrameHook`. It wires the parts of issue 5
items 3-5 together (``DESIGN.md``, data flow):

Telemetry (link listeners: applied on the reader thread as it arrives, under a lock the
frame holds too, so the frame finds the filter up to date; before the autopilot's id is
known samples are queued and applied in autopilot-time order):

* the autopilot's HIGHRES_IMU (specific force, body rates; ``time_usec``) drives the EKF
  process model (:meth:`companion.ekf.RefuelEkf.imu`);
* its ATTITUDE is the ``attitude`` group (psi, theta, phi; Table 12 variances);
* its LOCAL_POSITION_NED is the ``gps`` group (x, y, z; 0.014 / 0.013 / 0.022 m^2) and,
  with the attitude, the ``air`` group (V, alpha, beta from the earth-relative velocity in
  body axes, as the SITL autopilot's own loops take them);
* the tanker (system ``tanker_sysid``, default 2, on the allow-list) sends ATTITUDE and
  LOCAL_POSITION_NED: the tanker state, extrapolated at constant velocity to the time used.

Per frame (stamped in autopilot time):

1. the chain (:class:`companion.chain.RefuelChain`) runs with the EKF-predicted pose
   ``C_T_T = C_T_U (E_T_U)^-1 E_T_T``;
2. a valid pose is the ``mv`` update (:meth:`RefuelEkf.mv`: Table 11 covariance, x1000
   below 6 matched corners, thesis 2.12.2.2); no pose, no MV update (the EKF carries on
   with GPS/INS);
3. the interpolation fusion (eq 23-26) runs in shadow on the same GPS, MV and tanker inputs;
4. ``P_BR`` (eq 1) from the fused UAV state and the tanker datalink; the phase machine;
   the LQR guidance on the fused state (position and velocity: smooth, unlike the raw GPS
   the autopilot reports); the safety envelope;
5. the safe setpoint is advanced (:func:`companion.guidance.advance_setpoint`) to the
   newest autopilot time seen (the autopilot stamps setpoints on arrival) and sent as
   SET_POSITION_TARGET_LOCAL_NED (type_mask 3072), one per frame: the camera rate.

A frame that finds the UAV telemetry older than ``[guidance] estimate_timeout_s`` or the
tanker datalink older than :data:`TANKER_TIMEOUT_S` (a link loss) is not flown from: no MV
update, no setpoint, an estimate loss for the phase machine (``error`` says why).

The returned record carries the :data:`companion.logs.FRAME_LOG_KEYS` fields.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from aircraft import load_tanker_features
from companion.chain import ChainPlan, RefuelChain
from companion.config import CompanionConfig
from companion.ekf import (
    TABLE11_MV_SIGMA_C,
    TABLE12_VARIANCE,
    RefuelEkf,
    UpdateOutcome,
    mv_covariance_e,
    mv_pose_covariance_e,
    mv_position_e,
)
from companion.envelope import SafetyEnvelope
from companion.frames import Frame
from companion.fusion_interp import interpolation_fusion_e
from companion.guidance import (
    BodyState,
    DockingGuidance,
    GuidanceInput,
    PositionTarget,
    advance_setpoint,
    pack_setpoint,
)
from companion.link import Link
from companion.phases import Phase, PhaseInputs, PhaseMachine
from companion.service import log_frame
from companion.telemetry import RateLimitedLog, TelemetrySample
from vision.camera import camera_mount
from vision.feature_model import FeatureModel
from vision.geometry import (
    FloatArray,
    euler_from_rotation,
    invert_transform,
    rotation_from_euler,
)
from vision.pose_result import PoseResult

__all__ = ["TANKER_SYSID", "RefuelError", "RefuelLoop", "TankerTrack", "air_data"]

log = logging.getLogger(__name__)

TANKER_SYSID = 2
#: Range (camera to tanker) at which the Table 11 MV sigmas are used as they are, m; they
#: scale with the square of the range (a pinhole's depth error does) on both sides of it.
MV_REF_RANGE_M = 50.0
#: MV covariance from the pose estimator (True) or from Table 11 grown with range.
MV_COVARIANCE_FROM_ESTIMATOR = True
#: Attitude sigma of the MV-implied UAV attitude, rad: the tanker track's attitude error
#: (datalink noise 0.1 deg per sample, smoothed: 0.03-0.08 deg measured in the demo) and
#: the MV rotation (0.01 deg up close, about 0.1 deg at 46 m). Tighter than either alone
#: would suggest at range, on purpose: P_BR needs the relative attitude, which is what MV
#: measures (0.05 deg against 0.1: whole-run ekf_over_baseline 0.289 against 0.303).
MV_ATTITUDE_SIGMA_RAD = math.radians(0.05)
#: Below this many matched corners the MV covariance is multiplied by 1000 (2.12.2.2).
MV_FEW_CORNERS = 6
#: Chi-square gate of an MV pose against the prediction (3 dof, p = 0.9999).
MV_GATE_NIS = 21.1
#: Per-frame gain of the low-pass on GPS minus MV (10 Hz: a 5 s time constant, shorter
#: than the GPS low-frequency noise's and long enough to average the MV noise).
GPS_BIAS_GAIN = 0.02
#: Per-frame gain of the low-pass on the offset of the autopilot's position from the fused
#: one (10 Hz: a 2 s time constant, the autopilot's own GPS/INS blending of its GPS error).
AP_OFFSET_GAIN = 0.05
#: Age of the tanker datalink beyond which no setpoint is flown from the tanker track, s.
#: The tanker flies straight and level (eq 29) and its track coasts at constant velocity
#: through a short outage (2 s of NaN telemetry in the whole-loop fault test, 0.1 m off),
#: but not through a link loss: coasted 4.3 s in turbulence it was 3.9 m off vertically.
TANKER_TIMEOUT_S = 3.0
#: Per-sample gain of the low-pass on the autopilot's GPS velocity used by guidance.
UAV_VELOCITY_GAIN = 0.3
_TELEMETRY = ("HIGHRES_IMU", "ATTITUDE", "LOCAL_POSITION_NED")
_GUIDED_FLAGS = (
    mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
)
_MODE_RETRY_S = 1.0  # wall time between DO_SET_MODE requests
# Initial covariance: the GPS variance on position, Table 12 on the rest.
_P0_DIAG = np.concatenate([TABLE12_VARIANCE, [0.05, 0.05, 0.05]])


class RefuelError(ValueError):
    """A bad argument of the refueling loop (the message names the value)."""


def air_data(velocity_e: FloatArray, euler: FloatArray) -> FloatArray:
    """``[V, alpha, beta]`` (m/s, rad, rad) from the earth-relative velocity (3,), m/s, E,
    and 3-2-1 angles (psi, theta, phi), rad: the velocity in body axes, no wind."""
    v_b = rotation_from_euler(float(euler[0]), float(euler[1]), float(euler[2])).T @ velocity_e
    V = float(np.linalg.norm(v_b))
    if not V > 1.0:
        return np.array([V, 0.0, 0.0])
    return np.array([V, math.atan2(v_b[2], v_b[0]), math.asin(max(-1.0, min(1.0, v_b[1] / V)))])


def _euler_rates(euler: FloatArray, rates_b: FloatArray | None) -> FloatArray:
    """``(psi, theta, phi)`` rates (rad/s) from body rates ``(p, q, r)`` (rad/s), 3-2-1."""
    if rates_b is None:
        return np.zeros(3)
    _, th, ph = (float(a) for a in euler)
    p, q, r = (float(w) for w in rates_b)
    c_th = max(math.cos(th), 1e-6)
    qr = q * math.sin(ph) + r * math.cos(ph)
    return np.array([qr / c_th, q * math.cos(ph) - r * math.sin(ph), p + qr * math.tan(th)])


class TankerTrack:
    """The tanker's state from its datalink, smoothed and extrapolated at constant velocity.

    The tanker flies straight and level (eq 29), so its broadcast position is smoothed by an
    alpha-beta filter on its own velocity and its attitude by a complementary filter: the
    last estimate moved on with the broadcast body rates, then blended with the broadcast
    attitude (a running mean over the first ``1 / gain`` samples, so the start is not one
    noisy sample). The attitude noise times the 28 m lever arm to the refueling window would
    otherwise put its jitter into ``P_BR`` (0.1 deg: 5 cm), and a plain low-pass would lag
    the tanker's pitching in turbulence by as much.

    Parameters
    ----------
    gain_position, gain_velocity, gain_attitude : float
        Per-sample blending gains in (0, 1] (1: no smoothing).
    """

    def __init__(
        self, gain_position: float = 0.05, gain_velocity: float = 1.0, gain_attitude: float = 0.1
    ) -> None:
        for name, g in (("gain_position", gain_position), ("gain_velocity", gain_velocity),
                        ("gain_attitude", gain_attitude)):  # fmt: skip
            if not 0.0 < g <= 1.0:
                raise RefuelError(f"{name} must be in (0, 1]; got {g!r}")
        self.gains = (gain_position, gain_velocity, gain_attitude)
        self.position_e: FloatArray | None = None
        self.velocity_e: FloatArray | None = None
        self.t_pos_s = -math.inf
        self.euler: FloatArray | None = None
        self.rates_b: FloatArray | None = None
        self.t_att_s = -math.inf
        self._n_pos = self._n_att = 0

    @property
    def known(self) -> bool:
        """True once both position and attitude have been received."""
        return self.position_e is not None and self.euler is not None

    def position(self, t_s: float, p_e: FloatArray, v_e: FloatArray) -> None:
        """A broadcast position (m, E) and velocity (m/s, E) stamped ``t_s`` (autopilot s)."""
        if t_s <= self.t_pos_s:
            return
        if self.position_e is None or self.velocity_e is None or t_s - self.t_pos_s > 2.0:
            self.position_e, self.velocity_e = p_e.copy(), v_e.copy()
            self._n_pos = 1
        else:
            # a running mean until it has seen 1 / gain samples, then the fixed gains
            self._n_pos += 1
            kp, kv = (max(g, 1.0 / self._n_pos) for g in self.gains[:2])
            pred = self.position_e + self.velocity_e * (t_s - self.t_pos_s)
            self.position_e = pred + kp * (p_e - pred)
            self.velocity_e = self.velocity_e + kv * (v_e - self.velocity_e)
        self.t_pos_s = t_s

    def attitude(self, t_s: float, euler: FloatArray, rates_b: FloatArray) -> None:
        """A broadcast attitude (psi, theta, phi, rad) and body rates (rad/s)."""
        if t_s <= self.t_att_s:
            return
        if self.euler is None or t_s - self.t_att_s > 2.0:
            self.euler = euler.copy()
            self._n_att = 1
        else:
            # predicted with the broadcast body rates (3-2-1 kinematics), then blended
            self._n_att += 1
            pred = self.euler + _euler_rates(self.euler, self.rates_b) * (t_s - self.t_att_s)
            d = np.array([math.remainder(a, 2.0 * math.pi) for a in euler - pred])
            self.euler = pred + max(self.gains[2], 1.0 / self._n_att) * d
            self.euler[0] = math.remainder(self.euler[0], 2.0 * math.pi)
        self.rates_b = rates_b.copy()
        self.t_att_s = t_s

    def at(self, t_s: float) -> BodyState | None:
        """The tanker state at autopilot time ``t_s`` (None until known)."""
        if self.position_e is None or self.velocity_e is None or self.euler is None:
            return None
        p = self.position_e + self.velocity_e * (t_s - self.t_pos_s)
        rates = self.rates_b if self.rates_b is not None else np.zeros(3)
        return BodyState(p, self.velocity_e, self.euler, rates)


def _stage_ms(t0: float, marks: dict[str, float]) -> dict[str, float]:
    """Each stage's duration (ms) from ``perf_counter`` marks taken at its end, in order
    from ``t0``: ``predict`` (telemetry drained, filter predicted, the pose predicted),
    ``chain``, ``fuse`` (the MV updates), ``guide`` (phase, guidance and envelope),
    ``send``; ``chain`` is also in the chain's own ``total``."""
    out, prev = {}, t0
    for name, t in marks.items():
        out[f"loop_{name}"] = (t - prev) * 1e3
        prev = t
    return out


def _sample_time_s(s: TelemetrySample) -> float:
    m = s.msg
    if s.msg.get_type() == "HIGHRES_IMU":
        return round(m.time_usec / 1000) * 1e-3  # on the ms grid of the other streams
    boot = getattr(m, "time_boot_ms", None)
    if isinstance(boot, int):
        return boot * 1e-3
    return math.nan if s.autopilot_ns is None else s.autopilot_ns * 1e-9


@dataclass(frozen=True)
class _FramePlan:
    """A frame's prediction, made before its pixels are in (:meth:`RefuelLoop.prepare`)."""

    t_frame: float
    drained: int  # RefuelLoop._drained when made
    uav: BodyState  # the EKF's predicted state
    tanker: BodyState  # the tanker track at the frame's time
    C_T_T_pred: FloatArray
    chain: ChainPlan | None
    ms: float  # how long planning took (with the wait for the loop's lock)

    def valid_for(self, t_frame: float, drained: int) -> bool:
        """For the frame at ``t_frame`` with no telemetry taken since."""
        return t_frame == self.t_frame and drained == self.drained


class RefuelLoop:
    """The per-frame refueling hook (see the module docstring).

    Parameters
    ----------
    cfg : CompanionConfig
    model : FeatureModel, optional
        Tanker feature model (default: :func:`aircraft.load_tanker_features`).
    tanker_sysid : int
        MAVLink system id of the tanker datalink (must be in ``link.allow_sysids``).
    """

    def __init__(
        self,
        cfg: CompanionConfig,
        model: FeatureModel | None = None,
        tanker_sysid: int = TANKER_SYSID,
    ) -> None:
        if isinstance(tanker_sysid, bool) or not 1 <= int(tanker_sysid) <= 255:
            raise RefuelError(f"tanker_sysid must be a system id 1..255; got {tanker_sysid!r}")
        self.cfg = cfg
        self.model = model if model is not None else load_tanker_features()
        self.chain = RefuelChain.from_config(cfg, self.model)
        c = cfg.camera
        psi, theta, phi = (math.radians(a) for a in c.mount_euler_deg)
        self.C_T_U = camera_mount(c.mount_position_u_m, psi, theta, phi)
        self.guidance = DockingGuidance(cfg.guidance, self.model.window_center_t)
        self.phases = PhaseMachine.from_config(cfg.guidance)
        self.envelope = SafetyEnvelope.from_config(cfg.guidance)
        self.tanker_sysid = int(tanker_sysid)
        self.ekf: RefuelEkf | None = None
        self.tanker = TankerTrack()
        self.setpoints_sent = 0
        self.mv_dropped = 0
        self._queue: deque[TelemetrySample] = deque(maxlen=5000)
        self._drained = 0  # telemetry samples taken from the queue (a plan's validity)
        self._plan: _FramePlan | None = None  # the next frame's, made while it decodes
        self._lock = threading.Lock()
        self._link: Link | None = None
        self._attitude: tuple[float, FloatArray] | None = None
        self._gps: tuple[float, FloatArray, FloatArray] | None = None
        self._ap_offset: FloatArray | None = None
        self.gps_bias_e = np.zeros(3)  # slow GPS error seen by MV, m, E
        self._gps_bias_n = 0
        self._mv_sigma = np.full(3, np.nan)  # the last MV update's sigmas, m, E
        self._velocity: FloatArray | None = None
        self._last_nis = math.nan
        self._estimate_t_s: float | None = None
        self._last_t_s: float | None = None
        self._last_uav_t_s: float | None = None
        self._mode_sent_at = -math.inf
        self._rlog = RateLimitedLog(log)

    # -- telemetry -------------------------------------------------------------------------
    def attach(self, link: Link) -> None:
        """Listen to the telemetry of ``link`` (done by the first frame)."""
        self._link = link
        link.add_listener(_TELEMETRY, self._on_sample)

    def _on_sample(self, sample: TelemetrySample) -> None:
        """Reader thread: apply the sample now (once the autopilot's id is known), so that
        the frame finds the filter up to date and the setpoint is not delayed by it."""
        with self._lock:
            self._queue.append(sample)
            ap = self._link.sysid if self._link is not None else None
            if ap is not None:
                self._drain_locked(ap)

    def _drain(self, ap_sysid: int | None) -> None:
        with self._lock:
            self._drain_locked(ap_sysid)

    def _drain_locked(self, ap_sysid: int | None) -> None:
        samples = list(self._queue)
        self._queue.clear()
        self._drained += len(samples)
        # in time order; at equal stamps the IMU first (it drives the prediction)
        samples.sort(key=lambda s: (_sample_time_s(s), s.msg.get_type() != "HIGHRES_IMU"))
        for s in samples:
            if s.bad_fields:
                continue  # flagged by the link: NaN/inf never reaches the filter
            t = _sample_time_s(s)
            if not math.isfinite(t):
                continue
            if s.sysid == self.tanker_sysid:
                self._tanker_sample(s, t)
            elif ap_sysid is not None and s.sysid == ap_sysid:
                self._uav_sample(s, t)

    def _tanker_sample(self, s: TelemetrySample, t: float) -> None:
        m, kind = s.msg, s.msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.tanker.position(
                t, np.array([m.x, m.y, m.z], dtype=np.float64), np.array([m.vx, m.vy, m.vz])
            )
        elif kind == "ATTITUDE":
            self.tanker.attitude(
                t, np.array([m.yaw, m.pitch, m.roll], dtype=np.float64),
                np.array([m.rollspeed, m.pitchspeed, m.yawspeed], dtype=np.float64),
            )  # fmt: skip

    def _uav_sample(self, s: TelemetrySample, t: float) -> None:
        last = self._last_uav_t_s
        gap_s = math.inf if last is None else t - last
        if self.ekf is not None and gap_s > self.cfg.guidance.estimate_timeout_s:
            # a telemetry gap (link loss): a filter coasted that long diverges on its first
            # fixes; start again from the next GPS fix and attitude, as at start-up
            log.warning("refuel: no UAV telemetry for %.2f s; restarting the EKF", gap_s)
            self.ekf, self._estimate_t_s = None, None
            self._attitude, self._velocity = None, None
            self._ap_offset = None
        self._last_uav_t_s = t if last is None else max(last, t)
        m, kind = s.msg, s.msg.get_type()
        ekf = self.ekf
        if kind == "HIGHRES_IMU":
            if ekf is not None:
                ekf.imu(t, [m.xacc, m.yacc, m.zacc], [m.xgyro, m.ygyro, m.zgyro])
        elif kind == "ATTITUDE":
            euler = np.array([m.yaw, m.pitch, m.roll], dtype=np.float64)
            self._attitude = (t, euler)
            if ekf is not None:
                ekf.update_group("attitude", t, euler)
        elif kind == "LOCAL_POSITION_NED":
            p = np.array([m.x, m.y, m.z], dtype=np.float64)
            v = np.array([m.vx, m.vy, m.vz], dtype=np.float64)
            self._gps = (t, p, v)
            if self._velocity is None:
                self._velocity = v.copy()
            else:
                self._velocity += UAV_VELOCITY_GAIN * (v - self._velocity)
            if ekf is None:
                self._init_ekf(t, p, v)
                return
            out = ekf.update_group("gps", t, p - self.gps_bias_e)
            self._note(out, t)
            if self._attitude is not None:
                ekf.update_group("air", t, air_data(v, self._attitude[1]))

    def _init_ekf(self, t: float, p: FloatArray, v: FloatArray) -> None:
        if self._attitude is None:
            return
        euler = self._attitude[1]
        x0 = np.concatenate([air_data(v, euler), np.zeros(3), euler, p])
        self.ekf = RefuelEkf(x0, np.diag(_P0_DIAG), t)
        self._estimate_t_s = t
        log.info("refuel: EKF started at t=%.3f s from GPS %s and attitude", t, p.round(2))

    def _note(self, out: UpdateOutcome, t: float) -> None:
        if out.accepted:
            self._estimate_t_s = t
            self._last_nis = out.nis

    # -- the fused state -------------------------------------------------------------------
    def uav_state(self) -> BodyState | None:
        """The fused UAV state at the EKF's time (None before the EKF started)."""
        if self.ekf is None:
            return None
        x = self.ekf.x
        if self._velocity is not None:
            v_e = self._velocity
        else:
            V, a, b = x[0], x[1], x[2]
            v_b = V * np.array([math.cos(a) * math.cos(b), math.sin(b), math.sin(a) * math.cos(b)])
            v_e = rotation_from_euler(float(x[6]), float(x[7]), float(x[8])) @ v_b
        return BodyState(x[9:12], v_e, x[6:9], x[3:6])

    def _guided(self, link: Link) -> bool:
        hb = link.latest("HEARTBEAT")
        return hb is not None and bool(hb.msg.base_mode & mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED)

    def _request_guided(self, link: Link) -> None:
        now = time.monotonic()
        if now - self._mode_sent_at < _MODE_RETRY_S or link.sysid is None:
            return
        self._mode_sent_at = now
        link.send(
            mavlink2.MAVLink_command_long_message(
                link.sysid, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, _GUIDED_FLAGS, 0, 0, 0, 0, 0, 0
            )
        )
        log.info("refuel: requesting guided mode from autopilot %d", link.sysid)

    # -- the frame -------------------------------------------------------------------------
    def __call__(self, service: Any, frame: Frame) -> Mapping[str, Any]:
        """The :data:`companion.service.FrameHook`: ``service.link`` must be set."""
        link = service.link
        if link is None:
            raise RefuelError("the service has no link")
        if self._link is not link:
            self.attach(link)
            add = getattr(service.source, "add_decode_listener", None)
            if add is not None:  # plan each frame while its JPEG decodes
                add(self.prepare)
        log_frame(service, frame)  # the service's own debug line for every frame
        return self.process(link, frame)

    def prepare(self, stamp_ns: int | None) -> None:
        """Plan the frame stamped ``stamp_ns`` (autopilot ns) while its JPEG decodes
        (:meth:`companion.frames.MavlinkFrameSource.add_decode_listener`, a worker thread):
        the EKF prediction to its time, the predicted ``C_T_T`` and the chain's
        :meth:`~companion.chain.RefuelChain.prepare`. The decode releases the GIL, so this
        Python work comes off the frame's latency. Planning holds the loop's lock, so a
        frame that arrives meanwhile waits for the plan; the frame uses it only if no
        telemetry was taken in between (else it plans again, the same way), and plans
        itself if the plan has not started (a plan for a frame already processed is
        dropped by the next one)."""
        t0 = time.perf_counter()
        with self._lock:
            self._plan = None
            ekf = self.ekf
            if stamp_ns is None or ekf is None or not self.tanker.known:
                return
            t_frame = stamp_ns * 1e-9
            if self._last_t_s is not None and t_frame < self._last_t_s - 1.0:
                return  # the autopilot rebooted: the frame restarts the filter
            if self._stale_telemetry(t_frame) is not None:
                return
            self._plan = self._plan_locked(ekf, t_frame, t0)

    def _plan_locked(self, ekf: RefuelEkf, t_frame: float, t0: float) -> _FramePlan:
        """The EKF predicted to ``t_frame``, the UAV state and ``C_T_T`` it predicts, the
        tanker track at the frame's time, the chain's plan from them (``t0``:
        ``perf_counter`` at the start, for its time)."""
        ekf.predict_to(t_frame)
        uav = self.uav_state()
        tanker_ref = self.tanker.at(ekf.t_s)
        assert uav is not None and tanker_ref is not None
        C_T_T_pred = self.C_T_U @ invert_transform(uav.E_T_B) @ tanker_ref.E_T_B
        tanker_f = tanker_ref if ekf.t_s == t_frame else self.tanker.at(t_frame)
        assert tanker_f is not None
        chain = self.chain.prepare(t_frame, C_T_T_pred)
        ms = (time.perf_counter() - t0) * 1e3
        return _FramePlan(t_frame, self._drained, uav, tanker_f, C_T_T_pred, chain, ms)

    def process(self, link: Link, frame: Frame) -> dict[str, Any]:
        """Run one frame through the loop; returns its frame-log fields."""
        t0 = time.perf_counter()
        with self._lock:
            return self._process_locked(link, frame, t0)

    def _process_locked(self, link: Link, frame: Frame, t0: float) -> dict[str, Any]:
        self._drain_locked(link.sysid)
        rec: dict[str, Any] = {"phase": self.phases.phase.value}
        if frame.stamp_ns is None:
            rec["error"] = "frame has no autopilot time stamp yet"
            return rec
        t_frame = frame.stamp_ns * 1e-9
        if self._last_t_s is not None and t_frame < self._last_t_s - 1.0:
            log.warning("refuel: autopilot time went back %.3f -> %.3f s", self._last_t_s, t_frame)
            self.ekf = None  # the autopilot rebooted: start again from the next fixes
            self._estimate_t_s = None
        self._last_t_s = t_frame
        ekf = self.ekf
        if ekf is None or not self.tanker.known:
            self._phase(link, t_frame, None, math.inf)
            rec["phase"] = self.phases.phase.value
            rec["error"] = "waiting for the UAV's GPS and attitude and the tanker's datalink"
            return rec
        stale = self._stale_telemetry(t_frame)
        if stale is not None:
            # Nothing from the autopilot or the tanker for longer than their timeouts (a
            # link loss: the first thing heard again may be a frame). The coasted filter
            # and the tanker track extrapolated at constant velocity are metres off in E (a
            # setpoint from them was 3.9 m off the UAV vertically and jumped back on the
            # next frame; the MV pose, relative to the stale tanker, would even have pulled
            # the filter to it and looked trusted): no MV update and no setpoint. The phase
            # machine sees an estimate loss, so a breakaway starts its path at the first
            # trusted estimate after the telemetry is back (and the EKF restarted).
            self._phase(link, t_frame, None, math.inf)
            rec["phase"] = self.phases.phase.value
            rec["error"] = stale
            return rec
        plan, self._plan = self._plan, None
        rec["planned"] = plan is not None and plan.valid_for(t_frame, self._drained)
        if plan is not None and rec["planned"]:
            plan_ms = {"plan": plan.ms}  # while the frame decoded
        else:
            plan, plan_ms = self._plan_locked(ekf, t_frame, time.perf_counter()), {}
        uav_f = plan.uav  # the predicted state, for the shadow figures after the setpoint
        stages = {"predict": time.perf_counter()}
        res = self.chain.process(frame.image, t_frame, plan.C_T_T_pred, plan.chain)
        stages["chain"] = time.perf_counter()
        tanker_f = plan.tanker
        E_T_T = tanker_f.E_T_B  # for the MV position and both MV updates
        p_mv = None
        mv_out = None
        mv_trusted = False  # an accepted MV update from enough corners
        if res.valid and res.pose is not None:
            C_T_T = res.pose.C_T_T
            p_mv = mv_position_e(E_T_T, C_T_T, self.C_T_U)
            mv_out = self._mv_update(
                ekf, t_frame, E_T_T, C_T_T, p_mv, res.n_matched, res.pose
            )
            if mv_out is not None:
                self._note(mv_out, t_frame)
                mv_trusted = mv_out.accepted and res.n_matched >= MV_FEW_CORNERS
                if mv_trusted:
                    self._mv_attitude_update(ekf, t_frame, E_T_T, C_T_T)
        stages["fuse"] = time.perf_counter()
        # guidance on the fused state at the filter's time
        t_now = ekf.t_s
        uav = self.uav_state()
        tanker = tanker_f if t_now == t_frame else self.tanker.at(t_now)
        assert uav is not None and tanker is not None
        BR, _, _ = self.guidance.relative(uav, tanker)
        P = ekf.P
        sigma = float(math.sqrt(max(np.linalg.eigvalsh(P[9:12, 9:12]).max(), 0.0)))
        out = self._phase(link, t_now, BR, sigma)
        ms = round(t_now * 1000)
        period = 1.0 / max(self.cfg.guidance.min_rate_hz, 10.0)
        ref = self.phases.reference(t_now, hold_s=period)
        sp: PositionTarget | None = None
        corrections: tuple[str, ...] = ()
        if ref is not None:
            if out is not None and out.reset_integral:
                self.guidance.reset()
            ap_p = None
            if self._gps is not None:
                # The autopilot navigates on its own GPS/INS solution: the setpoint is put
                # in that frame (fused estimate + the low-passed offset of the autopilot's
                # LOCAL_POSITION_NED from it), so the autopilot's GPS bias does not become a
                # position error at the receptacle.
                tg, pg, vg = self._gps
                raw = pg + vg * (t_now - tg) - uav.position_e
                if self._ap_offset is None:
                    self._ap_offset = raw
                else:
                    self._ap_offset = self._ap_offset + AP_OFFSET_GAIN * (raw - self._ap_offset)
                ap_p = uav.position_e + self._ap_offset
            g = self.guidance.step(
                GuidanceInput(ms, uav, tanker, ap_p, None if ap_p is None else uav.velocity_e),
                ref,
            )
            safe = self.envelope.apply(g.setpoint, tanker, ms)
            corrections = tuple(v.value for v in safe.corrections)
            stages["guide"] = time.perf_counter()
            if safe.setpoint is not None:
                sp = self._send(link, safe.setpoint, round(t_frame * 1000))
                stages["send"] = time.perf_counter()
        # After the setpoint is out (none of this changes it; it is latency otherwise): the
        # GPS bias the next fixes are corrected by, the shadow interpolation fusion and the
        # P_BR of each source for the frame log.
        if mv_trusted and p_mv is not None:
            self._track_gps_bias(t_frame, p_mv)
        p_gps = None
        if self._gps is not None:
            tg, pg, vg = self._gps
            p_gps = pg + vg * (t_frame - tg)
        shadow = (
            interpolation_fusion_e(p_gps, p_mv, tanker_f.position_e) if p_gps is not None else None
        )
        br_gps = None if p_gps is None else self._br_at(p_gps, uav_f, tanker_f)
        br_mv = None if p_mv is None else self._br_at(p_mv, uav_f, tanker_f)
        br_shadow = (
            None if shadow is None or not shadow.valid else self._br_at(shadow.r_F, uav_f, tanker_f)
        )
        rec.update(
            phase=self.phases.phase.value,
            timings_ms={
                **res.timings_ms,
                **_stage_ms(t0, stages),
                **plan_ms,
                "refuel": (time.perf_counter() - t0) * 1e3,
            },
            corners={"n": res.n_corners},
            matches={
                "n_matched": res.n_matched,
                "valid": res.valid,
                "reason": res.reason,
                "residual_px": None if res.pose is None or not res.valid else res.pose.residual,
                "solves": res.solves,
            },
            pose=res.pose.C_T_T if res.valid and res.pose is not None else None,
            ekf={
                "t_s": t_now,
                "x": ekf.x,
                "P_diag": np.diag(P),
                "P_pos": P[9:12, 9:12],
                "mv": None
                if mv_out is None
                else {"accepted": mv_out.accepted, "nis": mv_out.nis, "sigma_e": self._mv_sigma},
                "p_gps_e": p_gps,
                "p_mv_e": p_mv,
                "p_tanker_e": tanker_f.position_e,
                "tanker_euler": tanker_f.euler,
                "gps_bias_e": self.gps_bias_e,
                "ap_offset_e": self._ap_offset,
                "sigma_m": sigma,
            },
            shadow=None
            if shadow is None
            else {
                "r_F": shadow.r_F,
                "source": shadow.source,
                "weight_mv": shadow.weight_mv,
                "d": shadow.d,
                "P_BR": br_shadow,
                "P_BR_gps": br_gps,
                "P_BR_mv": br_mv,
            },
            P_BR=BR,
            setpoint=None
            if sp is None
            else {
                "time_boot_ms": sp.time_boot_ms,
                "position_e": sp.position_e,
                "velocity_e": sp.velocity_e,
                "acceleration_e": sp.acceleration_e,
                "corrections": list(corrections),
                "violations": self.envelope.violations,
            },
        )
        return rec

    def _stale_telemetry(self, t_s: float) -> str | None:
        """Why the UAV telemetry (older than ``[guidance] estimate_timeout_s``, after which
        the EKF is restarted) or the tanker datalink (older than :data:`TANKER_TIMEOUT_S`)
        is too old at frame time ``t_s`` to fly from; None when both are fresh."""
        checks = (
            (
                "UAV telemetry",
                -math.inf if self._last_uav_t_s is None else self._last_uav_t_s,
                self.cfg.guidance.estimate_timeout_s,
            ),
            ("tanker datalink", min(self.tanker.t_pos_s, self.tanker.t_att_s), TANKER_TIMEOUT_S),
        )
        old = [
            f"{what} {t_s - t:.2f} s old (limit {limit:g} s)"
            for what, t, limit in checks
            if t_s - t > limit
        ]
        if not old:
            return None
        return f"waiting for fresh telemetry: {' and '.join(old)}; no MV update, no setpoint"

    def _mv_update(
        self,
        ekf: RefuelEkf,
        t_s: float,
        E_T_T: FloatArray,
        C_T_T: FloatArray,
        p_mv: FloatArray,
        n_matched: int,
        pose: PoseResult | None = None,
    ) -> UpdateOutcome | None:
        """The MV update; a pose outside the chi-square gate of the prediction is dropped
        here (None) rather than forced in by the EKF's recovery rule, which is meant for a
        drifted filter, not for a wrong match.

        Its covariance (x1000 below 6 matched corners) is the pose estimator's own carried
        to the UAV position (:func:`companion.ekf.mv_pose_covariance_e`), which knows the
        corners matched in this frame, or, without one, the Table 11 sigmas grown with
        range (:func:`companion.ekf.mv_covariance_e`)."""
        rng = float(np.linalg.norm(C_T_T[:3, 3]))
        R = None
        if pose is not None and MV_COVARIANCE_FROM_ESTIMATOR:
            R = mv_pose_covariance_e(
                E_T_T, C_T_T, self.C_T_U, pose.covariance, pose.residual, n_matched
            )
        if R is None:
            scale = (rng / MV_REF_RANGE_M) ** 2
            R = mv_covariance_e(E_T_T, C_T_T, n_matched, TABLE11_MV_SIGMA_C * scale)
        self._mv_sigma = np.sqrt(np.diag(R))
        ekf.predict_to(t_s)
        # gated against the position at the frame's time (the EKF moves its prediction back
        # along the velocity): the filter may be ahead of it (a frame that arrived late),
        # and at 205 m/s every 10 ms is 2 m along track
        out = ekf.update_group("mv", t_s, p_mv, R, max_nis=MV_GATE_NIS)
        if not out.accepted and out.reason.startswith("dropped"):
            self.mv_dropped += 1
            self._rlog.warning("mv_gate", "refuel: MV pose %s, range %.1f m", out.reason, rng)
            return None
        return out

    def _track_gps_bias(self, t_s: float, p_mv: FloatArray) -> None:
        """Low-pass of the GPS fix minus the MV position at the frame's time.

        The GPS error is not white (thesis 2.12.1: short-term noise plus filtered
        low-frequency components with jumps), but the EKF takes it as white with the 0.014 /
        0.013 / 0.022 m^2 variances; fed as it is, the slow part would pull the fused
        position by tens of centimetres. Where the MV pose is good it observes that part
        (relative to the tanker's datalink, which is what ``P_BR`` needs), so the GPS is
        fused with it taken out: what remains is the white part the EKF assumes.
        """
        if self._gps is None:
            return
        tg, pg, vg = self._gps
        if abs(t_s - tg) > 0.5:
            return
        innovation = pg + vg * (t_s - tg) - p_mv
        # a running mean over the first 1 / gain frames, so the start is not a slow ramp
        self._gps_bias_n += 1
        gain = max(GPS_BIAS_GAIN, 1.0 / self._gps_bias_n)
        self.gps_bias_e = self.gps_bias_e + gain * (innovation - self.gps_bias_e)

    def _mv_attitude_update(
        self, ekf: RefuelEkf, t_s: float, E_T_T: FloatArray, C_T_T: FloatArray
    ) -> None:
        """The UAV attitude the MV pose implies (the datalink's tanker attitude composed with
        the relative rotation), fused as a second attitude sensor.

        An extension of eq 56, which takes only the MV position: ``P_BR`` turns the
        receptacle's 4 m lever with the fused attitude, and the INS attitude alone (Table 12,
        sigma 2.6 deg) would put several centimetres of noise on it; the MV rotation is good
        to a few hundredths of a degree up close, so its error is the datalink's."""
        E_R_U = (np.asarray(E_T_T) @ invert_transform(C_T_T) @ self.C_T_U)[:3, :3]
        psi, theta, phi = euler_from_rotation(E_R_U)
        R = np.eye(3) * MV_ATTITUDE_SIGMA_RAD**2
        out = ekf.update_group("attitude", t_s, np.array([psi, theta, phi]), R)
        if not out.accepted:
            self._rlog.warning("mv_attitude", "refuel: MV attitude not fused (%s)", out.reason)

    def _br_at(self, p_e: FloatArray, uav: BodyState, tanker: BodyState) -> FloatArray:
        """``P_BR`` (eq 1) with the UAV CG at ``p_e`` (m, E) and the fused attitude."""
        return self.guidance.relative(BodyState(p_e, uav.velocity_e, uav.euler), tanker)[0]

    def _phase(self, link: Link, t: float, BR: FloatArray | None, sigma: float) -> Any:
        inp = PhaseInputs(
            time_s=t,
            link_ok=link.connected,
            estimate_time_s=self._estimate_t_s,
            BR_p=BR,
            sigma_m=sigma if math.isfinite(sigma) else 1e9,
            nis=self._last_nis,
        )
        out = self.phases.step(inp)
        for line in out.log:
            log.info("refuel: %s", line)
        return out

    def _send(self, link: Link, sp: PositionTarget, frame_ms: int) -> PositionTarget:
        """Advance ``sp`` to the newest autopilot time seen (not before the frame's) and
        send it; request guided mode while the autopilot is not in it."""
        newest = link.timebase.newest_autopilot_ns()
        at_ms = max(frame_ms, sp.time_boot_ms, 0 if newest is None else newest // 1_000_000)
        sp = advance_setpoint(sp, at_ms)
        sysid = link.sysid if link.sysid is not None else 1
        if self.phases.phase is not Phase.LINK_WAIT and not self._guided(link):
            self._request_guided(link)
        link.send(pack_setpoint(sp, sysid, 1))
        self.setpoints_sent += 1
        return sp
