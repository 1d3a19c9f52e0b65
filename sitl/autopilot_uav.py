r"""Guided mode of the ICE-101's emulated autopilot: LQR tracking of LOCAL_NED setpoints.

The law follows thesis eq 28-36. The design state is

.. math::

    \tilde Z = \left[ \tilde V, \tilde\alpha, \tilde\beta, \tilde p, \tilde q, \tilde r,
    \tilde\psi, \tilde\theta, \tilde\varphi, e_P, \int e_P\,dt, \tilde\delta \right]^T

with the first nine the eq 2 states minus their trim (and minus the feed-forward, below),
``e_P`` the position error of the UAV centre of gravity with respect to its target in the
PRF (eq 27; its heading psi0 is the heading of the trim the law was designed at, the
tanker's straight-and-level course of eq 29 -- not the tanker's instantaneous yaw, which
wanders in turbulence), the integral states of eq 28, and the commanded deflections
``delta`` of the virtual inputs (:class:`Mixer`) with their actuator outputs. The linear
model ``(A, B)`` is the JSBSim linearization at the refueling trim
(:func:`sitl.lqr.linearize_aircraft`, central differences through
:class:`sitl.fdm.Aircraft`); the gain is an LQR (eq 32-34) whose input is the deflection
*rate*, so that the actuator rate limits (90-120 deg/s) and lags (0.05 s) of the ICE-101
are part of the design (:func:`design_guided`). Written as eq 35-36 the law is

.. math::

    \dot\delta = -K_d \tilde Z_{1-9} - K_p e_P - K_i \int e_P\,dt - K_\delta \tilde\delta,
    \qquad u = u_0 + \delta .

Measurements. ``V, alpha, beta`` are taken from the earth-relative velocity in body axes
(INS/GPS), not the air data: in still air, where the model is linearized, they agree; in
turbulence the air-relative angles would feed the gusts into high-gain loops.

Targets. Each accepted :class:`~sitl.setpoints.Setpoint` defines a target extrapolated in
time, ``p(t) = p_sp + v (t - t_sp) + a (t - t_sp)^2 / 2``. Axes whose velocity the type_mask
ignores use the tanker's velocity; ignored accelerations are zero; axes whose position is
ignored continue the previous target's extrapolation (a velocity-only setpoint makes that
axis a velocity loop, without a jump). A jump between the previous target and a new
setpoint fades in with time constant ``smoothing_s`` (jumps below ``smoothing_min_m`` are
applied at once: they are the update of a moving target, not a step).

Feed-forward. A target velocity different from the trim velocity and a target acceleration
are turned into a reference state offset ``dx_ff`` and input ``u_ff`` by the weighted
least-norm solution of the linear model's equilibrium conditions: for velocity, dynamics
rows zero and position rows equal to ``v - v_trim`` (a steady climb, side-step or speed
change); for acceleration, dynamics rows equal to the rate of change of the velocity
reference state and position rows zero.

Gust feed-forward (from measured air data). The wind along the body axes is the
earth-relative velocity (INS) minus the air-relative one (air data: ``V, alpha, beta``),
low-passed (``gust_filter_s``) and clipped (``gust_max_mps``). Its reference offsets come
from the same equilibrium conditions with the gust input matrix ``B_w`` of the JSBSim
linearization (:func:`sitl.lqr.linearize_gust`): dynamics rows ``-B_w w``, position rows
zero, i.e. the attitude and trim in which the wind leaves the aircraft unaccelerated on
its course (an updraft of 1 m/s: nose down by 1/V rad, so that the air-relative angle of
attack and the lift stay at trim). Without it the law only saw a gust once it had moved
the aircraft. With it (and the along-track and lateral weights it allowed, see
:class:`GuidedConfig`) the docking-path RMS in light turbulence fell from 0.114 to 0.092 m
(0.088 to 0.059 m with a steady tanker) and in moderate turbulence from 0.254 to 0.197 m
(``python -m sitl.bench dynamics``, seed 0; unfiltered, 0.081 m light, but it departed in
moderate turbulence on seeds 2 and 10: ``gust_filter_s``).

Evaluation. The feed-forward terms are folded into the gain (``K_y``, ``w0`` of
:class:`UavGuidedAutopilot`), so each update is one product of a (m, 36) gain with
``[x - x0, e_P, int e_P, delta_c, delta_a, v, a, w]``, the same law as eq 35-36 with the
offsets ``dx_ff, u_ff`` subtracted (equal up to float rounding).

Safety. Setpoints are checked by :func:`sitl.setpoints.validate_setpoint` against the
tanker pose; refusals are logged (``logging``, logger ``sitl.autopilot_uav``) and counted,
and the previous target is kept. The position error fed to the law is clipped per axis
(``max_error_m``; thesis 2.9: large errors would leave the small-perturbation range), the
deflection rates and positions are clipped to the actuator limits, and the integral is
frozen while anything saturates (conditional-integration anti-windup); it also runs only
while an axis' error is inside ``integral_band_m`` (integral separation, which keeps a 1 m
step from overshooting). The target velocity is kept within ``max_velocity_error_mps`` of
the UAV's own and the target acceleration within ``max_accel_mps2`` (a leash: a large
velocity error otherwise rate-saturates the pitch effectors into a divergent pitch
oscillation). When no setpoint has been accepted for ``timeout_s``, the autopilot raises
:attr:`UavGuidedAutopilot.timed_out` and holds formation: the target becomes the tanker
position plus the relative position the target had got to (no position jump), moving with the
tanker's velocity, with zero acceleration (wings level).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from sitl import guided_law
from sitl.fdm import Aircraft, TrimResult
from sitl.held_law import HeldLaw
from sitl.lqr import (
    LqrError,
    augment_integral,
    linearize_aircraft,
    linearize_gust,
    lqr,
)
from sitl.packed import packed_buffer
from sitl.setpoints import (
    RefusalReason,
    Setpoint,
    SetpointLimits,
    TankerPose,
    validate_setpoint,
)
from sitl.state import FlightState
from vision.geometry import FloatArray, rotation_z

__all__ = [
    "ICE101_MIXER",
    "GuidedConfig",
    "GuidedDesign",
    "LinearModel",
    "Mixer",
    "UavGuidedAutopilot",
    "design_guided",
    "guided_autopilot_for",
    "linear_model_for",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Mixer:
    """Virtual control inputs of the design and their mixing onto the aircraft's controls.

    A two-sided virtual input adds ``gain * v`` to each listed control; a one-sided pair
    (``pairs``) sends ``max(v, 0)`` to its first control and ``max(-v, 0)`` to its second,
    so two surfaces that only deflect one way act as one odd (two-sided) effector.
    Controls of the aircraft that no virtual input drives stay at their trim value.

    Attributes
    ----------
    names : tuple of str, length m
        Virtual input names.
    linear : dict
        ``{virtual name: ((control, gain), ...)}`` for the two-sided inputs.
    pairs : dict
        ``{virtual name: (positive-side control, negative-side control)}``.
    lo, hi : tuple of float, length m
        Virtual input position limits (normalized command units).
    rate : tuple of float, length m
        Virtual input rate limits, per second.
    lag_s : tuple of float, length m
        Time constants of the first-order actuators behind each virtual input, s.
    """

    names: tuple[str, ...]
    linear: dict[str, tuple[tuple[str, float], ...]]
    pairs: dict[str, tuple[str, str]]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    rate: tuple[float, ...]
    lag_s: tuple[float, ...] = ()

    def matrices(
        self, trim: Mapping[str, float]
    ) -> tuple[tuple[str, ...], FloatArray, FloatArray, FloatArray, FloatArray]:
        """The mixing as arrays: ``raw = base + L v + P max(v, 0) + N max(-v, 0)``.

        Returns the control names (order of ``raw``), ``base`` (trim, shape (c,)) and
        ``L``, ``P``, ``N`` (shape (c, m)); equivalent to :meth:`controls`.
        """
        names = tuple(trim)
        index = {n: k for k, n in enumerate(names)}
        c, m = len(names), len(self.names)
        L, P, N = np.zeros((c, m)), np.zeros((c, m)), np.zeros((c, m))
        for j, name in enumerate(self.names):
            if name in self.pairs:
                pos, neg = self.pairs[name]
                P[index[pos], j] = 1.0
                N[index[neg], j] = 1.0
            else:
                for control, gain in self.linear[name]:
                    L[index[control], j] += gain
        base = np.array([float(trim[n]) for n in names])
        return names, base, L, P, N

    def controls(self, v: ArrayLike, trim: Mapping[str, float]) -> dict[str, float]:
        """Per-control normalized commands for virtual inputs ``v`` (shape (m,)) about trim."""
        vv = np.asarray(v, dtype=np.float64).reshape(-1)
        out = dict(trim)
        for name, value in zip(self.names, vv, strict=True):
            if name in self.pairs:
                pos, neg = self.pairs[name]
                out[pos] = trim[pos] + max(float(value), 0.0)
                out[neg] = trim[neg] + max(-float(value), 0.0)
            else:
                for control, gain in self.linear[name]:
                    out[control] = out[control] + gain * float(value)
        return out


#: The ICE-101 mixing (thesis eq 3-4 effectors). Throttle; symmetric and differential
#: trailing-edge elevons; pitch flap; differential all-moving tips (yaw) and differential
#: spoiler-slot deflectors (roll) as one-sided pairs. The leading-edge flaps are held at
#: trim (they are a lift/drag device with the slowest actuator). Limits from
#: ``aircraft/ICE101/ICE101.xml``: elevons and pitch flap +-30 deg at 100 deg/s (3.3 per s
#: normalized; the symmetric and differential elevon share the range as 0.6 + 0.4), tips
#: 0..60 deg at 90 deg/s (1.5 per s), deflectors 0..60 deg at 120 deg/s (2 per s).
ICE101_MIXER = Mixer(
    names=("throttle", "elevon", "elevon_diff", "pitch_flap", "tips_diff", "ssd_diff"),
    linear={
        "throttle": (("throttle", 1.0),),
        "elevon": (("tee_r", 1.0), ("tee_l", 1.0)),
        "elevon_diff": (("tee_r", 1.0), ("tee_l", -1.0)),
        "pitch_flap": (("pf", 1.0),),
    },
    pairs={"tips_diff": ("amt_r", "amt_l"), "ssd_diff": ("ssd_r", "ssd_l")},
    lo=(-1.0, -0.6, -0.4, -1.0, -1.0, -1.0),
    hi=(1.0, 0.6, 0.4, 1.0, 1.0, 1.0),
    rate=(1.0, 3.3, 3.3, 3.3, 1.5, 2.0),
    lag_s=(0.2, 0.05, 0.05, 0.05, 0.05, 0.05),
)


@dataclass(frozen=True)
class LinearModel:
    """Linearization of the UAV about a straight-and-level trim (thesis eq 31).

    Attributes
    ----------
    A : ndarray, shape (12, 12)
        Jacobian of the eq 2 state derivative with respect to the state
        ``[V, alpha, beta, p, q, r, psi, theta, phi, x_P, y_P, z_P]`` (SI, rad; positions in
        the PRF relative to the trim motion).
    B : ndarray, shape (12, m)
        Jacobian with respect to the inputs ``input_names``.
    x0 : ndarray, shape (9,)
        Trim values of the nine dynamic states (``psi`` is the trim heading).
    u0 : ndarray, shape (m,)
        Trim values of the virtual inputs (zero for a :class:`Mixer` about trim).
    input_names : tuple of str, length m
        Virtual input names (:attr:`Mixer.names`).
    u_min, u_max : ndarray, shape (m,)
        Input position limits (the actuator ranges seen through the mixer).
    u_rate : ndarray, shape (m,)
        Input rate limits (units per second); ``inf`` for none.
    trim_controls : dict
        The aircraft's trimmed normalized commands, by control name.
    B_w : ndarray, shape (12, 3), optional
        Gust input matrix: the state-derivative per m/s of wind (air-mass velocity relative
        to the earth) along the body axes (:func:`sitl.lqr.linearize_gust`); zeros when
        not given (no gust feed-forward).
    """

    A: FloatArray
    B: FloatArray
    x0: FloatArray
    u0: FloatArray
    input_names: tuple[str, ...]
    u_min: FloatArray
    u_max: FloatArray
    u_rate: FloatArray
    trim_controls: dict[str, float] = field(default_factory=dict)
    B_w: FloatArray | None = None

    def __post_init__(self) -> None:
        m = len(self.input_names)
        if self.B_w is None:
            object.__setattr__(self, "B_w", np.zeros((12, 3)))
        shapes = {
            "B_w": (12, 3),
            "A": (12, 12),
            "B": (12, m),
            "x0": (9,),
            "u0": (m,),
            "u_min": (m,),
            "u_max": (m,),
            "u_rate": (m,),
        }
        for name, shape in shapes.items():
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != shape:
                raise LqrError(f"LinearModel.{name} must have shape {shape}; got {v.shape}")
            object.__setattr__(self, name, v)
        if not np.all(self.u_min < self.u_max):
            raise LqrError(f"u_min must be below u_max; got {self.u_min} and {self.u_max}")

    @property
    def v_trim_p(self) -> FloatArray:
        """Trim velocity of the centre of gravity in the PRF, shape (3,), m/s."""
        V, alpha, beta = self.x0[:3]
        theta = self.x0[7]
        gamma = theta - alpha
        return np.array([V * np.cos(gamma) * np.cos(beta), 0.0, -V * np.sin(gamma)])


def _input_bounds(
    aircraft: Aircraft, mixer: Mixer, trim: Mapping[str, float]
) -> tuple[FloatArray, FloatArray]:
    """Deviation bounds of each virtual input: its own range cut to the controls' ranges."""
    lo = np.array(mixer.lo, dtype=np.float64)
    hi = np.array(mixer.hi, dtype=np.float64)
    for k, name in enumerate(mixer.names):
        if name in mixer.pairs:
            pos, neg = mixer.pairs[name]
            hi[k] = min(hi[k], aircraft.control_range(pos)[1] - trim[pos])
            lo[k] = max(lo[k], -(aircraft.control_range(neg)[1] - trim[neg]))
            continue
        for control, gain in mixer.linear[name]:
            c_lo, c_hi = aircraft.control_range(control)
            a, b = sorted(((c_lo - trim[control]) / gain, (c_hi - trim[control]) / gain))
            lo[k], hi[k] = max(lo[k], a), min(hi[k], b)
    return lo, hi


