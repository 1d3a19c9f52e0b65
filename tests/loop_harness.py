"""One closed-loop run through the fault proxy (test support).

::

    python -m sitl.cli run --lockstep ...  <->  FaultProxy  <->  python -m companion run ...

:func:`run_through_proxy` writes the demo's inputs (:func:`companion.demo.write_inputs`:
the refuel scenario, the companion config pointing at the proxy), turns signing on in the
companion config when given a key, starts the SITL and the companion as separate
processes, lets them fly until ``until(run)`` says so (or ``time_limit_s`` wall seconds),
then notes whether the companion was still alive, stops the SITL with SIGINT and the
companion with SIGTERM, and returns a :class:`LoopRun` with everything the tests look at:
the proxy's records, the frame log, the companion's log lines, exit codes.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mavlink_proxy import FaultPlan, FaultProxy

from companion.demo import stop_process, write_inputs
from companion.logs import parse_logfmt

__all__ = ["ROOT", "LoopRun", "run_through_proxy"]

ROOT = Path(__file__).resolve().parent.parent
LOCKSTEP_TIMEOUT_S = 0.25  # wall bound of each lockstep wait (a dropped frame costs this)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    out = []
    if path.exists():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut by the stop
    return out


@dataclass
class LoopRun:
    """A finished run (see the module docstring)."""

    out: Path
    proxy: FaultProxy
    companion_alive_at_end: bool = False
    companion_rc: int | None = None
    companion_stop_s: float | None = None  # wall seconds from SIGTERM to exit
    sitl_rc: int | None = None
    wall_s: float = 0.0
    stop_reason: str = ""
    _frames: list[dict[str, Any]] | None = field(default=None, repr=False)

    @property
    def frames(self) -> list[dict[str, Any]]:
        """The companion's frame log records."""
        if self._frames is None:
            self._frames = _read_jsonl(self.out / "frames.jsonl")
        return self._frames

    def log_lines(self) -> list[dict[str, str]]:
        """The companion's logfmt lines, parsed (other lines, e.g. libjpeg's, skipped)."""
        out = []
        text = (self.out / "companion.log").read_text(encoding="utf-8", errors="replace")
        for line in text.splitlines():
            if line.startswith("ts="):
                try:
                    out.append(parse_logfmt(line))
                except ValueError:
                    continue
        return out

    def companion_log(self) -> str:
        """The companion's stdout and stderr."""
        return (self.out / "companion.log").read_text(encoding="utf-8", errors="replace")


def _stop(proc: subprocess.Popen[bytes], sig: int, timeout_s: float) -> tuple[int, float]:
    """:func:`companion.demo.stop_process`, timed: (exit code, seconds to exit)."""
    t0 = time.monotonic()
    code = stop_process(proc, sig, timeout_s)
    return code, time.monotonic() - t0


def run_through_proxy(
    out: Path,
    plan: FaultPlan,
    until: Callable[[LoopRun], bool],
    *,
    key: bytes | None = None,
    duration_s: float = 120.0,
    t_f_s: float = 15.0,
    time_limit_s: float = 120.0,
    seed: int = 0,
) -> LoopRun:
    """Fly the refuel scenario through a :class:`FaultProxy` with ``plan`` (see the module
    docstring). ``until`` is polled every 0.25 s with the run so far."""
    t0 = time.monotonic()
    sitl_port = _free_udp_port()
    proxy = FaultProxy(sitl_port, plan, key=key, seed=seed).start()
    run = LoopRun(out, proxy)
    try:
        scenario, config = write_inputs(out, seed, "light", duration_s, proxy.port, t_f_s)
        if key is not None:
            key_file = out / "mavlink.key"
            key_file.write_text(key.hex() + "\n", encoding="ascii")
            key_file.chmod(0o600)
            text = config.read_text(encoding="utf-8")
            text = text.replace(
                "allow_sysids = [2]\n", f'allow_sysids = [2]\nsigning_key_file = "{key_file}"\n'
            )
            config.write_text(text, encoding="utf-8")
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        logs: list[IO[bytes]] = [open(out / "sitl.log", "wb"), open(out / "companion.log", "wb")]
        sitl_cmd = [sys.executable, "-m", "sitl.cli", "run", "--scenario", str(scenario),
                    "--lockstep", "--lockstep-timeout", f"{LOCKSTEP_TIMEOUT_S:g}", "--out",
                    str(out), "--port", str(sitl_port), "--wait-client", "60",
                    "--quiet"]  # fmt: skip
        comp_cmd = [sys.executable, "-m", "companion", "run", "--config", str(config),
                    "--frame-log", str(out / "frames.jsonl")]  # fmt: skip
        sitl = subprocess.Popen(
            sitl_cmd, stdout=logs[0], stderr=subprocess.STDOUT, env=env, cwd=ROOT
        )
        comp = subprocess.Popen(
            comp_cmd, stdout=logs[1], stderr=subprocess.STDOUT, env=env, cwd=ROOT
        )
        try:
            run.stop_reason = "time limit"
            while time.monotonic() - t0 < time_limit_s:
                time.sleep(0.25)
                run._frames = None
                if until(run):
                    run.stop_reason = "done"
                    break
                if sitl.poll() is not None:
                    run.stop_reason = f"sitl exited ({sitl.returncode})"
                    break
                if comp.poll() is not None:
                    run.stop_reason = f"companion exited ({comp.returncode})"
                    break
            run.companion_alive_at_end = comp.poll() is None
        finally:
            run.sitl_rc, _ = _stop(sitl, signal.SIGINT, 10.0)
            run.companion_rc, run.companion_stop_s = _stop(comp, signal.SIGTERM, 10.0)
            for f in logs:
                f.close()
    finally:
        proxy.close()
    run._frames = None
    run.wall_s = time.monotonic() - t0
    return run
