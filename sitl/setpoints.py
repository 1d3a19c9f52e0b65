"""LOCAL_NED setpoints as the SITL autopilot receives them, and their validation.

A :class:`Setpoint` mirrors MAVLink's SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED:
position, velocity and acceleration of the UAV centre of gravity in the ERF (NED, metres,
m/s, m/s^2) and a ``type_mask`` whose set bits say which fields to *ignore*
(POSITION_TARGET_TYPEMASK):

====  =====  ==================================
bit   value  meaning when set
====  =====  ==================================
0-2   1-4    ignore x, y, z position
3-5   8-32   ignore vx, vy, vz velocity
6-8   64-256 ignore ax, ay, az acceleration
9     512    acceleration is a force (refused)
10    1024   ignore yaw
11    2048   ignore yaw rate
====  =====  ==================================

``3072`` (yaw and yaw rate ignored) therefore means position + velocity + acceleration,
the mask the companion streams (``DESIGN.md``). Fields that the mask ignores are not
validated and not used.

:func:`validate_setpoint` refuses a setpoint (returns a :class:`Refusal`) when a used field
is NaN or infinite, when it is outside the configured :class:`SetpointLimits` relative to
the tanker, or when the commanded position is inside the tanker's keep-out box (a box in
the tanker body frame TRF, so it follows the tanker's attitude).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from itertools import compress

import numpy as np
from numpy.typing import ArrayLike

from vision.geometry import FloatArray, rotation_from_euler

__all__ = [
    "IGNORE_ACCELERATION",
    "IGNORE_POSITION",
    "IGNORE_VELOCITY",
    "IGNORE_YAW",
    "IGNORE_YAW_RATE",
    "TYPE_MASK_FORCE",
    "TYPE_MASK_POS_VEL_ACC",
    "Refusal",
    "RefusalReason",
    "Setpoint",
    "SetpointError",
    "SetpointLimits",
    "TankerPose",
    "validate_setpoint",
]

IGNORE_POSITION = 0b000_000_111  # bits 0-2: x, y, z
IGNORE_VELOCITY = 0b000_111_000  # bits 3-5
IGNORE_ACCELERATION = 0b111_000_000  # bits 6-8
TYPE_MASK_FORCE = 1 << 9
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11
TYPE_MASK_POS_VEL_ACC = IGNORE_YAW | IGNORE_YAW_RATE  # 3072
_KNOWN_BITS = 0xFFF


class SetpointError(ValueError):
    """A setpoint could not be built (wrong shape or type_mask type); names the value."""


def _vec3(value: ArrayLike, name: str) -> FloatArray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):  # (the reshape only when needed: a 10 Hz stream builds five of these)
        v = v.reshape(-1)
        if v.shape != (3,):
            raise SetpointError(f"{name} must have 3 components (N, E, D); got {np.shape(value)}")
    return v


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED setpoint for the UAV centre of gravity.

    Attributes
    ----------
    time_s : float, s
        Simulation (autopilot) time at which the setpoint was received.
    position_e : ndarray, shape (3,), metres, ERF (NED)
    velocity_e : ndarray, shape (3,), m/s, ERF
    acceleration_e : ndarray, shape (3,), m/s^2, ERF
    type_mask : int
        MAVLink POSITION_TARGET_TYPEMASK (set bit = ignore that field).

    Non-finite values are accepted here (they arrive from the wire); they are refused by
    :func:`validate_setpoint` when the mask uses them.
    """

    time_s: float
    position_e: FloatArray
    velocity_e: FloatArray = field(default_factory=lambda: np.zeros(3))
    acceleration_e: FloatArray = field(default_factory=lambda: np.zeros(3))
    type_mask: int = TYPE_MASK_POS_VEL_ACC

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_e", _vec3(self.position_e, "position_e"))
        object.__setattr__(self, "velocity_e", _vec3(self.velocity_e, "velocity_e"))
        object.__setattr__(self, "acceleration_e", _vec3(self.acceleration_e, "acceleration_e"))
        m = self.type_mask
        if type(m) is not int:  # (a plain int, the usual case, needs neither test)
            if isinstance(m, bool) or not isinstance(m, int | np.integer):
                raise SetpointError(f"type_mask must be an integer; got {m!r}")
            object.__setattr__(self, "type_mask", int(m))

    @property
    def uses_position(self) -> np.ndarray:
        """Boolean mask, shape (3,): which of x, y, z position are commanded."""
        return _used_mask(self.type_mask, 0)

    @property
    def uses_velocity(self) -> np.ndarray:
        """Boolean mask, shape (3,): which of vx, vy, vz are commanded."""
        return _used_mask(self.type_mask, 3)

    @property
    def uses_acceleration(self) -> np.ndarray:
        """Boolean mask, shape (3,): which of ax, ay, az are commanded."""
        return _used_mask(self.type_mask, 6)