def linear_model_for(
    aircraft: Aircraft, trim: TrimResult, mixer: Mixer = ICE101_MIXER
) -> LinearModel:
    """JSBSim linearization of ``aircraft`` at ``trim`` through ``mixer`` (thesis eq 31).

    Uses :func:`sitl.lqr.linearize_aircraft` (central differences of
    :meth:`sitl.fdm.Aircraft.derivatives`, virtual-input steps 1e-3) and the gust input
    matrix (:func:`sitl.lqr.linearize_gust`); the aircraft is re-trimmed afterwards.
    """
    trim_controls = dict(trim.controls)
    m = len(mixer.names)
    A, B = linearize_aircraft(
        aircraft,
        trim,
        lambda v: mixer.controls(v, trim_controls),
        np.zeros(m),
        np.full(m, 1e-3),
    )
    B_w = linearize_gust(aircraft, trim, trim_controls)
    lo, hi = _input_bounds(aircraft, mixer, trim_controls)
    x0 = trim.state.thesis_vector()[:9]
    return LinearModel(
        A=A,
        B=B,
        x0=x0,
        u0=np.zeros(m),
        input_names=mixer.names,
        u_min=lo,
        u_max=hi,
        u_rate=np.array(mixer.rate, dtype=np.float64),
        trim_controls=trim_controls,
        B_w=B_w,
    )


