"""Guided-mode metrics for ``python -m sitl.bench dynamics`` (issue 3, item 9).

:func:`guided_metrics` flies the JSBSim ICE-101 under :class:`sitl.autopilot_uav.
UavGuidedAutopilot` at the refueling trim (Mach 0.65, 6000 m) and measures:

* ``guided.step.*``: a 1 m lateral (east) and a 1 m vertical (down) position step in calm
  air, behind a tanker that moves straight and level at the UAV's trim velocity. A
  setpoint stream at 10 Hz (type_mask 3072, velocity = the tanker's) jumps by 1 m at
  ``t = 1 s``. ``settle_s`` is the time from the step until the stepped axis stays within
  2% of the step (2 cm) for the rest of the 12 s run; ``settle_5cm_s`` uses a 5 cm band.
  ``overshoot`` is the peak beyond the step as a fraction of the step; ``steady_error_m``
  the mean absolute error of the stepped axis over the last second. The unprefixed keys
  are the worse of the two axes; per-axis keys are ``guided.step.lateral.*`` and
  ``guided.step.vertical.*``; ``cross_axis_peak_m`` is the largest excursion of the other
  two axes during the step.
* ``guided.path.*``: the eq 40 docking path (:mod:`sitl.reference_path`) from pre-contact
  (receptacle 50 m behind and 10 m below the refueling window centre B) to contact in
  ``t_f = 30 s``, in :class:`sitl.world.World` with the JSBSim KC-135 under
  :class:`sitl.autopilot_tanker.TankerAutopilot`, both aircraft in the same seeded light
  Dryden turbulence. Setpoints (10 Hz, mask 3072) are built as the companion would from the
  tanker's state: the window ``p_tanker + R_e_t B_t`` minus ``P_BR_des(t)`` minus the
  receptacle offset (:data:`RECEPTACLE_U` at the UAV's trim attitude) for the CG target;
  the tanker's velocity minus ``dP_BR_des/dt`` (the window's rotational velocity
  ``omega x R_e_t B_t`` is left out: the tanker's body rates in turbulence are noisy, and
  with a 28 m lever arm they destabilized the UAV in moderate turbulence; with the
  current tanker and guided gains, adding it low-passed with a 0.3 s / 1 s time constant
  gave a light-turbulence RMS of 0.124 / 0.117 m against 0.114 m without: it lowers the
  along-track error but raises the vertical one; with the gust feed-forward of guided mode,
  adding it unfiltered gave 0.099 against 0.093 m and a departure in moderate turbulence);
  the tanker's acceleration minus
  ``d2P_BR_des/dt2``.
  ``rms_error_m`` is the RMS over ``0 <= t <= t_f`` of the distance between the UAV centre
  of gravity and that target, every step; ``max_error_m``, ``final_error_m`` (mean over
  the last second), ``refused`` (setpoints refused) too. ``guided.path_moderate.*``: the
  same in moderate turbulence. ``guided.path_steady_tanker.*`` and
  ``guided.path_moderate_steady_tanker.*``: the same with the tanker's turbulence off (the
  UAV alone in the gusts, following an undisturbed window).

``quick=True`` shortens every run (steps 6 s, path only its first 8 s, light only) for a
smoke test; its numbers are not the benchmark's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from aircraft import load_tanker_features
from sitl.autopilot_tanker import tanker_autopilot_for
from sitl.autopilot_uav import GuidedConfig, UavGuidedAutopilot, guided_autopilot_for
from sitl.fdm import Aircraft, TrimResult
from sitl.setpoints import Setpoint, TankerPose
from sitl.turbulence import set_turbulence
from sitl.world import World, WorldConfig
from vision.geometry import FloatArray, rotation_from_euler
from vision.reference_path import docking_path

__all__ = ["RECEPTACLE_U", "guided_metrics", "run_path", "run_step"]

MACH = 0.65
ALTITUDE_M = 6000.0
SETPOINT_PERIOD_STEPS = 12  # 120 Hz / 12 = 10 Hz setpoint stream
#: Fuel receptacle on the ICE-101, URF (metres): on the upper nose, ahead of the CG.
#: An assumption of this benchmark (the thesis does not give it).
RECEPTACLE_U = np.array([4.0, 0.0, -0.9])


@dataclass
class _Flight:
    """A trimmed UAV, its guided autopilot and a kinematic tanker."""

    aircraft: Aircraft
    trim: TrimResult
    autopilot: UavGuidedAutopilot
    tanker_p0: FloatArray
    tanker_v: FloatArray
    clock: list[float]

    def tanker(self) -> TankerPose:
        t = self.clock[0]
        return TankerPose(self.tanker_p0 + self.tanker_v * t, self.tanker_v, 0.0, 0.0, 0.0)


def _flight(tanker_offset_e: FloatArray, seed: int, config: GuidedConfig | None) -> _Flight:
    ac = Aircraft("ICE101", seed=seed)
    tr = ac.trim(MACH, ALTITUDE_M)
    st = tr.state
    clock = [0.0]
    holder: list[_Flight] = []
    ap = guided_autopilot_for(ac, tr, lambda: holder[0].tanker(), config)
    fl = _Flight(
        ac,
        tr,
        ap,
        st.position_ned_m + tanker_offset_e,
        np.asarray(st.velocity_ned_mps, dtype=np.float64).copy(),
        clock,
    )
    holder.append(fl)
    return fl


def _fly(
    fl: _Flight,
    duration_s: float,
    setpoint_at: Callable[[float], Setpoint],
    target_at: Callable[[float], FloatArray],
) -> tuple[FloatArray, FloatArray]:
    """Fly ``duration_s``; returns times (K,) and CG position errors (K, 3) vs the target."""
    ac, ap = fl.aircraft, fl.autopilot
    st = ac.state()
    t0 = st.t_s
    n = int(round(duration_s * 120))
    times = np.empty(n)
    errors = np.empty((n, 3))
    for k in range(n):
        t = st.t_s - t0
        fl.clock[0] = t
        if k % SETPOINT_PERIOD_STEPS == 0:
            ap.submit(setpoint_at(t))
        ac.set_controls(ap.update(t, st))
        ac.step()
        st = ac.state()
        t = st.t_s - t0
        fl.clock[0] = t
        times[k] = t
        errors[k] = st.position_ned_m - target_at(t)
    return times, errors


def run_step(
    axis: int, quick: bool = False, seed: int = 0, config: GuidedConfig | None = None
) -> dict[str, float]:
    """A 1 m position step on ERF ``axis`` (1 east, 2 down) in calm air; see module doc."""
    step_m, t_step = 1.0, 1.0
    duration = 6.0 if quick else 12.0
    fl = _flight(np.array([40.0, 0.0, -12.0]), seed, config)
    p0 = fl.trim.state.position_ned_m.copy()
    v = fl.tanker_v
    d = np.zeros(3)
    d[axis] = step_m

    def target(t: float) -> FloatArray:
        return np.asarray(p0 + v * t + (d if t >= t_step else 0.0), dtype=np.float64)

    def setpoint(t: float) -> Setpoint:
        return Setpoint(t, target(t), v)

    times, err = _fly(fl, duration, setpoint, target)
    after = times >= t_step
    e_axis = err[after, axis]  # position - target: -1 m right after the step
    resp = step_m + e_axis
    overshoot = max(0.0, float(np.max(resp)) - step_m) / step_m
    out: dict[str, float] = {"overshoot": overshoot}
    for key, band in (("settle_s", 0.02 * step_m), ("settle_5cm_s", 0.05)):
        outside = np.nonzero(np.abs(e_axis) > band)[0]
        t_after = times[after]
        out[key] = 0.0 if outside.size == 0 else float(t_after[outside[-1]] - t_step)
        if outside.size and outside[-1] == e_axis.size - 1:
            out[key] = float("inf")  # never settled within the run
    last = times >= times[-1] - 1.0
    out["steady_error_m"] = float(np.mean(np.abs(err[last, axis])))
    others = [i for i in range(3) if i != axis]
    out["cross_axis_peak_m"] = float(np.max(np.abs(err[after][:, others])))
    return out


def run_path(
    turbulence: str | None,
    quick: bool = False,
    seed: int = 0,
    t_f: float = 30.0,
    config: GuidedConfig | None = None,
    tanker_turbulence: bool = True,
) -> dict[str, float]:
    """The eq 40 docking path from pre-contact to contact; see the module docstring.

    Flown in :class:`sitl.world.World`: the JSBSim KC-135 under
    :class:`sitl.autopilot_tanker.TankerAutopilot` and the ICE-101 under guided mode, both
    in the same seeded Dryden turbulence. The setpoints are built as the companion would,
    from the tanker's current state: receptacle target ``B_e(t) - P_BR_des(t)`` with
    ``B_e = p_tanker + R_e_t B_t`` the window centre, minus the receptacle offset at the
    UAV's trim attitude for the CG target, the tanker's velocity minus ``dP_BR_des/dt``,
    and ``-d2P_BR_des/dt2``. The error is the UAV CG against that target every step.

    Parameters
    ----------
    turbulence : {None, "none", "light", "moderate"}
        Dryden turbulence level (:mod:`sitl.turbulence`); None for calm air.
    tanker_turbulence : bool
        False switches the tanker's turbulence off (the UAV still flies in it): the
        tanker then holds an undisturbed straight line, which isolates the UAV's own gust
        rejection from the motion of the window it follows.
    """
    B_t = load_tanker_features().window_center_t
    BR0 = np.array([50.0, 0.0, -10.0])  # P_BR(0): receptacle 50 m behind, 10 m below B
    # pre-contact CG position relative to the tanker CG in P, at the two trims' attitudes
    probe_u = Aircraft("ICE101")
    tr_u = probe_u.trim(MACH, ALTITUDE_M)
    probe_t = Aircraft("KC135")
    tr_t = probe_t.trim(MACH, ALTITUDE_M)
    r_off = rotation_from_euler(0.0, tr_u.theta_rad, 0.0) @ RECEPTACLE_U
    B_p = rotation_from_euler(0.0, tr_t.theta_rad, 0.0) @ B_t
    pre = B_p - BR0 - r_off
    world = World(
        WorldConfig(
            mach=MACH,
            altitude_m=ALTITUDE_M,
            precontact_prf_m=(float(pre[0]), float(pre[1]), float(pre[2])),
            turbulence="none" if turbulence is None else turbulence,
            seed=seed,
        )
    )
    if not tanker_turbulence:
        set_turbulence(world.tanker.aircraft, "none")
    tr_t = probe_t.trim(MACH, ALTITUDE_M, world.tanker.trim.heading_rad)
    world.tanker.autopilot = tanker_autopilot_for(probe_t, tr_t)
    wu = world.uav.trim
    tr_u = probe_u.trim(
        MACH, wu.altitude_m, wu.heading_rad, np.asarray(wu.state.position_ned_m)[:2]
    )

    def tanker_pose() -> TankerPose:
        st = world.tanker_state()
        return TankerPose(
            st.position_ned_m, st.velocity_ned_mps, st.psi_rad, st.theta_rad, st.phi_rad
        )

    ap = guided_autopilot_for(probe_u, tr_u, tanker_pose, config)
    world.uav.autopilot = ap
    r_off_e = rotation_from_euler(wu.heading_rad, wu.theta_rad, 0.0) @ RECEPTACLE_U
    # local gravity, ERF: minus the specific force of the trimmed (unaccelerated) tanker
    st_t0 = world.tanker.trim.state
    g_e = -(st_t0.R_e_b() @ st_t0.specific_force_body_mps2)

    def target(t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        tk = world.tanker_state()
        R_e_p = rotation_from_euler(tk.psi_rad, 0.0, 0.0)
        R_e_t = tk.R_e_b()
        br, br_d, br_dd = docking_path(t, BR0, t_f)
        # the tanker CG's velocity, not the window's: the omega x B term carries the
        # tanker's gust-driven body rates (times a 28 m lever arm) into the feed-forward
        p = tk.position_ned_m + R_e_t @ B_t - R_e_p @ br[0] - r_off_e
        v = tk.velocity_ned_mps - R_e_p @ br_d[0]
        a_t = R_e_t @ tk.specific_force_body_mps2 + g_e
        return p, v, a_t - R_e_p @ br_dd[0]

    n = int(round((8.0 if quick else t_f) * 120))
    times = np.empty(n)
    dist = np.empty(n)
    for k in range(n):
        if k % SETPOINT_PERIOD_STEPS == 0:
            p, v, a = target(world.time_s)
            ap.submit(Setpoint(world.time_s, p, v, a))
        world.step()
        times[k] = world.time_s
        dist[k] = float(np.linalg.norm(world.uav_state().position_ned_m - target(world.time_s)[0]))
    last = times >= times[-1] - 1.0
    return {
        "rms_error_m": float(np.sqrt(np.mean(dist**2))),
        "max_error_m": float(np.max(dist)),
        "final_error_m": float(np.mean(dist[last])),
        "refused": float(ap.refused),
    }


def guided_metrics(seed: int, quick: bool) -> dict[str, float]:
    """All guided-mode metrics as flat ``guided.*`` keys (see the module docstring)."""
    out: dict[str, float] = {}
    per_axis = {"lateral": run_step(1, quick, seed), "vertical": run_step(2, quick, seed)}
    for name, res in per_axis.items():
        for k, v in res.items():
            out[f"guided.step.{name}.{k}"] = v
    for k in ("settle_s", "settle_5cm_s", "overshoot", "steady_error_m"):
        out[f"guided.step.{k}"] = max(res[k] for res in per_axis.values())
    runs = [("path", "light", True)]
    if not quick:
        runs += [
            ("path_moderate", "moderate", True),
            ("path_steady_tanker", "light", False),
            ("path_moderate_steady_tanker", "moderate", False),
        ]
    for key, level, tanker_turb in runs:
        for k, v in run_path(level, quick, seed, tanker_turbulence=tanker_turb).items():
            out[f"guided.{key}.{k}"] = v
    return out
