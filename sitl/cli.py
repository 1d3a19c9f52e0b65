"""The ``sitl`` command: run a scenario as a MAVLink vehicle with a camera.

::

    sitl run --scenario NAME|FILE [--lockstep] [--speed X] [--duration S] [--out DIR]
             [--port N] [--tcp] [--remote HOST:PORT] [--lockstep-timeout S]
             [--wait-client S] [--video] [--quiet]

(also ``python -m sitl.cli run ...``). The autopilot listens on 127.0.0.1:PORT (UDP by
default: connect the companion or a ground station with ``udpout:127.0.0.1:PORT``; or
give ``--remote`` for one listening with ``udpin``). While running, one progress line on
standard error is rewritten in place: simulation time, real-time factor, range to the
tanker, frames and setpoints. The recording goes to ``--out`` (default
``sitl-out/<scenario>``): ``run.tlog``, ``truth.jsonl`` (and ``video.avi``).

Exit status: 0 when the run ends, 2 for a bad scenario file or bad options (the message
names the key and the value), 130 when interrupted.
"""

from __future__ import annotations

import os

# One BLAS thread: the simulator's small matrices gain nothing from more, and OpenBLAS's
# idle worker threads spin for a while after each LQR design and steal the loop's core.
# Set before numpy is first imported (by the sitl modules below).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import math
import signal
import sys
from pathlib import Path
from types import FrameType

from sitl.runner import RunnerError, RunOptions, RunStatus, SitlRun
from sitl.scenario import ScenarioError, load_scenario

__all__ = ["build_parser", "main"]


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"--remote = {text!r}: want HOST:PORT")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sitl``."""
    p = argparse.ArgumentParser(prog="sitl", description=__doc__.splitlines()[0] if __doc__ else "")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario")
    r.add_argument("--scenario", required=True, help="shipped name (refuel, collision) or a file")
    r.add_argument("--lockstep", action="store_true", help="wait for each frame's setpoint")
    r.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="real-time speed factor (1; 0: as fast as possible)",
    )
    r.add_argument("--duration", type=float, default=None, help="simulated seconds")
    r.add_argument("--out", type=Path, default=None, help="recording directory")
    r.add_argument("--port", type=int, default=14550, help="autopilot port (14550; 0: any)")
    r.add_argument("--tcp", action="store_true", help="serve TCP instead of UDP")
    r.add_argument("--remote", type=_address, default=None, help="also send to HOST:PORT")
    r.add_argument(
        "--lockstep-timeout", type=float, default=0.5, help="bound of each lockstep wait, s"
    )
    r.add_argument(
        "--wait-client", type=float, default=0.0, help="wait up to S s for a client first"
    )
    r.add_argument("--video", action="store_true", help="also write video.avi")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def _progress(status: RunStatus) -> None:
    sys.stderr.write("\r" + status.line())
    sys.stderr.flush()


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _stop_on_signals() -> dict[int, object]:
    """SIGINT and SIGTERM end the run like Ctrl-C (recorders closed, exit 130), also when
    the SITL was started with SIGINT ignored, as a shell's background jobs are (the demo
    under nohup otherwise ran on to the scenario's end after being told to stop). Returns
    the handlers replaced."""
    return {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``sitl`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        out = args.out if args.out is not None else Path("sitl-out") / scenario.name
        options = RunOptions(
            lockstep=args.lockstep,
            speed=math.inf if args.speed == 0 else args.speed,
            duration_s=args.duration,
            out_dir=out,
            transport="tcp" if args.tcp else "udp",
            port=args.port,
            remote=args.remote,
            lockstep_timeout_s=args.lockstep_timeout,
            video=args.video,
        )
        run = SitlRun(scenario, options)
    except (ScenarioError, RunnerError) as e:
        print(f"sitl: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # port in use, unwritable --out
        print(f"sitl: error: {e}", file=sys.stderr)
        return 2
    host, port = run.address
    proto = "tcp" if args.tcp else "udp"
    mode = "lockstep" if args.lockstep else f"real time x{options.speed:g}"
    print(
        f"sitl: scenario {scenario.name!r} ({mode}, {run.duration_s:g} s) on {proto} "
        f"{host}:{port}; recording to {out}",
        file=sys.stderr,
    )
    replaced = _stop_on_signals()
    try:
        with run:
            if args.wait_client > 0 and not run.wait_for_client(args.wait_client):
                print(f"sitl: no client within {args.wait_client:g} s; running", file=sys.stderr)
            status = run.run(progress=None if args.quiet else _progress)
    except KeyboardInterrupt:
        print("\nsitl: interrupted", file=sys.stderr)
        return 130
    finally:
        for sig, handler in replaced.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
    if not args.quiet:
        sys.stderr.write("\n")
    print(f"sitl: done: {status.line()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