@dataclass(frozen=True)
class GuidedConfig:
    """Tuning and safety settings of guided mode.

    Attributes
    ----------
    q_state : ndarray, shape (9,)
        LQR weights on the dynamic-state deviations ``V, alpha, ..., phi`` (1 / unit^2).
    q_position : ndarray, shape (3,)
        Weights on the PRF position error (1 / m^2).
    q_integral : ndarray, shape (3,)
        Weights on the integral of the position error (1 / (m s)^2).
    r_input : ndarray, shape (m,) or scalar
        Input weights, applied to the inputs normalized by their position range.
    r_rate : float
        Weight on the deflection rates normalized by the actuator rate limits.

    Default weights: position 6 / 10 / 6.25 cm (x, y, z), integrals 1.84 times that
    (m s), ``r_rate`` 1. Without the gust feed-forward, tighter weights tracked the
    refueling window better in light turbulence (0.106 m RMS on the docking path with
    8 / 6 / 5 cm and ``r_rate`` 2, against 0.114 m) but rate-saturated the effectors and
    departed in moderate turbulence on some seeds (the lateral 6 cm on seed 1; a vertical
    5 cm with ``r_rate`` 1 on seed 0). With it, 6 / 10 cm along-track and lateral (8 /
    12.5 cm before) flew seeds 0-15 in moderate turbulence; a vertical 5 cm still departed
    (seeds 0, 2, 10), so the vertical weight stays.
    timeout_s : float, s
        Setpoint silence after which the formation hold starts.
    max_error_m : float, m
        Per-axis clip of the position error seen by the law.
    max_integral_ms : float, m s
        Per-axis clamp of the integral state.
    integral_band_m : float, m
        The integral of an axis runs only while that axis' error is inside this band
        (integral separation): a setpoint step then settles on the proportional and
        derivative terms and the integral only removes the small steady-state error, which
        keeps the step overshoot low.
    inertial_velocity : bool
        Feed back ``V, alpha, beta`` computed from the earth-relative velocity in body axes
        (what GPS/INS measure) instead of the air-relative ones. In still air, where the
        model is linearized, the two are the same; in turbulence the air-relative angles
        carry the gusts straight into high-gain feedback (about 100 per rad of sideslip
        on the tips), which rate-saturates the actuators and departs the aircraft in
        light Dryden turbulence, while the inertial ones keep the position loop smooth.
    smoothing_s : float, s
        Time constant with which the jump between the previous target (extrapolated) and a
        new setpoint fades in; 0 applies setpoints at once. A stream that moves smoothly
        (consistent position, velocity, acceleration) is followed without lag; jumps
        (a position step, setpoint jitter from a tanker bouncing in turbulence) are eased
        in, which keeps the surfaces off their rate limits.
    smoothing_min_m : float, m
        Jumps up to this size (the norm of the position jump) are applied at once, jumps
        of twice this size or more fade in with the full ``smoothing_s``, with the time
        constant growing linearly in between. A setpoint stream that follows a moving
        tanker disagrees with the previous setpoint's extrapolation by a few centimetres
        at every update (the window heaves with the tanker's pitch); fading those in
        made the target lag the window by about 7 cm rms in light turbulence, while
        real steps (decimetres and more) still fade in. 0 fades every jump.
    gust_feedforward : float
        Gain of the gust feed-forward (1: the equilibrium offsets of the measured wind;
        0: off). See the module docstring.
    gust_filter_s : float, s
        Time constant of the first-order low-pass on the measured wind (0: none). The
        JSBSim Dryden gusts carry energy up to the step rate; fed raw, they drove the
        pitch effectors into rate saturation and a pitch divergence in moderate turbulence
        on two of 16 seeds (0.05-0.15 s did not cure seed 10); 0.2 and 0.25 s flew seeds
        0-15 in moderate turbulence without departure, at 0.093 / 0.092 m against 0.081 m
        RMS unfiltered on the light-turbulence docking path (seed 0; 0.25 s with the
        default weights).
    gust_max_mps : float, m/s
        Per-axis clip of the filtered wind fed forward (moderate turbulence is about
        2.2 m/s rms): beyond it the offsets would leave the small-perturbation range.
    max_velocity_error_mps : float, m/s
        Velocity leash (0: off): per ERF axis, the target velocity the law is given (its
        feed-forward ``dx_ff, u_ff`` and, through them, the velocity error of eq 35) is kept
        within this of the UAV's measured velocity, as :attr:`max_error_m` bounds the
        position error (thesis 2.9: the linear design holds for small perturbations).
        Without it a vertical-velocity step of 1.5 m/s in the setpoint stream (calm air,
        a consistent descending target) rate-saturated the elevons and pitch flap and
        diverged in pitch within 1.5 s; 1 m/s steps still settled. With 1 m/s, steps of
        3 m/s either way peak at 0.45 rad/s pitch rate and settle (a target running
        away at 6 m/s still departs: with both errors at their clips the law saturates).
        A real guided mode does the same: ArduPilot's position controller limits the
        velocity and acceleration it asks for (its leash). Cost: on the moderate-turbulence
        docking path, seeds 0-15, mean RMS 0.189 against 0.181 m without, worst peak error
        0.77 against 0.58 m; nothing in light turbulence; the 1 m vertical step overshoots
        12% against 3%.
    max_accel_mps2 : float, m/s^2
        Per-axis clip of the target acceleration fed forward (0: off); 0.3 g, above what
        the docking path and the tanker's motion in moderate turbulence ask for (2 m/s^2
        raised that mean RMS to 0.192 m).
    update_every : int
        The law runs on every ``update_every``-th call and holds its commands in between
        (1: every 120 Hz world step; default 2: 60 Hz, which flies the benchmarks to the
        same numbers as 120 Hz at half the cost).
    limits : SetpointLimits
        Setpoint acceptance bounds.
    """

    q_state: FloatArray = field(
        default_factory=lambda: (
            1.0 / np.array([2.0, 0.05, 0.02, 0.03, 0.1, 0.03, 0.05, 0.05, 0.05]) ** 2
        )
    )
    q_position: FloatArray = field(default_factory=lambda: 1.0 / np.array([0.06, 0.1, 0.0625]) ** 2)
    q_integral: FloatArray = field(
        default_factory=lambda: 1.0 / (1.84 * np.array([0.06, 0.1, 0.0625])) ** 2
    )
    r_rate: float = 1.0
    r_input: FloatArray | float = field(
        default_factory=lambda: np.array([300.0, 300.0, 300.0, 300.0, 3000.0, 3000.0])
    )
    timeout_s: float = 1.0
    max_error_m: float = 0.5
    max_integral_ms: float = 20.0
    integral_band_m: float = 0.2
    inertial_velocity: bool = True
    smoothing_s: float = 0.3
    smoothing_min_m: float = 0.1
    update_every: int = 2
    gust_feedforward: float = 1.0
    gust_filter_s: float = 0.25
    gust_max_mps: float = 3.0
    max_velocity_error_mps: float = 1.0
    max_accel_mps2: float = 3.0
    limits: SetpointLimits = field(default_factory=SetpointLimits)

    def __post_init__(self) -> None:
        for name in ("timeout_s", "max_error_m", "max_integral_ms", "integral_band_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"GuidedConfig.{name} must be positive and finite; got {v!r}")
        if isinstance(self.update_every, bool) or int(self.update_every) < 1:
            raise ValueError(f"GuidedConfig.update_every must be >= 1; got {self.update_every!r}")
        if not (np.isfinite(self.smoothing_s) and self.smoothing_s >= 0.0):
            raise ValueError(f"GuidedConfig.smoothing_s must be >= 0; got {self.smoothing_s!r}")
        for name in ("gust_feedforward", "gust_filter_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"GuidedConfig.{name} must be >= 0 and finite; got {v!r}")
        if not (np.isfinite(self.gust_max_mps) and self.gust_max_mps > 0.0):
            raise ValueError(
                f"GuidedConfig.gust_max_mps must be positive; got {self.gust_max_mps!r}"
            )
        for name in ("max_velocity_error_mps", "max_accel_mps2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"GuidedConfig.{name} must be >= 0 and finite (0: off); got {v!r}")
        if not (np.isfinite(self.smoothing_min_m) and self.smoothing_min_m >= 0.0):
            raise ValueError(
                f"GuidedConfig.smoothing_min_m must be >= 0; got {self.smoothing_min_m!r}"
            )


@dataclass(frozen=True)
class GuidedDesign:
    """A guided-mode design: the model, the LQR gain and the feed-forward maps.

    Attributes
    ----------
    model : LinearModel
    mixer : Mixer
    K : ndarray, shape (m, 15 + 2 m)
        Rate gain on ``[dx (9), e_P (3), integral of e_P (3), delta_c - u_ref (m),
        delta_a - u_ref (m)]`` (eq 34-35 with the commanded deflections and the actuator
        outputs appended, see :func:`design_guided`).
    poles : ndarray, shape (15 + 2 m,), complex
        Closed-loop eigenvalues of the design model, 1/s.
    F_v : ndarray, shape (9 + m, 3)
        ``[dx_ff; u_ff]`` per unit velocity offset (PRF, m/s) from the trim velocity.
    F_a : ndarray, shape (9 + m, 3)
        ``[dx_ff; u_ff]`` per unit target acceleration (PRF, m/s^2).
    F_g : ndarray, shape (9 + m, 3)
        ``[dx_ff; u_ff]`` per m/s of measured wind along the body axes (gust feed-forward;
        zeros when the model has no gust matrix).
    """

    model: LinearModel
    mixer: Mixer
    K: FloatArray
    poles: np.ndarray
    F_v: FloatArray
    F_a: FloatArray
    F_g: FloatArray


def _feedforward_maps(
    model: LinearModel, w_x: FloatArray, w_u: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Weighted least-norm equilibrium maps for velocity, acceleration and gust feed-forward.

    Each map solves ``[A_x B] [dx; u] = rhs`` (the 12 rows of the linear model, eq 31) for
    the ``[dx; u]`` of least weighted norm: velocity, position rows ``v - v_trim``;
    acceleration, dynamics rows ``d/dt dx_ff``; gust, dynamics rows ``-B_w w`` and position
    rows zero (the state and trim offset in which a steady wind ``w`` leaves the aircraft
    in unaccelerated flight on its course: for an updraft, nose down by ``w / V`` so that
    the air-relative angle of attack, and with it the lift, stays at trim).
    """
    A, B = model.A, model.B
    M = np.hstack([A[:, :9], B])  # rows: 9 dynamics + 3 position rates; cols: dx (9), du (m)
    W_inv = np.diag(1.0 / np.concatenate([w_x, w_u]))
    G = W_inv @ M.T @ np.linalg.inv(M @ W_inv @ M.T)  # z = G rhs minimizes z^T W z
    rhs_v = np.zeros((12, 3))
    rhs_v[9:, :] = np.eye(3)
    F_v = G @ rhs_v
    rhs_a = np.zeros((12, 3))
    rhs_a[:9, :] = F_v[:9, :]  # d/dt dx_ff = F_v[:9] a
    F_a = G @ rhs_a
    B_w = model.B_w if model.B_w is not None else np.zeros((12, 3))
    rhs_g = -B_w.copy()
    rhs_g[9:, :] = 0.0
    F_g = G @ rhs_g
    return F_v, F_a, F_g


def design_guided(
    model: LinearModel, config: GuidedConfig, mixer: Mixer = ICE101_MIXER
) -> GuidedDesign:
    r"""LQR gain (eq 32-34) and feed-forward maps for ``model`` with ``config`` weights.

    The design state is eq 28 with the integral states, extended by the commanded
    deflections ``delta_c`` of the virtual inputs and the outputs ``delta_a`` of their
    first-order actuators (time constants :attr:`Mixer.lag_s`); the design input is the
    command rate ``w``:

    .. math::

        \dot{\tilde Z} = A \tilde Z + B \delta_a, \quad
        \dot\delta_a = (\delta_c - \delta_a) / \tau, \quad \dot\delta_c = w,

        J = \int \tilde Z^T Q \tilde Z + \delta_c^T R_\delta \delta_c + w^T R_w w \, dt .

    ``R_delta = diag(r_input / span^2)`` weighs deflections normalized by their range
    (Bryson's rule); ``R_w = diag(r_rate / rate_limit^2)`` weighs command rates normalized
    by the actuator rate limits, so the law asks for rates the actuators can deliver (a
    position-only design rate-saturated in gusts and lost the aircraft), and the actuator
    lag is in the loop it was designed for (a design without it, evaluated with the lag,
    had a least-damped mode of zeta = 0.23 at the vertical gain used here and departed in
    moderate turbulence).
    """
    m = len(model.input_names)
    C = np.zeros((3, 12))
    C[:, 9:] = np.eye(3)
    A_aug, B_aug = augment_integral(model.A, model.B, C)
    n = A_aug.shape[0]
    lag = np.asarray(mixer.lag_s if mixer.lag_s else (0.0,) * m, dtype=np.float64)
    lagged = lag > 0.0
    # states: Z (n), commanded deflections (m), actuator outputs (m); input: command rates
    A_big = np.zeros((n + 2 * m, n + 2 * m))
    A_big[:n, :n] = A_aug
    inv_tau = np.where(lagged, 1.0 / np.where(lagged, lag, 1.0), 0.0)
    A_big[:n, n + m :] = B_aug * lagged  # lagged inputs act through the actuator state
    A_big[:n, n : n + m] = B_aug * ~lagged  # unlagged ones directly
    A_big[n + m :, n : n + m] = np.diag(inv_tau)
    A_big[n + m :, n + m :] = -np.diag(np.where(lagged, inv_tau, 1.0))
    B_big = np.zeros((n + 2 * m, m))
    B_big[n : n + m, :] = np.eye(m)
    span = model.u_max - model.u_min
    r = np.broadcast_to(np.asarray(config.r_input, dtype=np.float64), (m,))
    rate = np.where(np.isfinite(model.u_rate), model.u_rate, 1e3)
    Q = np.diag(
        np.concatenate(
            [config.q_state, config.q_position, config.q_integral, r / span**2, np.zeros(m)]
        )
    )
    R = np.diag(np.full(m, config.r_rate) / rate**2)
    sol = lqr(A_big, B_big, Q, R)
    w_x = np.asarray(config.q_state, dtype=np.float64)
    F_v, F_a, F_g = _feedforward_maps(model, w_x, r / span**2 * 1e3)
    F_g = F_g * float(config.gust_feedforward)
    return GuidedDesign(
        model=model, mixer=mixer, K=sol.K, poles=sol.poles, F_v=F_v, F_a=F_a, F_g=F_g
    )


@dataclass
class _Target:
    """A target extrapolated from ``t0``: position, velocity, acceleration (ERF, Python floats).

    ``dp`` is the jump from the previous target at ``t0``; it is added to the extrapolated
    position and fades out with time constant ``tau`` (``dp exp(-(t - t0) / tau)``).
    """

    t0: float
    p: list[float]
    v: list[float]
    a: list[float]
    dp: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    tau: float = 0.0

    def at(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        p, v, a = self.at_list(t)
        return np.array(p), np.array(v), np.array(a)

    def at_list(self, t: float) -> tuple[list[float], list[float], list[float]]:
        """:meth:`at` as Python floats (the per-update path: 3-vectors cost less so)."""
        dt = t - self.t0
        (px, py, pz), (vx, vy, vz), (ax, ay, az) = self.p, self.v, self.a
        dx, dy, dz = self.dp
        wx, wy, wz = vx + ax * dt, vy + ay * dt, vz + az * dt
        h = 0.5 * dt
        px, py, pz = px + (vx + wx) * h, py + (vy + wy) * h, pz + (vz + wz) * h
        if self.tau > 0.0 and dt >= 0.0:
            f = math.exp(-dt / self.tau)
            px, py, pz = px + dx * f, py + dy * f, pz + dz * f
        return [px, py, pz], [wx, wy, wz], [ax, ay, az]


class UavGuidedAutopilot(HeldLaw):
    """Guided-mode autopilot: ``update(t, state) -> controls`` at the world rate.

    Parameters
    ----------
    design : GuidedDesign
    config : GuidedConfig
    tanker : callable ``() -> TankerPose``
        Current tanker pose (the datalink); read at every update and setpoint.

    Attributes
    ----------
    timed_out : bool
        True while the setpoint stream has been silent for longer than ``timeout_s`` (and
        before the first setpoint): the autopilot then holds formation.
    refusals : collections.Counter
        Count of refused setpoints per :class:`~sitl.setpoints.RefusalReason`.
    accepted : int
        Count of accepted setpoints.
    """

    def __init__(
        self, design: GuidedDesign, config: GuidedConfig, tanker: Callable[[], TankerPose]
    ) -> None:
        self.design = design
        self.config = config
        self._tanker = tanker
        m = len(design.model.input_names)
        self._target: _Target | None = None
        self._rel_hold: FloatArray | None = None  # last accepted target - tanker, ERF
        self._t_last_sp: float | None = None
        self._t_prev: float | None = None
        self.timed_out = False
        self.refusals: Counter[RefusalReason] = Counter()
        self.accepted = 0
        lag = design.mixer.lag_s if design.mixer.lag_s else (0.0,) * m
        model = design.model
        # PRF heading: the design trim heading, wrapped to (-pi, pi]
        psi0 = math.remainder(float(model.x0[6]), 2.0 * math.pi)
        psi0 = 0.0 if abs(psi0) < 1e-9 else psi0
        R_p_e = np.eye(3) if psi0 == 0.0 else np.asarray(rotation_z(psi0).T)
        names, base, L, P, N = design.mixer.matrices(model.trim_controls)
        self._init_held(tuple(names), config.update_every)
        # the feed-forward as one product with [v; a] (ERF), plus the trim-velocity offset
        F_va = np.hstack([design.F_v @ R_p_e, design.F_a @ R_p_e, design.F_g])
        ff0 = -(design.F_v @ model.v_trim_p)
        self._t_prev_g: float | None = None  # the gust filter's last update
        self._use_gust = bool(np.any(design.F_g))
        # The law as one product (eq 35 with the feed-forward folded in): with
        # ff = F_va [v; a; w] + ff0, dx = x - x0 - ff[:9] and u_ref = u0 + ff[9:],
        # K z = K_y y + w0 on y = [x - x0, e_P, int e_P, delta_c, delta_a, v, a, w].
        K = design.K
        K_c, K_a = K[:, 15 : 15 + m], K[:, 15 + m :]
        K_ref = np.hstack([K[:, :9], K_c + K_a])  # acts on [dx_ff; u_ff]
        self._K_y = np.ascontiguousarray(np.hstack([K[:, :15], K_c, K_a, -K_ref @ F_va]))
        self._w0 = -(K_c + K_a) @ model.u0 - K_ref @ ff0
        # The buffers of the compiled update (sitl.guided_law, which documents them)
        cfg = config
        self._c = np.array(
            [
                float(cfg.inertial_velocity),
                cfg.max_velocity_error_mps,
                cfg.max_accel_mps2,
                cfg.max_error_m,
                float(self._use_gust),
                cfg.gust_max_mps,
                cfg.max_integral_ms,
                cfg.integral_band_m,
                psi0,
                *model.x0[:9].tolist(),
                *R_p_e.reshape(-1).tolist(),
            ]
        )
        lim = [self._w0, model.u_rate, model.u_min, model.u_max, np.maximum(lag, 1e-9)]
        self._lim = np.array(lim, dtype=np.float64)
        self._s = np.zeros(guided_law.state_size(m))  # gust, integral, saturated, u_c, u_a
        self._s[guided_law.S_COMMANDS :] = np.concatenate([model.u0, model.u0])  # at trim
        self._mix = np.hstack([L - N, P + N, base[:, None]])  # on [u; max(u, 0); 1]
        self._n_controls = len(names)
        self._out = np.zeros(len(names) + m)  # commands, then saturation flags
        self._x, self._load = packed_buffer(guided_law.N_IN)  # the input buffer, load(*floats)

    @property
    def saturated(self) -> np.ndarray:
        """Which virtual inputs hit a rate or position limit at the last update, shape (m,)."""
        return self._out[self._n_controls :] != 0.0

    @property
    def last_input(self) -> FloatArray:
        """The virtual inputs (deflections about trim) of the last update, shape (m,)."""
        m = self._lim.shape[1]
        return self._s[guided_law.S_COMMANDS : guided_law.S_COMMANDS + m].copy()

    @property
    def refused(self) -> int:
        """Total number of refused setpoints."""
        return sum(self.refusals.values())

    def submit(self, sp: Setpoint) -> bool:
        """Offer a setpoint; returns True if accepted. Refusals are logged and counted."""
        tanker = self._tanker()
        refusal = validate_setpoint(sp, tanker, self.config.limits)
        if refusal is not None:
            self.refusals[refusal.reason] += 1
            log.warning(
                "guided: refused setpoint at t=%.3f s (%s): %s; %s",
                sp.time_s,
                refusal.reason.value,
                refusal.message,
                "still holding formation" if self.timed_out else "keeping the previous target",
            )
            return False
        # 3-vectors as Python floats (a setpoint arrives every 12 world steps)
        p_old: list[float] | None = None
        if self.timed_out and self._rel_hold is not None:
            # leaving the formation hold: fade in from the hold target, not the stale one
            held = self.target_at(sp.time_s)
            if held is not None:
                p_old = held[0].tolist()
        elif self._target is not None:
            p_old = self._target.at_list(sp.time_s)[0]
        if sp.type_mask & 0x1FF == 0:  # position, velocity and acceleration all used
            p, v, a = sp.position_e.tolist(), sp.velocity_e.tolist(), sp.acceleration_e.tolist()
        else:
            if p_old is not None:
                p_prev: FloatArray | list[float] = p_old
            else:
                rel = self._rel_hold if self._rel_hold is not None else 0.0
                p_prev = tanker.position_e + rel
            p = np.where(sp.uses_position, sp.position_e, p_prev).tolist()
            v = np.where(sp.uses_velocity, sp.velocity_e, tanker.velocity_e).tolist()
            a = np.where(sp.uses_acceleration, sp.acceleration_e, 0.0).tolist()
        tau = self.config.smoothing_s
        if p_old is not None and tau > 0.0:
            d0 = self.config.smoothing_min_m
            dp = [p_old[0] - p[0], p_old[1] - p[1], p_old[2] - p[2]]
            if d0 > 0.0:  # small jumps at once, large ones with the full time constant
                norm = math.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
                f = norm / d0 - 1.0
                tau *= 1.0 if f > 1.0 else (f if f > 0.0 else 0.0)  # clipped to [0, 1]
            self._target = _Target(sp.time_s, p, v, a, dp, tau)
        else:
            self._target = _Target(sp.time_s, p, v, a)
        tx, ty, tz = tanker.position_e.tolist()
        self._rel_hold = np.array([p[0] - tx, p[1] - ty, p[2] - tz])  # p - p_tanker
        self._t_last_sp = sp.time_s
        if self.timed_out:
            log.info(
                "guided: setpoint stream resumed at t=%.3f s; leaving formation hold", sp.time_s
            )
        self.timed_out = False
        self.accepted += 1
        return True

    def target_at(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """The target ``(p, v, a)`` (ERF: m, m/s, m/s^2) the law tracks at time ``t``.

        The last accepted setpoint extrapolated to ``t``, or the formation-hold target while
        :attr:`timed_out`; None before any setpoint or hold. Does not change any state.
        """
        if self.timed_out and self._rel_hold is not None:
            tk = self._tanker()
            return tk.position_e + self._rel_hold, tk.velocity_e.copy(), np.zeros(3)
        return None if self._target is None else self._target.at(t)

    def _current_target(
        self, t: float, px: float, py: float, pz: float
    ) -> tuple[list[float], list[float], list[float]]:
        """The target at ``t`` as Python floats, the UAV at ``(px, py, pz)`` (ERF, m)."""
        target = self._target
        silent = self._t_last_sp is None or t - self._t_last_sp > self.config.timeout_s
        if not (silent or self.timed_out) and target is not None:
            return target.at_list(t)
        tanker = self._tanker()
        if silent and not self.timed_out:
            self.timed_out = True
            if target is not None:
                # The hold takes over from where the target has got to (position
                # continuous), not from the last setpoint's relative position: the target
                # was extrapolated for timeout_s with the setpoint's velocity and
                # acceleration while the tanker moved on in turbulence, and that jump (up
                # to a metre) rate-saturated every effector and set off a divergent pitch
                # oscillation in light turbulence (the whole-loop link-loss test).
                self._rel_hold = np.array(target.at_list(t)[0]) - tanker.position_e
            elif self._rel_hold is None:
                self._rel_hold = np.array([px, py, pz]) - tanker.position_e
            since = "ever" if self._t_last_sp is None else f"{t - self._t_last_sp:.2f} s"
            log.warning(
                "guided: no setpoint for %s (timeout %.2f s) at t=%.3f s; holding formation "
                "wings level at %s m from the tanker (ERF), tanker velocity",
                since,
                self.config.timeout_s,
                t,
                np.round(self._rel_hold, 2).tolist(),
            )
        rel = (
            self._rel_hold
            if self._rel_hold is not None
            else np.array([px, py, pz]) - tanker.position_e
        )
        return (tanker.position_e + rel).tolist(), tanker.velocity_e.tolist(), [0.0, 0.0, 0.0]

    def _evaluate(self, t: float, flight: FlightState) -> list[float]:
        """One law update (:class:`sitl.held_law.HeldLaw`): the commands for every control
        of the aircraft (``control_names``), after mixing, position and rate limits."""
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        dt = dt if dt > 0.0 else 0.0  # max(0, dt) by a comparison (cheaper than max)
        self._t_prev = t
        p, v, a = self._current_target(t, flight[9], flight[10], flight[11])
        k_f = 1.0  # the gust filter's factor
        if self._use_gust:
            tau = self.config.gust_filter_s
            k_f = 1.0 if tau <= 0.0 or self._t_prev_g is None else 1.0 - math.exp(-dt / tau)
            self._t_prev_g = t
        self._load(*flight, dt, *p, *v, *a, k_f)
        out = self._out
        guided_law.guided_update(self._x, self._c, self._s, self._lim, self._K_y, self._mix, out)
        values: list[float] = out[: self._n_controls].tolist()  # then the saturation flags
        return values


def guided_autopilot_for(
    aircraft: Aircraft,
    trim: TrimResult,
    tanker: Callable[[], TankerPose],
    config: GuidedConfig | None = None,
    mixer: Mixer = ICE101_MIXER,
) -> UavGuidedAutopilot:
    """Linearize ``aircraft`` at ``trim``, design the LQR and build the guided autopilot."""
    cfg = config if config is not None else GuidedConfig()
    design = design_guided(linear_model_for(aircraft, trim, mixer), cfg, mixer)
    return UavGuidedAutopilot(design, cfg, tanker)