# "used" masks of a 3-bit ignore group, indexed by the group's value
_MASKS = tuple(np.array([not (g >> i) & 1 for i in range(3)], dtype=bool) for g in range(8))


_USED = tuple(tuple(bool(x) for x in mask) for mask in _MASKS)  # the same, as Python bools
_ALL_USED = _USED[0]


def _pick(vec: list[float], used: tuple[bool, ...]) -> list[float]:
    """The used components of a 3-vector (the vector itself when all three are used, as in
    the companion's stream: no compress and no new list)."""
    return vec if used is _ALL_USED else list(compress(vec, used))


def _used_mask(type_mask: int, shift: int) -> np.ndarray:
    """Which of the three fields starting at bit ``shift`` the mask uses (a fresh array)."""
    return _MASKS[(type_mask >> shift) & 7].copy()


@dataclass(frozen=True)
class TankerPose:
    """What the UAV autopilot knows of the tanker (from the datalink).

    Attributes
    ----------
    position_e : ndarray, shape (3,), metres, ERF (tanker CG)
    velocity_e : ndarray, shape (3,), m/s, ERF
    psi, theta, phi : float, rad
        Tanker 3-2-1 Euler angles relative to the ERF.
    """

    position_e: FloatArray
    velocity_e: FloatArray
    psi: float
    theta: float
    phi: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_e", _vec3(self.position_e, "position_e"))
        object.__setattr__(self, "velocity_e", _vec3(self.velocity_e, "velocity_e"))

    @property
    def R_e_t(self) -> FloatArray:
        """Rotation taking TRF coordinates to ERF coordinates, shape (3, 3)."""
        return rotation_from_euler(self.psi, self.theta, self.phi)

    def to_body(self, points_e: ArrayLike) -> FloatArray:
        """ERF points ``(N, 3)`` (or ``(3,)``) to TRF coordinates, shape ``(N, 3)``."""
        p = np.atleast_2d(np.asarray(points_e, dtype=np.float64))
        return np.asarray((p - self.position_e) @ self.R_e_t, dtype=np.float64)

    def point_to_body(self, point_e: list[float]) -> tuple[float, float, float]:
        """One ERF point (3 floats) in TRF coordinates: :meth:`to_body` in Python floats.

        ``R_e_t^T (p - p_T)`` as the three elementary rotations of
        :func:`vision.geometry.rotation_from_euler` undone in turn (yaw, pitch, roll); it
        equals :meth:`to_body` up to rounding.
        """
        tx, ty, tz = self.position_e.tolist()
        dx, dy, dz = point_e[0] - tx, point_e[1] - ty, point_e[2] - tz
        c, s = math.cos(self.psi), math.sin(self.psi)
        dx, dy = c * dx + s * dy, c * dy - s * dx
        c, s = math.cos(self.theta), math.sin(self.theta)
        dx, dz = c * dx - s * dz, s * dx + c * dz
        c, s = math.cos(self.phi), math.sin(self.phi)
        return dx, c * dy + s * dz, c * dz - s * dy


