"""Benchmark of the flight-dynamics layer: ``python -m sitl.bench dynamics --json PATH``.

Measures, at the thesis refuelling condition (Mach 0.65, 6000 m; Table 13):

* ``trim.<aircraft>.*``: JSBSim trim residuals (``residual_g``: body translational
  accelerations in g0) and the ICE-101 trim (V, alpha, theta) beside Table 13;
* ``realtime_factor``: simulated seconds per wall-clock second of the two-aircraft loop
  (:class:`sitl.world.World`, no camera), median over runs, with the autopilots of
  :mod:`sitl.autopilot_uav` / :mod:`sitl.autopilot_tanker` when they exist, and
  ``realtime_factor_bare`` without them; ``*_cpu`` the same over process CPU time (the
  machine is shared: wall-clock ratios drop when other processes compete), after an untimed
  0.5 s (wall-clock) warm-up (see :func:`realtime_factor`);
* ``turbulence.<level>.uav_wind_rms_mps``: rms of the Dryden gust velocity at the UAV;
* ``guided.*`` from :func:`sitl.bench.guided.guided_metrics` and
  ``sensors.*`` from :func:`sitl.sensors.variance_ratios`, when those modules exist;
* ``criteria``: the issue's "done when" checks as booleans.
"""

from __future__ import annotations

import importlib
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sitl.fdm import DT_S, Aircraft
from sitl.world import Autopilot, World, WorldConfig
from vision.bench.common import parser, table, write_json

__all__ = ["main", "realtime_factor", "trim_metrics", "turbulence_metrics"]

# Thesis Table 13 (UAV state at the start of the docking run).
THESIS_TABLE13 = {"V_mps": 205.0, "alpha_rad": 0.077, "theta_rad": 0.077}
MACH = 0.65
ALTITUDE_M = 6000.0
SETPOINT_PERIOD_STEPS = 12  # 10 Hz setpoint stream (DESIGN.md: at least 10 Hz)


def trim_metrics() -> dict[str, float]:
    """Trim both aircraft at Mach 0.65 / 6000 m; residuals and the ICE-101 trim state."""
    out: dict[str, float] = {}
    for name in ("ICE101", "KC135"):
        tr = Aircraft(name).trim(MACH, ALTITUDE_M)
        out[f"trim.{name}.residual_g"] = tr.residual_g
        out[f"trim.{name}.residual_rate_rps2"] = float(np.linalg.norm(tr.residual_rate_rps2))
        out[f"trim.{name}.V_mps"] = tr.V_mps
        out[f"trim.{name}.alpha_rad"] = tr.alpha_rad
        out[f"trim.{name}.theta_rad"] = tr.theta_rad
        out[f"trim.{name}.throttle"] = tr.controls["throttle"]
    return out


def _optional(module: str, attr: str) -> Any:
    """``module.attr`` or None (printing what is missing)."""
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        print(f"note: {module}.{attr} not available ({exc}); skipped")
        return None


def _autopilots(world: World) -> tuple[Autopilot | None, Callable[[int], None] | None]:
    """The UAV guided autopilot holding pre-contact (with its 10 Hz setpoint feed), if any.

    Returns the autopilot and a per-step hook that submits the setpoint stream. The datalink
    pose and the stream read the tanker's ``World.flight_state`` (its snapshot's floats, bit
    for bit, at a fraction of the cost, read once per step for the stream, the pose and the
    tanker's law).
    """
    factory = _optional("sitl.autopilot_uav", "guided_autopilot_for")
    setpoints = importlib.import_module("sitl.setpoints") if factory is not None else None
    if factory is None or setpoints is None:
        return None, None
    tr = world.uav.trim
    probe = Aircraft("ICE101", world.config.origin)
    probe_trim = probe.trim(
        MACH, tr.altitude_m, tr.heading_rad, np.asarray(tr.state.position_ned_m)[:2]
    )

    tanker = world.tanker

    def tanker_pose() -> Any:
        f = world.flight_state(tanker)  # the tanker state's floats, without the snapshot
        return setpoints.TankerPose(f[9:12], f[12:15], f.psi_rad, f.theta_rad, f.phi_rad)

    ap = factory(probe, probe_trim, tanker_pose)
    ox, oy, oz = (world.uav_state().position_ned_m - world.tanker_state().position_ned_m).tolist()

    def feed(k: int) -> None:
        if k % SETPOINT_PERIOD_STEPS == 0:
            f = world.flight_state(tanker)
            p = (f.x_m + ox, f.y_m + oy, f.z_m + oz)  # the tanker plus the offset, as floats
            ap.submit(setpoints.Setpoint(world.time_s, p, f[12:15]))

    return ap, feed


