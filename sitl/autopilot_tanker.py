"""Tanker autopilot: LQR straight-and-level hold of speed, heading and altitude (thesis 2.2.1).

The thesis designs the tanker's autopilot with LQR control laws about the refueling
condition (Mach 0.65, 6000 m). Here the KC-135 of :mod:`sitl.fdm` is linearized at its trim
through :func:`sitl.lqr.linearize_aircraft` on its own four controls (throttle, elevator,
aileron, rudder), and the law is

.. math::

    u = u_0 - K \\left[ \\tilde V, \\tilde\\alpha, \\tilde\\beta, p, q, r, \\tilde\\psi,
    \\tilde\\theta, \\varphi, \\tilde z, \\int \\tilde V dt, \\int \\tilde\\psi dt,
    \\int \\tilde z dt \\right]^T

with ``~`` the deviation from trim (``z`` the down position in E, i.e. minus the altitude
change) and the three integral states giving zero steady-state speed, heading and altitude
error. North and east positions are not held (straight-and-level flight, not a
waypoint). As in guided mode, ``V, alpha, beta`` are taken from the earth-relative velocity
(INS), commands are clipped to the control ranges and rate limits, and the integrals are
frozen while a command saturates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitl import tanker_law
from sitl.fdm import Aircraft, TrimResult
from sitl.held_law import HeldLaw
from sitl.lqr import linearize_aircraft, lqr
from sitl.packed import packed_buffer
from sitl.state import FlightState
from vision.geometry import FloatArray

__all__ = ["TankerConfig", "TankerAutopilot", "tanker_autopilot_for"]

_HELD = [0, 1, 2, 3, 4, 5, 6, 7, 8, 11]  # eq 2 indices kept: V .. phi, z (x, y free)
_INTEGRATED = np.array([0, 6, 9])  # positions in _HELD of V, psi, z (integral states)


@dataclass(frozen=True)
class TankerConfig:
    """Weights of the tanker LQR (Bryson-style: 1 / acceptable deviation^2).

    Attributes
    ----------
    q_state : ndarray, shape (10,)
        On ``V, alpha, beta, p, q, r, psi, theta, phi, z``.
    q_integral : ndarray, shape (3,)
        On the integrals of the speed, heading and altitude errors.

    The defaults are tuned for the refueling window, 27 m aft of the CG, that the UAV
    follows: tight yaw and roll (``psi`` 3 mrad, ``phi`` 20 mrad, ``p, q, r`` 0.05 /
    0.05 / 0.02 rad/s) and a *soft* altitude hold (5 m, integral 30 m s: in light
    turbulence the tanker wanders about 1 m in altitude over a minute). A tight altitude
    hold (1 m) makes the tanker answer every vertical gust with pitch, and each pitch
    change swings the window by 27 m x dtheta at 1-2 rad/s, faster than the receiver can
    follow. Pitch-rate weights of 0.02 rad/s or tighter put the elevator into a rate-limit
    cycle (calm air after an upset: rate-saturated 99% of the time, altitude wandering by
    metres) although the linear design is stable; 0.035 did not, 0.05 leaves a margin.
    """

    q_state: FloatArray = field(
        default_factory=lambda: (
            1.0 / np.array([0.5, 0.05, 0.02, 0.05, 0.05, 0.02, 0.003, 0.05, 0.02, 5.0]) ** 2
        )
    )
    q_integral: FloatArray = field(default_factory=lambda: 1.0 / np.array([2.0, 0.1, 30.0]) ** 2)
    r_input: float = 100.0
    rate_per_s: float = 2.0
    update_every: int = 4


class TankerAutopilot(HeldLaw):
    """Straight-and-level LQR hold for the KC-135: ``update(t, state) -> controls``.

    Parameters
    ----------
    trim : TrimResult
        The trim to hold (its speed, heading and altitude are the targets).
    A, B : ndarray, shapes (12, 12) and (12, 4)
        Linearization at the trim (:func:`sitl.lqr.linearize_aircraft`, PRF positions).
    control_names : tuple of str
        The four controls, in B's column order.
    ranges : dict
        ``{control: (lo, hi)}`` normalized ranges.
    config : TankerConfig

    Attributes
    ----------
    K : ndarray, shape (4, 13)
    poles : ndarray, shape (13,), complex
        Closed-loop eigenvalues of the design model, 1/s.
    """

    def __init__(
        self,
        trim: TrimResult,
        A: FloatArray,
        B: FloatArray,
        control_names: tuple[str, ...],
        ranges: dict[str, tuple[float, float]],
        config: TankerConfig | None = None,
    ) -> None:
        cfg = config if config is not None else TankerConfig()
        self.config = cfg
        self.x0 = trim.state.thesis_vector()[_HELD]
        self.u0 = np.array([trim.controls[n] for n in control_names])
        self.lo = np.array([ranges[n][0] for n in control_names])
        self.hi = np.array([ranges[n][1] for n in control_names])
        n = len(_HELD)
        Ah = A[np.ix_(_HELD, _HELD)]
        Bh = B[_HELD, :]
        C = np.zeros((3, n))
        C[np.arange(3), _INTEGRATED] = 1.0  # V, psi, z
        A_aug = np.zeros((n + 3, n + 3))
        A_aug[:n, :n] = Ah
        A_aug[n:, :n] = C
        B_aug = np.vstack([Bh, np.zeros((3, len(control_names)))])
        Q = np.diag(np.concatenate([cfg.q_state, cfg.q_integral]))
        R = np.diag(np.full(len(control_names), cfg.r_input) / (self.hi - self.lo) ** 2)
        sol = lqr(A_aug, B_aug, Q, R)
        self.K = np.ascontiguousarray(sol.K)
        self.poles = sol.poles
        self._t_prev: float | None = None
        # The buffers of the compiled update (sitl.tanker_law, which documents them)
        m = len(control_names)
        self._c = np.append(self.x0, cfg.rate_per_s)
        self._lim = np.array([self.u0, self.lo, self.hi])
        self._s = np.zeros(tanker_law.state_size(m))
        self._commands = slice(tanker_law.S_COMMANDS, tanker_law.S_COMMANDS + m)
        self._s[self._commands] = self.u0  # the last commands: trim
        self._x, self._load = packed_buffer(tanker_law.N_IN)  # the input buffer, load(*floats)
        self._init_held(tuple(control_names), cfg.update_every)

    def _evaluate(self, t: float, flight: FlightState) -> list[float]:
        """One law update (:class:`sitl.held_law.HeldLaw`): the four commands."""
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        dt = dt if dt > 0.0 else 0.0  # max(0, dt) by a comparison (cheaper than max)
        self._t_prev = t
        self._load(*flight, dt)
        tanker_law.tanker_update(self._x, self._c, self._s, self._lim, self.K)
        values: list[float] = self._s[self._commands].tolist()
        return values

    @property
    def saturated(self) -> bool:
        """Whether a range or rate limit changed a command at the last update."""
        return bool(self._s[tanker_law.S_SATURATED])

    @property
    def operand(self) -> FloatArray:
        """The last update's ``[x - x0; integrals]`` (13,), ``u = u0 - K operand`` unlimited."""
        return self._s[self._commands.stop :].copy()

    @property
    def last_commands(self) -> FloatArray:
        """The last update's commands (after the limits), in :attr:`control_names` order."""
        return self._s[self._commands].copy()


def tanker_autopilot_for(
    aircraft: Aircraft, trim: TrimResult, config: TankerConfig | None = None
) -> TankerAutopilot:
    """Linearize the KC-135 ``aircraft`` at ``trim`` and build its :class:`TankerAutopilot`.

    The aircraft is re-trimmed after the linearization (use a separate probe aircraft if
    the flying one must not be touched).
    """
    names = ("throttle", "elevator", "aileron", "rudder")
    base = {n: float(trim.controls[n]) for n in names}
    v0 = np.array([base[n] for n in names])

    def controls_of(v: FloatArray) -> dict[str, float]:
        return {n: float(x) for n, x in zip(names, v, strict=True)}

    A, B = linearize_aircraft(aircraft, trim, controls_of, v0, np.full(4, 1e-3))
    ranges = {n: aircraft.control_range(n) for n in names}
    return TankerAutopilot(trim, A, B, names, ranges, config)
