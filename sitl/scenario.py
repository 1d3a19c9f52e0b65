"""Scenario files: TOML descriptions of a SITL run, validated on load.

Two scenarios ship in ``sitl/scenarios/``: ``refuel`` (thesis 2.12.3: Mach 0.65, 6000 m,
pre-contact 50 m behind and 10 m below the tanker, 10 Hz camera) and ``collision``
(thesis 3.1 and 3.5.1: terrain 700 m above sea level, the UAV 100 m above it, a 320x240
camera with f = 289.7 px at 10 fps, a second ICE-101 crossing on 4-D waypoints, two
balloons). A scenario is named by its file stem or given as a path.

Every section is a dataclass; unknown keys, wrong types and out-of-range values raise
:class:`ScenarioError` with the dotted key and the offending value, e.g.
``refuel.toml: camera.rate_hz = -1: must be > 0``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

__all__ = [
    "SCENARIO_DIR",
    "AtmosphereConfig",
    "BalloonConfig",
    "CameraConfig",
    "IntruderConfig",
    "Scenario",
    "ScenarioError",
    "SensorConfig",
    "WorldSection",
    "load_scenario",
    "parse_scenario",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
TURBULENCE = ("none", "light", "moderate")


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the key and the value."""


def _require(ok: bool, key: str, value: Any, why: str) -> None:
    if not ok:
        raise ScenarioError(f"{key} = {value!r}: {why}")


@dataclass(frozen=True)
class WorldSection:
    """Flight condition and geometry. Altitudes are above sea level, metres."""

    mach: float = 0.65
    altitude_m: float = 6000.0
    heading_deg: float = 0.0
    uav_offset_p_m: tuple[float, float, float] = (-50.0, 0.0, 10.0)
    terrain_altitude_m: float | None = None
    duration_s: float = 120.0

    def check(self, key: str) -> None:
        _require(0.1 <= self.mach <= 0.95, f"{key}.mach", self.mach, "must be in [0.1, 0.95]")
        _require(
            0 <= self.altitude_m <= 15000,
            f"{key}.altitude_m",
            self.altitude_m,
            "must be in [0, 15000]",
        )
        _require(self.duration_s > 0, f"{key}.duration_s", self.duration_s, "must be > 0")
        if self.terrain_altitude_m is not None:
            _require(
                self.terrain_altitude_m < self.altitude_m,
                f"{key}.terrain_altitude_m",
                self.terrain_altitude_m,
                "must be below the flight altitude",
            )


@dataclass(frozen=True)
class CameraConfig:
    """UAV camera: intrinsics (``f_px`` or ``hfov_deg``), mount in U, rate, image options."""

    width: int = 640
    height: int = 480
    f_px: float | None = None
    hfov_deg: float | None = None  # default 70 deg when neither is given
    rate_hz: float = 10.0
    mount_position_u_m: tuple[float, float, float] = (5.0, 0.0, -0.5)
    mount_euler_deg: tuple[float, float, float] = (0.0, 25.0, 0.0)  # psi, theta, phi in U
    jpeg_quality: int = 90
    markers: bool = True
    noise_sigma: float = 0.0
    blur_sigma_px: float = 0.0

    def check(self, key: str) -> None:
        _require(16 <= self.width <= 4096, f"{key}.width", self.width, "must be in [16, 4096]")
        _require(16 <= self.height <= 4096, f"{key}.height", self.height, "must be in [16, 4096]")
        _require(
            self.f_px is None or self.hfov_deg is None,
            f"{key}.f_px",
            self.f_px,
            "give f_px or hfov_deg, not both",
        )
        if self.f_px is not None:
            _require(self.f_px > 0, f"{key}.f_px", self.f_px, "must be > 0")
        if self.hfov_deg is not None:
            _require(
                0 < self.hfov_deg < 180, f"{key}.hfov_deg", self.hfov_deg, "must be in (0, 180)"
            )
        _require(0 < self.rate_hz <= 120, f"{key}.rate_hz", self.rate_hz, "must be in (0, 120]")
        _require(
            1 <= self.jpeg_quality <= 100,
            f"{key}.jpeg_quality",
            self.jpeg_quality,
            "must be in [1, 100]",
        )
        _require(self.noise_sigma >= 0, f"{key}.noise_sigma", self.noise_sigma, "must be >= 0")
        _require(
            self.blur_sigma_px >= 0, f"{key}.blur_sigma_px", self.blur_sigma_px, "must be >= 0"
        )

    @property
    def focal_px(self) -> float:
        """Focal length in pixels, from ``f_px`` or ``hfov_deg``."""
        if self.f_px is not None:
            return self.f_px
        hfov = 70.0 if self.hfov_deg is None else self.hfov_deg
        return self.width / 2.0 / math.tan(math.radians(hfov) / 2.0)