def _tanker_autopilot(world: World) -> Autopilot | None:
    factory = _optional("sitl.autopilot_tanker", "tanker_autopilot_for")
    if factory is None:
        return None
    probe = Aircraft("KC135", world.config.origin)
    tr = world.tanker.trim
    probe_trim = probe.trim(MACH, tr.altitude_m, tr.heading_rad)
    ap: Autopilot = factory(probe, probe_trim)
    return ap


def realtime_factor(
    with_autopilots: bool, runs: int, duration_s: float, seed: int, warmup_s: float = 0.5
) -> tuple[float, float, list[str]]:
    """Median simulated time over wall time and over process CPU time of the two-aircraft
    loop, and which autopilots ran. (The CPU ratio is what the loop would reach alone on
    a core; on a shared machine the wall ratio is lower.)

    The loop first flies untimed for ``warmup_s`` seconds of wall-clock time: the LQR
    designs and linearizations just before leave OpenBLAS worker threads spinning (they
    yield in a loop before they sleep, about 0.1-0.2 s), and on this 2-core machine that
    halved the loop's speed over its first 5-15 simulated seconds (about 120 us per step,
    55 us after; with ``OPENBLAS_NUM_THREADS=1`` the first seconds run at the normal
    speed). The process CPU time counts those threads too.
    """
    world = World(WorldConfig(seed=seed))
    feed: Callable[[int], None] | None = None
    running: list[str] = []
    if with_autopilots:
        world.tanker.autopilot = _tanker_autopilot(world)
        world.uav.autopilot, feed = _autopilots(world)
        running = [
            n for n, v in (("tanker", world.tanker), ("uav", world.uav)) if v.autopilot is not None
        ]
    n = int(round(duration_s / DT_S))
    wall, cpu = [], []
    k = 0
    t_end = time.perf_counter() + warmup_s
    while time.perf_counter() < t_end:  # untimed warm-up, whole seconds of flight
        for _ in range(120):
            if feed is not None:
                feed(k)
            world.step()
            k += 1
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(n):
            if feed is not None:
                feed(k)
            world.step()
            k += 1
        wall.append(n * DT_S / (time.perf_counter() - t0))
        cpu.append(n * DT_S / max(time.process_time() - c0, 1e-9))
    return statistics.median(wall), statistics.median(cpu), running


def turbulence_metrics(seed: int, duration_s: float) -> dict[str, float]:
    """rms gust velocity (per axis, mean of the three) at the UAV for each level."""
    out: dict[str, float] = {}
    n = int(round(duration_s / DT_S))
    for level in ("none", "light", "moderate"):
        world = World(WorldConfig(turbulence=level, seed=seed))
        winds = np.empty((n, 3))
        for k in range(n):
            world.step()
            winds[k] = world.uav_state().wind_ned_mps
        out[f"turbulence.{level}.uav_wind_rms_mps"] = float(np.sqrt(np.mean(winds**2)))
    return out


def _criteria(m: dict[str, Any]) -> dict[str, bool]:
    c: dict[str, bool] = {
        "trim.ICE101.residual_below_1e-3_g": m["trim.ICE101.residual_g"] < 1e-3,
        "trim.KC135.residual_below_1e-3_g": m["trim.KC135.residual_g"] < 1e-3,
        "realtime_factor_at_least_100": m["realtime_factor"] >= 100.0,
    }
    if "guided.step.settle_s" in m:
        c["guided.step.settle_within_5_s"] = m["guided.step.settle_s"] <= 5.0
        c["guided.step.overshoot_below_20pct"] = m["guided.step.overshoot"] < 0.2
        c["guided.step.steady_error_below_1_cm"] = m["guided.step.steady_error_m"] < 0.01
    if "guided.path.rms_error_m" in m:
        c["guided.path.rms_at_most_0.1_m"] = m["guided.path.rms_error_m"] <= 0.1
    ratios = [v for k, v in m.items() if k.startswith("sensors.") and k.endswith("variance_ratio")]
    if ratios:
        c["sensors.variance_within_10pct"] = all(abs(r - 1.0) <= 0.1 for r in ratios)
    return c


