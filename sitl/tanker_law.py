"""One update of the KC-135 straight-and-level LQR hold (thesis 2.2.1), compiled: the
arithmetic of :class:`sitl.autopilot_tanker.TankerAutopilot`'s update.

As :mod:`sitl.guided_law` for the UAV: plain Python over float64 arrays, compiled by numba
(:func:`vision.jit.compiled`); ``tanker_update.py_func`` is the same code interpreted. The
update (30 Hz in the 120 Hz world loop) cost about 13 us in Python, 8 us so.

Buffers (all float64):

``x`` (:data:`N_IN`)
    The 18 :class:`sitl.state.FlightState` floats, then ``dt`` (s since the last update,
    0 on the first).
``c`` (11)
    The held trim states ``x0`` (V, alpha, beta, p, q, r, psi, theta, phi, z; 10), then the
    command rate limit (1/s).
``s`` (:func:`state_size`)
    The law's state, updated in place: the integrals of the V, psi and z errors (3),
    "anything limited at the last update" (0/1), the last commands (n), and the operand
    ``[x - x0; integrals]`` of the last update (13; for inspection).
``lim`` (3, n)
    Per control: trim command ``u0``, lower and upper range.
``K`` (n, 13)
    The LQR gain, ``u = u0 - K [x - x0; integrals]`` before the limits.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sitl.jit import clip_abs
from vision.jit import compiled

__all__ = ["N_IN", "N_OPERAND", "S_COMMANDS", "S_SATURATED", "state_size", "tanker_update"]

N_IN = 19  #: length of the input buffer ``x``
N_OPERAND = 13  #: the law's operand: 10 held states and 3 integrals
S_SATURATED = 3  #: offset of the saturation flag in the state buffer
S_COMMANDS = 4  #: offset of the last commands (then the operand) in the state buffer


def state_size(n: int) -> int:
    """Length of the state buffer ``s`` for ``n`` controls."""
    return S_COMMANDS + n + N_OPERAND


@compiled
def tanker_update(x: Any, c: Any, s: Any, lim: Any, K: Any) -> None:
    """One law update: reads ``x, c, lim, K``; the commands are ``s[4 : 4 + n]``."""
    n = lim.shape[1]
    u_b, v_b, w_b = x[15], x[16], x[17]
    V = math.sqrt(u_b * u_b + v_b * v_b + w_b * w_b)
    dx = np.empty(N_OPERAND)  # the held states minus trim, V, alpha, beta inertial
    dx[0] = V - c[0]
    dx[1] = math.atan2(w_b, u_b) - c[1]
    dx[2] = math.asin(clip_abs(v_b / V, 1.0)) - c[2]
    for i in range(3, 6):  # p, q, r
        dx[i] = x[i] - c[i]
    dx[6] = (x[6] - c[6] + math.pi) % (2.0 * math.pi) - math.pi
    dx[7] = x[7] - c[7]
    dx[8] = x[8] - c[8]
    dx[9] = x[11] - c[9]  # z
    dt = x[18]
    if dt > 0.0 and s[S_SATURATED] == 0.0:  # conditional integration
        s[0] += dx[0] * dt
        s[1] += dx[6] * dt
        s[2] += dx[9] * dt
    dx[10], dx[11], dx[12] = s[0], s[1], s[2]
    step = c[10] * dt if dt > 0.0 else math.inf
    sat = 0.0
    for j in range(n):
        acc = 0.0
        for i in range(N_OPERAND):
            acc += K[j, i] * dx[i]
        u = lim[0, j] - acc
        v = lim[2, j] if u > lim[2, j] else (lim[1, j] if u < lim[1, j] else u)  # range
        prev = s[S_COMMANDS + j]
        v = prev + step if v > prev + step else (prev - step if v < prev - step else v)  # rate
        sat = 1.0 if v != u else sat
        s[S_COMMANDS + j] = v
    s[S_SATURATED] = sat
    s[S_COMMANDS + n : S_COMMANDS + n + N_OPERAND] = dx