@dataclass(frozen=True)
class AtmosphereConfig:
    """Dryden turbulence level and the tanker wake switch."""

    turbulence: str = "light"
    wake: bool = True

    def check(self, key: str) -> None:
        _require(
            self.turbulence in TURBULENCE,
            f"{key}.turbulence",
            self.turbulence,
            f"must be one of {list(TURBULENCE)}",
        )


@dataclass(frozen=True)
class SensorConfig:
    """Sensor noise on what the emulated autopilot sends (truth is logged apart)."""

    noise: bool = True
    gps: str = "absolute"  # profile of the UAV's own GPS; the tanker link uses "relative"

    def check(self, key: str) -> None:
        _require(
            self.gps in ("absolute", "relative"),
            f"{key}.gps",
            self.gps,
            "must be 'absolute' or 'relative'",
        )


@dataclass(frozen=True)
class IntruderConfig:
    """An ICE-101 flying 4-D waypoints ``[t_s, x_m, y_m, z_m]`` (NED, E frame)."""

    model: str = "ICE101"
    waypoints: tuple[tuple[float, float, float, float], ...] = ()

    def check(self, key: str) -> None:
        _require(
            len(self.waypoints) >= 2,
            f"{key}.waypoints",
            self.waypoints,
            "need at least 2 waypoints [t, x, y, z]",
        )
        times = [w[0] for w in self.waypoints]
        _require(
            all(b > a for a, b in zip(times, times[1:], strict=False)),
            f"{key}.waypoints",
            times,
            "times must increase",
        )


@dataclass(frozen=True)
class BalloonConfig:
    """A static balloon at ``position_m`` (NED, E frame)."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 2.0

    def check(self, key: str) -> None:
        _require(self.radius_m > 0, f"{key}.radius_m", self.radius_m, "must be > 0")


@dataclass(frozen=True)
class Scenario:
    """A whole SITL run."""

    name: str
    seed: int = 0
    world: WorldSection = field(default_factory=WorldSection)
    camera: CameraConfig = field(default_factory=CameraConfig)
    atmosphere: AtmosphereConfig = field(default_factory=AtmosphereConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    tanker: bool = True
    intruder: tuple[IntruderConfig, ...] = ()
    balloon: tuple[BalloonConfig, ...] = ()


T = TypeVar("T")


def _convert(tp: Any, value: Any, key: str) -> Any:
    """Check ``value`` against the annotation ``tp``; return it in the field's type."""
    origin = get_origin(tp)
    args = get_args(tp)
    if origin in (types.UnionType,) or (origin is not None and str(origin) == "typing.Union"):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, key)
    if tp is bool:
        _require(isinstance(value, bool), key, value, "must be true or false")
        return value
    if tp is int:
        _require(
            isinstance(value, int) and not isinstance(value, bool), key, value, "must be an integer"
        )
        return value
    if tp is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        _require(ok and math.isfinite(float(value)), key, value, "must be a finite number")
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
    if dataclasses.is_dataclass(tp):
        _require(isinstance(value, dict), key, value, "must be a table")
        return _build(tp, value, key)  # type: ignore[arg-type]
    raise TypeError(f"unsupported field type {tp!r} at {key}")


def _build(cls: type[T], table: dict[str, Any], prefix: str) -> T:
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for k in table:
        if k not in names:
            key = f"{prefix}.{k}" if prefix else k
            raise ScenarioError(f"{key}: unknown key (known: {sorted(names)})")
    kwargs = {k: _convert(hints[k], v, f"{prefix}.{k}" if prefix else k) for k, v in table.items()}
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if check is not None:
        check(prefix)
    return obj


def parse_scenario(text: str, name: str = "scenario") -> Scenario:
    """Parse and validate scenario TOML text."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{name}: not valid TOML: {exc}") from exc
    doc.setdefault("name", name)
    try:
        scenario = _build(Scenario, doc, "")
    except ScenarioError as exc:
        raise ScenarioError(f"{name}: {exc}") from None
    for i, item in enumerate(scenario.intruder):
        item.check(f"intruder[{i}]")
    for i, b in enumerate(scenario.balloon):
        b.check(f"balloon[{i}]")
    return scenario


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``refuel``, ``collision``) or a TOML file path."""
    p = Path(name_or_path)
    if not p.suffix:
        p = SCENARIO_DIR / f"{name_or_path}.toml"
    if not p.exists():
        known = sorted(x.stem for x in SCENARIO_DIR.glob("*.toml"))
        raise ScenarioError(f"scenario {str(name_or_path)!r} not found (shipped: {known})")
    return parse_scenario(p.read_text(encoding="utf-8"), name=p.stem)