def main(argv: list[str] | None = None) -> int:
    p = parser("dynamics", "Trim residuals, real-time factor, turbulence, guided, sensors.")
    p.prog = "python -m sitl.bench dynamics"
    p.add_argument("--quick", action="store_true", help="fewer and shorter runs")
    p.add_argument("--runs", type=int, default=None, help="timing runs (default 5; quick 3)")
    args = p.parse_args(argv)
    runs = args.runs if args.runs is not None else (3 if args.quick else 5)
    duration = 5.0 if args.quick else 20.0

    metrics: dict[str, Any] = {"seed": args.seed, "quick": bool(args.quick)}
    metrics.update(trim_metrics())
    metrics.update({f"thesis.table13.{k}": v for k, v in THESIS_TABLE13.items()})
    rtf, rtf_cpu, running = realtime_factor(True, runs, duration, args.seed)
    metrics["realtime_factor"] = rtf
    metrics["realtime_factor_cpu"] = rtf_cpu
    metrics["realtime_factor.autopilots"] = ",".join(running) if running else "none"
    bare, bare_cpu, _ = realtime_factor(False, runs, duration, args.seed)
    metrics["realtime_factor_bare"] = bare
    metrics["realtime_factor_bare_cpu"] = bare_cpu
    metrics.update(turbulence_metrics(args.seed, 10.0 if args.quick else 60.0))

    guided = _optional("sitl.bench.guided", "guided_metrics")
    if guided is not None:
        metrics.update(guided(seed=args.seed, quick=bool(args.quick)))
    ratios = _optional("sitl.sensors", "variance_ratios")
    if ratios is not None:
        metrics.update({str(k): float(v) for k, v in ratios(10_000, args.seed).items()})

    rows = [
        ["ICE101 residual (g)", metrics["trim.ICE101.residual_g"], "< 1e-3"],
        ["KC135 residual (g)", metrics["trim.KC135.residual_g"], "< 1e-3"],
        ["ICE101 V (m/s)", metrics["trim.ICE101.V_mps"], THESIS_TABLE13["V_mps"]],
        ["ICE101 alpha (rad)", metrics["trim.ICE101.alpha_rad"], THESIS_TABLE13["alpha_rad"]],
        ["ICE101 theta (rad)", metrics["trim.ICE101.theta_rad"], THESIS_TABLE13["theta_rad"]],
        ["KC135 alpha (rad)", metrics["trim.KC135.alpha_rad"], "-"],
        [f"realtime factor ({metrics['realtime_factor.autopilots']})", rtf, ">= 100"],
        ["realtime factor, CPU time", rtf_cpu, "-"],
        ["realtime factor (no autopilots)", bare, "-"],
        ["realtime factor (no autopilots), CPU time", bare_cpu, "-"],
    ]
    rows += [[k, v, "-"] for k, v in metrics.items() if k.startswith("turbulence.")]
    rows += [
        [k, v, "-"]
        for k, v in metrics.items()
        if k.startswith(("guided.", "sensors.")) and isinstance(v, int | float)
    ]
    print(table(["quantity", "value", "thesis / target"], rows, title="sitl dynamics"))
    metrics["criteria"] = _criteria(metrics)
    print(table(["criterion", "met"], [[k, v] for k, v in metrics["criteria"].items()]))
    if args.json is not None:
        from sitl.bench.gps_plot import plot_gps_noise

        png = plot_gps_noise(args.json.with_name(args.json.stem + "_gps.png"), args.seed)
        metrics["gps_plot"] = str(png)
        print(f"wrote {png}")
    write_json(args.json, metrics)
    return 0