@dataclass(frozen=True)
class SetpointLimits:
    """Bounds a setpoint must satisfy, all relative to the tanker.

    Attributes
    ----------
    max_range_m : float, m
        Largest distance between the commanded position and the tanker CG.
    max_relative_speed_mps : float, m/s
        Largest ``|v_setpoint - v_tanker|``.
    max_acceleration_mps2 : float, m/s^2
        Largest ``|a_setpoint|``.
    keep_out_min_t, keep_out_max_t : ndarray, shape (3,), metres, TRF
        Corners of the tanker keep-out box. The default encloses the KC-135 of
        ``aircraft/KC135/features.toml`` (nose 19.5 m ahead of the CG, tail cone 21 m
        behind, wing tips at +-19.9 m, fin tip 9 m above, nacelles 2.6 m below) with a 1 m
        margin; the refueling window (27.2 m behind, 7.9 m below) is outside it.
    """

    max_range_m: float = 300.0
    max_relative_speed_mps: float = 15.0
    max_acceleration_mps2: float = 5.0
    keep_out_min_t: FloatArray = field(default_factory=lambda: np.array([-22.0, -21.0, -10.0]))
    keep_out_max_t: FloatArray = field(default_factory=lambda: np.array([20.5, 21.0, 3.6]))

    def __post_init__(self) -> None:
        for name in ("max_range_m", "max_relative_speed_mps", "max_acceleration_mps2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise SetpointError(f"{name} must be positive and finite; got {v!r}")
        lo = _vec3(self.keep_out_min_t, "keep_out_min_t")
        hi = _vec3(self.keep_out_max_t, "keep_out_max_t")
        if not np.all(lo < hi):
            raise SetpointError(f"keep-out box needs min < max; got {lo.tolist()} {hi.tolist()}")
        object.__setattr__(self, "keep_out_min_t", lo)
        object.__setattr__(self, "keep_out_max_t", hi)


class RefusalReason(enum.Enum):
    """Why a setpoint was refused."""

    BAD_TYPE_MASK = "bad type_mask"
    NON_FINITE = "non-finite value"
    POSITION_OUT_OF_RANGE = "position out of range"
    VELOCITY_OUT_OF_RANGE = "velocity out of range"
    ACCELERATION_OUT_OF_RANGE = "acceleration out of range"
    INSIDE_TANKER = "position inside the tanker keep-out box"


@dataclass(frozen=True)
class Refusal:
    """A refused setpoint: the reason and a message naming the offending value."""

    reason: RefusalReason
    message: str


def validate_setpoint(sp: Setpoint, tanker: TankerPose, limits: SetpointLimits) -> Refusal | None:
    """Check a setpoint; ``None`` if acceptable, else the :class:`Refusal`.

    Checks, in order: the type_mask (only bits 0-11, no force bit, at least one of
    position/velocity/acceleration used), finiteness of the used fields, the
    :class:`SetpointLimits` bounds on the used fields, and the keep-out box (only when all
    three position components are used: a partial position has no point to test).
    """
    m = sp.type_mask
    if m < 0 or m & ~_KNOWN_BITS:
        return Refusal(RefusalReason.BAD_TYPE_MASK, f"type_mask {m} has unknown bits set")
    if m & TYPE_MASK_FORCE:
        return Refusal(RefusalReason.BAD_TYPE_MASK, f"type_mask {m} asks for force (bit 9)")
    if (m & 0x1FF) == 0x1FF:  # position, velocity and acceleration all ignored
        return Refusal(RefusalReason.BAD_TYPE_MASK, f"type_mask {m} ignores every field")
    # 3-vectors: Python floats cost a fraction of numpy's small-array calls here, and the
    # used components are picked by itertools.compress (no generator frames; _pick)
    up, uv, ua = _USED[m & 7], _USED[(m >> 3) & 7], _USED[(m >> 6) & 7]
    pos, vel, acc = sp.position_e.tolist(), sp.velocity_e.tolist(), sp.acceleration_e.tolist()
    pos_u, vel_u, acc_u = _pick(pos, up), _pick(vel, uv), _pick(acc, ua)
    for name, vec, vec_u in (
        ("position_e", pos, pos_u),
        ("velocity_e", vel, vel_u),
        ("acceleration_e", acc, acc_u),
    ):
        if not all(map(math.isfinite, vec_u)):
            return Refusal(RefusalReason.NON_FINITE, f"{name} = {vec} is not finite")
    tp, tv = tanker.position_e.tolist(), tanker.velocity_e.tolist()
    dist = math.dist(pos_u, _pick(tp, up))
    if dist > limits.max_range_m:
        return Refusal(
            RefusalReason.POSITION_OUT_OF_RANGE,
            f"position_e = {pos} is {dist:.1f} m from the tanker (limit {limits.max_range_m:g} m)",
        )
    speed = math.dist(vel_u, _pick(tv, uv))
    if speed > limits.max_relative_speed_mps:
        return Refusal(
            RefusalReason.VELOCITY_OUT_OF_RANGE,
            f"velocity_e = {vel} differs from the tanker's by "
            f"{speed:.2f} m/s (limit {limits.max_relative_speed_mps:g} m/s)",
        )
    acc_norm = math.hypot(*acc_u)
    if acc_norm > limits.max_acceleration_mps2:
        return Refusal(
            RefusalReason.ACCELERATION_OUT_OF_RANGE,
            f"acceleration_e = {acc} has magnitude "
            f"{acc_norm:.2f} m/s^2 (limit {limits.max_acceleration_mps2:g} m/s^2)",
        )
    if all(up):
        x, y, z = tanker.point_to_body(pos)
        (x0, y0, z0), (x1, y1, z1) = limits.keep_out_min_t.tolist(), limits.keep_out_max_t.tolist()
        if x0 < x < x1 and y0 < y < y1 and z0 < z < z1:
            return Refusal(
                RefusalReason.INSIDE_TANKER,
                f"position_e = {pos} is at {[round(x, 2), round(y, 2), round(z, 2)]} m in "
                "the tanker body frame, inside the keep-out box",
            )
    return None
