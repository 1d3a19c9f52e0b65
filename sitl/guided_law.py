"""One update of the UAV guided law (thesis eq 35-36), compiled: the arithmetic of
:class:`sitl.autopilot_uav.UavGuidedAutopilot`'s update after its target lookup.

The law runs at 60 Hz in the 120 Hz world loop. In Python its ~200 float operations and
the gain product cost about 23 us per update, a sixth of the loop's step. Compiled by numba
(:func:`vision.jit.compiled`: once per machine, cached in ``__pycache__``) the call costs
1-3 us, the whole update (target lookup and packing included) about 10 us in the loop. The
function is plain Python over float64 arrays, so ``guided_update.py_func`` runs the same
code interpreted (the tests compare the two).

Buffers (all float64):

``x`` (:data:`N_IN`)
    The inputs: the 18 :class:`sitl.state.FlightState` floats, then ``dt`` (s since the
    last update, 0 on the first), the target position, velocity and acceleration (ERF:
    m, m/s, m/s^2) and the gust filter factor ``k_f`` (0..1).
``c`` (:data:`N_CONFIG`)
    The configuration: ``inertial_velocity`` (0/1), ``max_velocity_error_mps``,
    ``max_accel_mps2``, ``max_error_m``, ``use_gust`` (0/1), ``gust_max_mps``,
    ``max_integral_ms``, ``integral_band_m``, the PRF heading ``psi0``, the trim state
    ``x0`` (9) and the PRF-from-E rotation ``R_p_e`` (9, row-major).
``s`` (``7 + 2 m``)
    The law's state, updated in place: low-passed gust (3), integral of ``e_P`` (3),
    "anything saturated at the last update" (0/1), commanded deflections ``delta_c`` (m)
    and the estimate of the actuator outputs ``delta_a`` (m).
``lim`` (5, m)
    Per virtual input: ``w0`` (the folded feed-forward offset), rate limit, lower and
    upper position limit, actuator lag (s, > 0).
``K_y`` (m, 24 + 2 m)
    The folded gain on ``y = [x - x0, e_P, int e_P, delta_c, delta_a, v, a, w]``.
``mix`` (n, 2 m + 1)
    The mixer: columns ``0 .. 2 m - 1`` act on ``[delta; max(delta, 0)]``, column ``2 m``
    is each control's base.
``out`` (n + m)
    The n normalized control commands, then 1.0 for each virtual input that hit a rate or
    position limit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sitl.jit import clip_abs
from vision.jit import compiled

__all__ = ["N_CONFIG", "N_IN", "S_COMMANDS", "guided_update", "state_size"]

N_IN = 29  #: length of the input buffer ``x``
N_CONFIG = 27  #: length of the configuration buffer ``c``
_S_GUST, _S_INT, _S_SAT = 0, 3, 6  # offsets into the state buffer
S_COMMANDS = 7  #: offset of ``delta_c`` (then ``delta_a``) in the state buffer


def state_size(m: int) -> int:
    """Length of the state buffer ``s`` for ``m`` virtual inputs."""
    return S_COMMANDS + 2 * m


@compiled
def guided_update(x: Any, c: Any, s: Any, lim: Any, K_y: Any, mix: Any, out: Any) -> None:
    """One law update: reads ``x, c, lim, K_y, mix``, updates ``s``, writes ``out``."""
    m = lim.shape[1]
    n = mix.shape[0]
    V_air, alpha_air, beta_air = x[0], x[1], x[2]
    u_b, v_b, w_b = x[15], x[16], x[17]
    if c[0] != 0.0:  # V, alpha, beta from the earth-relative velocity (INS)
        V = math.sqrt(u_b * u_b + v_b * v_b + w_b * w_b)
        alpha = math.atan2(w_b, u_b)
        beta = math.asin(clip_abs(v_b / (V if V > 1e-9 else 1e-9), 1.0))
    else:
        V, alpha, beta = V_air, alpha_air, beta_air
    dt = x[18]
    tv = np.empty(3)
    ta = np.empty(3)
    e = np.empty(3)
    d = np.empty(3)
    dv_max, a_max = c[1], c[2]
    for i in range(3):
        tv[i] = x[22 + i]
        ta[i] = x[25 + i]
        if dv_max > 0.0:  # velocity leash: within dv_max of the UAV's velocity
            tv[i] = x[12 + i] + clip_abs(tv[i] - x[12 + i], dv_max)
        if a_max > 0.0:
            ta[i] = clip_abs(ta[i], a_max)
        d[i] = x[9 + i] - x[19 + i]
    for i in range(3):  # e_P in the PRF, clipped per axis
        e[i] = clip_abs(c[18 + 3 * i] * d[0] + c[19 + 3 * i] * d[1] + c[20 + 3 * i] * d[2], c[3])
    if c[4] != 0.0:  # gust: inertial minus air-relative velocity, body axes, low-passed
        ca, sa = math.cos(alpha_air), math.sin(alpha_air)
        cb, sb = math.cos(beta_air), math.sin(beta_air)
        k_f, g_max = x[28], c[5]
        s[0] = clip_abs(s[0] + (u_b - V_air * ca * cb - s[0]) * k_f, g_max)
        s[1] = clip_abs(s[1] + (v_b - V_air * sb - s[1]) * k_f, g_max)
        s[2] = clip_abs(s[2] + (w_b - V_air * sa * cb - s[2]) * k_f, g_max)
    if dt > 0.0 and s[_S_SAT] == 0.0:  # conditional integration, integral separation
        i_max, band = c[6], c[7]
        for i in range(3):
            ei = e[i] * dt if abs(e[i]) < band else 0.0
            s[_S_INT + i] = clip_abs(s[_S_INT + i] + ei, i_max)
    u_c = s[S_COMMANDS : S_COMMANDS + m]
    u_a = s[S_COMMANDS + m : S_COMMANDS + 2 * m]
    if dt > 0.0:  # actuator outputs behind the commands held since the last update
        for j in range(m):
            u_a[j] += (u_c[j] - u_a[j]) * (1.0 - math.exp(-dt / lim[4, j]))
    y = np.empty(24 + 2 * m)
    y[0] = V - c[9]
    y[1] = alpha - c[10]
    y[2] = beta - c[11]
    for i in range(3, 6):
        y[i] = x[i] - c[9 + i]
    y[6] = (x[6] - c[8] + math.pi) % (2.0 * math.pi) - math.pi  # psi about the PRF heading
    y[7] = x[7] - c[16]
    y[8] = x[8] - c[17]
    for i in range(3):
        y[9 + i] = e[i]
        y[12 + i] = s[_S_INT + i]
    for j in range(m):
        y[15 + j] = u_c[j]
        y[15 + m + j] = u_a[j]
    k = 15 + 2 * m
    for i in range(3):
        y[k + i] = tv[i]
        y[k + 3 + i] = ta[i]
        y[k + 6 + i] = s[_S_GUST + i]
    z = np.empty(2 * m)
    any_sat = 0.0
    for j in range(m):
        acc = 0.0
        for i in range(y.shape[0]):
            acc += K_y[j, i] * y[i]
        wl = -(acc + lim[0, j])  # the commanded rate, then rate and position limits
        rate, lo, hi = lim[1, j], lim[2, j], lim[3, j]
        wr = rate if wl > rate else (-rate if wl < -rate else wl)
        u = u_c[j] + wr * dt
        ul = hi if u > hi else (lo if u < lo else u)
        sat = 1.0 if (wr != wl or ul != u) else 0.0
        any_sat = 1.0 if sat != 0.0 else any_sat
        out[n + j] = sat
        u_c[j] = ul
        z[j] = ul
        z[m + j] = ul if ul > 0.0 else 0.0
    s[_S_SAT] = any_sat
    for r in range(n):
        acc = 0.0
        for i in range(2 * m):
            acc += mix[r, i] * z[i]
        out[r] = mix[r, 2 * m] + acc
