"""The companion's TOML configuration, validated on load.

Every unknown key and every bad value is a :class:`ConfigError` naming the key and the
value, e.g. ``link.url = 'udpx:1': unknown scheme 'udpx'``. Sections:

``[link]``
    ``url`` (``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
    ``serial:/dev/ttyX:BAUD``), ``sysid`` (the autopilot's system id, 1..254; 0 = learn it
    from its HEARTBEAT), ``allow_sysids`` (other systems listened to: the tanker datalink,
    a GCS), ``signing_key_file`` (MAVLink 2 signing; empty = off), ``watchdog_s``,
    ``heartbeat_timeout_s``, ``timesync_interval_s``, ``rate_retry_s``, ``rate_retries``,
    and ``[link.rates]``: message name -> Hz requested with MAV_CMD_SET_MESSAGE_INTERVAL.
``[frames]``
    ``url``: ``mavlink:``, ``v4l2:/dev/videoN``, ``file:PATH``, ``rtsp://...``,
    ``http(s)://...``.
``[camera]``
    intrinsics (``width``, ``height``, ``f_px`` or ``hfov_deg``) and the mount
    (``mount_position_u_m`` in URF, ``mount_euler_deg`` psi, theta, phi of C in U).
``[refuel]``
    ``matcher`` ("mnp" | "mcd"), ``pose`` ("lhm" | "glsdc").
``[guidance]``
    ``t_f_s`` (reference path duration, thesis eq 37-42), ``window_m`` (refueling window
    half-widths per axis), ``receptacle_u_m``, ``setpoint_mode`` ("target" |
    "acceleration") and the LQR weights ``lqr_q`` / ``lqr_r`` (``companion.guidance``),
    the phase logic (``precontact_*``, ``contact_confirm_s``, ``window_*``,
    ``estimate_timeout_s``, ``max_sigma_m``, ``max_nis``, ``breakaway_*``;
    ``companion.phases``) and the safety envelope (``max_rel_speed_mps``,
    ``max_accel_mps2``, ``max_step_m``, ``max_range_m``, ``lookahead_s``;
    ``companion.envelope``).

The URL grammars live here (:func:`parse_link_url`, :func:`parse_frame_url`) so that a
config is checked before anything opens a port.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = [
    "DEFAULT_RATES_HZ",
    "CameraSection",
    "CompanionConfig",
    "ConfigError",
    "FrameUrl",
    "FramesSection",
    "GuidanceSection",
    "LinkSection",
    "LinkUrl",
    "RefuelSection",
    "load_config",
    "parse_config",
    "parse_frame_url",
    "parse_link_url",
]


class ConfigError(ValueError):
    """A bad configuration entry; the message names the key and the value."""


def _fail(key: str, value: Any, why: str) -> ConfigError:
    return ConfigError(f"{key} = {value!r}: {why}")


def _require(ok: bool, key: str, value: Any, why: str) -> None:
    if not ok:
        raise _fail(key, value, why)


# -- URLs ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LinkUrl:
    """A parsed MAVLink link URL.

    Attributes
    ----------
    scheme : {'udpin', 'udpout', 'tcp', 'serial'}
    host : str
        Host (or the serial device path).
    port : int
        UDP/TCP port (0 for serial).
    baud : int
        Serial baud rate (0 for sockets).
    """

    scheme: str
    host: str
    port: int = 0
    baud: int = 0

    @property
    def device(self) -> str:
        """The pymavlink device string (``udpin:HOST:PORT``, ``tcp:HOST:PORT``, a tty)."""
        return self.host if self.scheme == "serial" else f"{self.scheme}:{self.host}:{self.port}"


LINK_SCHEMES = ("udpin", "udpout", "tcp", "serial")


def _split_int(text: str, url: str, what: str, key: str) -> int:
    _require(text.isdigit(), key, url, f"{what} must be a non-negative integer; got {text!r}")
    return int(text)


def parse_link_url(url: str, key: str = "link.url") -> LinkUrl:
    """Parse ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` or
    ``serial:/dev/ttyX:BAUD``; a :class:`ConfigError` names ``key`` and ``url``.

    Port 0 (an ephemeral port) is allowed for ``udpin`` only.
    """
    _require(isinstance(url, str), key, url, "must be a string")
    scheme, sep, rest = url.partition(":")
    _require(bool(sep), key, url, "expected SCHEME:..., scheme one of " + ", ".join(LINK_SCHEMES))
    _require(scheme in LINK_SCHEMES, key, url, f"unknown scheme {scheme!r}")
    target, sep, last = rest.rpartition(":")
    if scheme == "serial":
        _require(bool(sep) and target.startswith("/"), key, url, "expected serial:/dev/ttyX:BAUD")
        baud = _split_int(last, url, "baud", key)
        _require(50 <= baud <= 4_000_000, key, url, f"baud must be in 50..4000000; got {baud}")
        return LinkUrl(scheme, target, 0, baud)
    _require(bool(sep) and bool(target), key, url, f"expected {scheme}:HOST:PORT")
    port = _split_int(last, url, "port", key)
    low = 0 if scheme == "udpin" else 1
    _require(low <= port <= 65535, key, url, f"port must be in {low}..65535; got {port}")
    return LinkUrl(scheme, target, port, 0)


@dataclass(frozen=True)
class FrameUrl:
    """A parsed frame-source URL.

    Attributes
    ----------
    scheme : {'mavlink', 'v4l2', 'file', 'stream'}
    target : str
        Device path, file path or the stream URL itself ('' for mavlink).
    """

    scheme: str
    target: str


def parse_frame_url(url: str, key: str = "frames.url") -> FrameUrl:
    """Parse ``mavlink:``, ``v4l2:/dev/videoN``, ``file:PATH``, ``rtsp://...``,
    ``http://...``, ``https://...``; a :class:`ConfigError` names ``key`` and ``url``."""
    _require(isinstance(url, str), key, url, "must be a string")
    scheme, sep, rest = url.partition(":")
    _require(bool(sep), key, url, "expected mavlink:, v4l2:DEVICE, file:PATH or a stream URL")
    if scheme == "mavlink":
        _require(rest == "", key, url, "mavlink: takes no argument (it uses the link)")
        return FrameUrl("mavlink", "")
    if scheme == "v4l2":
        _require(rest.startswith("/dev/"), key, url, "expected v4l2:/dev/videoN")
        return FrameUrl("v4l2", rest)
    if scheme == "file":
        _require(bool(rest), key, url, "expected file:PATH")
        return FrameUrl("file", rest)
    if scheme in ("rtsp", "http", "https"):
        _require(rest.startswith("//") and len(rest) > 2, key, url, f"expected {scheme}://HOST/...")
        return FrameUrl("stream", url)
    raise _fail(key, url, f"unknown scheme {scheme!r}")


# -- sections --------------------------------------------------------------------------------
DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 50.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 20.0,
    "GLOBAL_POSITION_INT": 10.0,
    "GPS_RAW_INT": 5.0,
    "SYSTEM_TIME": 1.0,
}


def _positive(key: str, value: float, upper: float = math.inf) -> None:
    _require(0.0 < value <= upper, key, value, f"must be > 0 and <= {upper}")


@dataclass(frozen=True)
class LinkSection:
    """``[link]``: see the module docstring. Times in seconds, rates in Hz."""

    url: str = "udpin:0.0.0.0:14550"
    sysid: int = 0
    allow_sysids: tuple[int, ...] = ()
    signing_key_file: str = ""
    watchdog_s: float = 5.0
    heartbeat_timeout_s: float = 3.0
    timesync_interval_s: float = 1.0
    rate_retry_s: float = 1.0
    rate_retries: int = 5
    health_timeout_s: float = 3.0
    queue_size: int = 1000
    rates: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))

    @property
    def link_url(self) -> LinkUrl:
        """The parsed :attr:`url`."""
        return parse_link_url(self.url)

    def check(self, key: str) -> None:
        """Raise :class:`ConfigError` on the first bad value."""
        parse_link_url(self.url, f"{key}.url")
        _require(
            self.sysid == 0 or 1 <= self.sysid <= 254,
            f"{key}.sysid",
            self.sysid,
            "must be 1..254 (0 = learn from the autopilot's HEARTBEAT; 255 is a GCS)",
        )
        for i, s in enumerate(self.allow_sysids):
            _require(1 <= s <= 255, f"{key}.allow_sysids[{i}]", s, "must be a system id 1..255")
        for name in ("watchdog_s", "heartbeat_timeout_s", "timesync_interval_s", "rate_retry_s"):
            _positive(f"{key}.{name}", getattr(self, name), 3600.0)
        _positive(f"{key}.health_timeout_s", self.health_timeout_s, 3600.0)
        _require(0 <= self.rate_retries <= 100, f"{key}.rate_retries", self.rate_retries, "0..100")
        _require(
            10 <= self.queue_size <= 100_000, f"{key}.queue_size", self.queue_size, "10..100000"
        )
        if self.signing_key_file:
            p = Path(self.signing_key_file)
            _require(p.is_file(), f"{key}.signing_key_file", self.signing_key_file, "no such file")
        for name, hz in self.rates.items():
            k = f"{key}.rates.{name}"
            _require(hasattr(mavlink2, f"MAVLINK_MSG_ID_{name}"), k, hz, "unknown MAVLink message")
            _positive(k, hz, 1000.0)


@dataclass(frozen=True)
class FramesSection:
    """``[frames]``: ``url`` of the frame source, ``queue`` frames kept (newest wins)."""

    url: str = "mavlink:"
    queue: int = 2

    def check(self, key: str) -> None:
        """Raise :class:`ConfigError` on the first bad value."""
        parse_frame_url(self.url, f"{key}.url")
        _require(1 <= self.queue <= 100, f"{key}.queue", self.queue, "must be 1..100")


@dataclass(frozen=True)
class CameraSection:
    """``[camera]``: intrinsics (pixels) and the mount ``C_T_U`` (metres, degrees)."""

    width: int = 640
    height: int = 480
    f_px: float = 0.0
    hfov_deg: float = 70.0
    cx: float = math.nan
    cy: float = math.nan
    mount_position_u_m: tuple[float, float, float] = (5.0, 0.0, -0.5)
    mount_euler_deg: tuple[float, float, float] = (0.0, 25.0, 0.0)

    @property
    def focal_px(self) -> float:
        """``f_px`` if given, else ``(width / 2) / tan(hfov / 2)``, pixels."""
        if self.f_px > 0:
            return self.f_px
        return 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2.0)

    def check(self, key: str) -> None:
        """Raise :class:`ConfigError` on the first bad value."""
        for name in ("width", "height"):
            v = getattr(self, name)
            _require(1 <= v <= 16384, f"{key}.{name}", v, "must be 1..16384 pixels")
        _require(self.f_px >= 0, f"{key}.f_px", self.f_px, "must be >= 0 (0 = from hfov_deg)")
        _require(0 < self.hfov_deg < 180, f"{key}.hfov_deg", self.hfov_deg, "must be in (0, 180)")
        for i, a in enumerate(self.mount_euler_deg):
            _require(-360 <= a <= 360, f"{key}.mount_euler_deg[{i}]", a, "must be in -360..360")


@dataclass(frozen=True)
class RefuelSection:
    """``[refuel]``: the refueling chain's choices (thesis 2.5 matching, 2.6 pose)."""

    matcher: str = "mnp"
    pose: str = "lhm"

    def check(self, key: str) -> None:
        """Raise :class:`ConfigError` on the first bad value."""
        _require(self.matcher in ("mnp", "mcd"), f"{key}.matcher", self.matcher, '"mnp" | "mcd"')
        _require(self.pose in ("lhm", "glsdc"), f"{key}.pose", self.pose, '"lhm" | "glsdc"')


@dataclass(frozen=True)
class GuidanceSection:
    """``[guidance]``: reference path, LQR weights, phase logic and safety envelope.

    Lengths in metres, times in seconds, P-frame (PRF) vectors as ``(x, y, z)``. The
    vector ``*_br_m`` fields are values of ``P_BR`` (window centre minus receptacle, eq 1);
    ``receptacle_u_m`` is the fuel receptacle in the UAV body frame U (URF).
    """

    t_f_s: float = 30.0
    window_m: tuple[float, float, float] = (0.5, 0.5, 0.5)
    receptacle_u_m: tuple[float, float, float] = (4.0, 0.0, -0.9)
    setpoint_mode: str = "target"
    lqr_q: tuple[float, float, float] = (0.1, 1.0, 1.0)
    lqr_r: float = 300.0
    integral_limit_m_s: float = 5.0
    precontact_br_m: tuple[float, float, float] = (18.8, 0.0, -1.2)
    precontact_t_s: float = 20.0
    precontact_tolerance_m: float = 1.5
    precontact_settle_s: float = 2.0
    auto_engage: bool = True
    docking_timeout_margin_s: float = 30.0
    contact_confirm_s: float = 1.0
    window_hysteresis_m: float = 0.2
    window_exit_s: float = 0.5
    estimate_timeout_s: float = 1.0
    max_sigma_m: float = 2.0
    max_nis: float = 30.0
    divergence_s: float = 0.5
    breakaway_br_m: tuple[float, float, float] = (30.0, 0.0, -6.0)
    breakaway_t_s: float = 10.0
    auto_retry: bool = True
    max_rel_speed_mps: float = 5.0
    max_accel_mps2: float = 3.0
    max_step_m: float = 2.0
    max_range_m: float = 200.0
    lookahead_s: float = 1.0
    min_rate_hz: float = 10.0

    def check(self, key: str) -> None:
        """Raise :class:`ConfigError` on the first bad value."""
        _positive(f"{key}.t_f_s", self.t_f_s, 3600.0)
        for i, w in enumerate(self.window_m):
            _positive(f"{key}.window_m[{i}]", w, 100.0)
        for i, a in enumerate(self.receptacle_u_m):
            k = f"{key}.receptacle_u_m[{i}]"
            _require(abs(a) <= 50.0, k, a, "must be within 50 m of the UAV CG")
        _require(
            self.setpoint_mode in ("target", "acceleration"),
            f"{key}.setpoint_mode",
            self.setpoint_mode,
            '"target" | "acceleration"',
        )
        for i, q in enumerate(self.lqr_q):
            _positive(f"{key}.lqr_q[{i}]", q, 1e6)
        _positive(f"{key}.lqr_r", self.lqr_r, 1e6)
        for name in (
            "integral_limit_m_s",
            "precontact_t_s",
            "precontact_tolerance_m",
            "docking_timeout_margin_s",
            "estimate_timeout_s",
            "max_sigma_m",
            "max_nis",
            "breakaway_t_s",
            "max_rel_speed_mps",
            "max_accel_mps2",
            "max_step_m",
        ):
            _positive(f"{key}.{name}", getattr(self, name), 3600.0)
        for name in ("precontact_settle_s", "contact_confirm_s", "window_exit_s", "divergence_s"):
            v = getattr(self, name)
            _require(0.0 <= v <= 3600.0, f"{key}.{name}", v, "must be in 0..3600")
        _require(
            0.0 <= self.window_hysteresis_m <= 10.0,
            f"{key}.window_hysteresis_m",
            self.window_hysteresis_m,
            "must be in 0..10",
        )
        _positive(f"{key}.max_range_m", self.max_range_m, 10_000.0)
        _require(0.0 <= self.lookahead_s <= 60.0, f"{key}.lookahead_s", self.lookahead_s, "0..60")
        _require(
            10.0 <= self.min_rate_hz <= 1000.0,
            f"{key}.min_rate_hz",
            self.min_rate_hz,
            "must be 10..1000 (DESIGN.md: at least 10 Hz)",
        )
        for name in ("precontact_br_m", "breakaway_br_m"):
            v = getattr(self, name)
            norm = math.sqrt(sum(c * c for c in v))
            _require(
                norm <= self.max_range_m,
                f"{key}.{name}",
                list(v),
                f"must be within max_range_m = {self.max_range_m}",
            )


@dataclass(frozen=True)
class CompanionConfig:
    """The whole configuration."""

    link: LinkSection = field(default_factory=LinkSection)
    frames: FramesSection = field(default_factory=FramesSection)
    camera: CameraSection = field(default_factory=CameraSection)
    refuel: RefuelSection = field(default_factory=RefuelSection)
    guidance: GuidanceSection = field(default_factory=GuidanceSection)


# -- generic table -> dataclass conversion ---------------------------------------------------
T = TypeVar("T")


def _convert(tp: Any, value: Any, key: str) -> Any:
    """Check ``value`` against annotation ``tp``; return it converted."""
    origin, args = get_origin(tp), get_args(tp)
    if origin is types.UnionType:
        inner = [a for a in args if a is not type(None)]
        return None if value is None else _convert(inner[0], value, key)
    if tp is bool:
        _require(isinstance(value, bool), key, value, "must be true or false")
        return value
    if tp is int:
        _require(isinstance(value, int) and not isinstance(value, bool), key, value, "not an int")
        return value
    if tp is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        _require(ok and not math.isnan(float(value)), key, value, "must be a number")
        _require(math.isfinite(float(value)), key, value, "must be finite")
        return float(value)
    if tp is str:
        _require(isinstance(value, str), key, value, "must be a string")
        return value
    if origin is tuple:
        _require(isinstance(value, list), key, value, "must be an array")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        _require(len(value) == len(args), key, value, f"must have {len(args)} elements")
        return tuple(
            _convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is Mapping:
        _require(isinstance(value, dict), key, value, "must be a table")
        return {k: _convert(args[1], v, f"{key}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        _require(isinstance(value, dict), key, value, "must be a table")
        return _build(tp, value, key)  # type: ignore[arg-type]
    raise TypeError(f"unsupported field type {tp!r} at {key}")  # pragma: no cover


def _build(cls: type[T], table: dict[str, Any], prefix: str) -> T:
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    for k, v in table.items():
        if k not in names:
            key = f"{prefix}.{k}" if prefix else k
            raise _fail(key, v, f"unknown key (known: {', '.join(names)})")
    kwargs = {k: _convert(hints[k], v, f"{prefix}.{k}" if prefix else k) for k, v in table.items()}
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if check is not None:
        check(prefix)
    return obj


def parse_config(text: str, name: str = "config") -> CompanionConfig:
    """Parse and validate TOML ``text``; :class:`ConfigError` on the first problem."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: not valid TOML: {exc}") from exc
    return _build(CompanionConfig, doc, "")


def load_config(path: str | Path) -> CompanionConfig:
    """Load and validate a TOML config file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config file {str(p)!r}: {exc.strerror}") from exc
    return parse_config(text, name=str(p))
