"""``python -m companion.bench latency RUN``: the companion's frame-to-setpoint latency on a
recorded flight, replayed to a real ``companion run`` over loopback UDP in lockstep.

::

    python -m companion.bench latency RUN [--config FILE] [--out DIR] [--frames N]
                                          [--wait S] [--json PATH]

``RUN`` is a recording folder (a demo's ``--out``, or ``sitl run --out``): its ``run.tlog``
is replayed, and its ``companion.toml`` (or ``--config``) configures the companion, with
the link pointed at this process. This process is the other side of the wire: it sends the
recorded autopilot and tanker packets, byte for byte and in their recorded order, and after
each frame's last image chunk waits (at most ``--wait`` s) for the setpoint answering that
frame, as the SITL's lockstep does. The companion's setpoints do not steer anything here
(the recording is replayed as it was), so every run sees the same packets in the same
order, without the simulator's work on the same cores: two versions of the code are
compared on one input, and the hash of the setpoints received (``setpoints_sha256``) says
whether a change altered what the companion commands.

The figures come from the companion's own frame log (``DIR/frames.jsonl``, see
:mod:`companion.service`): ``latency_ms`` p50/p99 over the frames answered with a setpoint
(frame received to setpoint written), the stage medians, and ``latency_over_decode``, the
p50 over the median JPEG decode (OpenCV ``imdecode`` of the same 640x480 frames in the same
process): the latency in units of the machine's speed at that moment, which on a shared
machine drifts by 2x within minutes. Exit 0 when at least one setpoint came back, 1
otherwise, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.demo import ROOT, JsonlTail, stage_medians, stop_process
from companion.link import COMPANION_COMPONENT

__all__ = ["BenchError", "ReplayCounts", "latency_figures", "main", "replay"]

_SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"
STAGES = (
    "decode", "rx_decoded", "rx_hook", "plan", "corners", "match", "pose", "loop_chain",
    "loop_fuse", "loop_guide", "loop_send", "rx_sent",
)  # fmt: skip


class BenchError(ValueError):
    """A bad bench input (the message names it)."""


@dataclass
class ReplayCounts:
    """What the replay sent and got back."""

    packets: int = 0
    frames: int = 0
    setpoints: int = 0
    timeouts: int = 0  # frames not answered within the wait
    setpoints_sha256: str = ""


def companion_config(source: Path, port: int) -> str:
    """The config text of ``source`` with its link pointed at ``udpout:127.0.0.1:port``."""
    text = source.read_text(encoding="utf-8")
    out, n = re.subn(
        r'(?m)^url = "(udpin|udpout|tcp):[^"]*"', f'url = "udpout:127.0.0.1:{port}"', text
    )
    if n != 1:
        raise BenchError(f"{source}: expected one [link] url line (udpin/udpout/tcp); found {n}")
    return out


class _Replies:
    """The companion's packets on the replayer's socket, parsed by pymavlink."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True
        self.peer: tuple[str, int] | None = None
        self.digest = hashlib.sha256()
        self.setpoints = 0
        self.newest_stamp_ms = -1

    def poll(self, timeout_s: float) -> None:
        """Read what arrives within ``timeout_s`` (returns after the first datagram)."""
        self.sock.settimeout(max(timeout_s, 1e-4))
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return
        self.peer = addr
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == _SETPOINT:
                self.setpoints += 1
                self.digest.update(m.get_payload())
                self.newest_stamp_ms = max(self.newest_stamp_ms, int(m.time_boot_ms))

    def wait(self, until: float, done: Callable[[], bool]) -> bool:
        """Poll until ``done()`` or ``until`` (monotonic s); returns ``done()``."""
        while not done() and time.monotonic() < until:
            self.poll(until - time.monotonic())
        return done()

    def answered(self, stamp_ms: int) -> Callable[[], bool]:
        """Whether a setpoint stamped ``stamp_ms`` or later has come back."""
        return lambda: self.newest_stamp_ms >= stamp_ms


def replay(
    tlog: Path, sock: socket.socket, max_frames: int, wait_s: float, connect_s: float = 60.0
) -> ReplayCounts:
    """Send the recorded non-companion packets of ``tlog`` from ``sock`` to the first
    address that writes to it, one frame at a time (see the module docstring)."""
    replies = _Replies(sock)
    if not replies.wait(time.monotonic() + connect_s, lambda: replies.peer is not None):
        raise BenchError(f"no packet from the companion within {connect_s:g} s")
    assert replies.peer is not None
    counts = ReplayCounts()
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    stamp_ms: int | None = None
    packets = 0
    while counts.frames < max_frames:
        m = log.recv_match()
        if m is None:
            break
        if m.get_srcComponent() == COMPANION_COMPONENT or m.get_type() == "BAD_DATA":
            continue  # what the companion sent in the recording
        sock.sendto(m.get_msgbuf(), replies.peer)
        counts.packets += 1
        kind = m.get_type()
        if kind == "CAMERA_IMAGE_CAPTURED":
            stamp_ms = int(m.time_boot_ms)
        elif kind == "DATA_TRANSMISSION_HANDSHAKE":
            packets = int(m.packets)
        elif kind == "ENCAPSULATED_DATA" and int(m.seqnr) == packets - 1:
            counts.frames += 1
            until = time.monotonic() + wait_s
            if stamp_ms is None or not replies.wait(until, replies.answered(stamp_ms)):
                counts.timeouts += 1
            stamp_ms = None
        elif counts.packets % 64 == 0:
            replies.poll(0.0)  # keep the socket drained (heartbeats, requests)
    last = replies.answered(replies.newest_stamp_ms + 1)
    replies.wait(time.monotonic() + 0.2, last)  # the answers still on their way
    counts.setpoints = replies.setpoints
    counts.setpoints_sha256 = replies.digest.hexdigest()
    return counts


def latency_figures(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Latency p50/p99, stage medians and the ratio to the decode from frame-log records."""
    sent = [r for r in rows if "rx_sent" in (r.get("timings_ms") or {})]
    lat = np.array([r["timings_ms"]["rx_sent"] for r in sent], dtype=np.float64)
    stages = stage_medians(sent, STAGES)
    p50 = float(np.percentile(lat, 50)) if len(lat) else None
    decode = stages.get("decode")
    return {
        "frames_logged": len(rows),
        "frames_with_setpoint": len(sent),
        "latency_ms": {
            "p50": p50,
            "p99": float(np.percentile(lat, 99)) if len(lat) else None,
        },
        "stages_ms": stages,
        "latency_over_decode": None if p50 is None or not decode else p50 / decode,
    }


def run_latency(args: argparse.Namespace) -> int:
    run: Path = args.run
    tlog = run / "run.tlog"
    config = args.config if args.config is not None else run / "companion.toml"
    for path in (tlog, config):
        if not path.is_file():
            raise BenchError(
                f"{path}: not found (a recording folder has run.tlog and companion.toml)"
            )
    if not (args.frames >= 1 and args.wait > 0):
        raise BenchError(f"--frames {args.frames} and --wait {args.wait} must be > 0")
    out: Path = args.out.resolve()  # the companion runs in the repository root
    out.mkdir(parents=True, exist_ok=True)
    frame_log = out / "frames.jsonl"
    frame_log.unlink(missing_ok=True)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        cfg = out / "companion.toml"
        cfg.write_text(companion_config(config, sock.getsockname()[1]), encoding="utf-8")
        cmd = [sys.executable, "-m", "companion", "run", "--config", str(cfg),
               "--frame-log", str(frame_log)]  # fmt: skip
        t0 = time.monotonic()
        with open(out / "companion.log", "wb") as logf:
            proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, cwd=ROOT)
            try:
                counts = replay(tlog, sock, args.frames, args.wait)
            finally:
                stop_process(proc, signal.SIGTERM)
        wall_s = time.monotonic() - t0
    rows = JsonlTail(frame_log).read() if frame_log.exists() else []
    result = {
        "run": str(run),
        **latency_figures(rows),
        "replay": asdict(counts),
        "wall_s": wall_s,
    }
    print(_table(result))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0 if counts.setpoints > 0 else 1


def _table(r: dict[str, Any]) -> str:
    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f}"

    lat, rep = r["latency_ms"], r["replay"]
    ratio = r["latency_over_decode"]
    lines = [
        f"replayed {r['run']}: {rep['frames']} frames, {rep['packets']} packets, "
        f"{rep['setpoints']} setpoints back, {rep['timeouts']} unanswered, {r['wall_s']:.1f} s",
        f"latency p50 {ms(lat['p50'])} ms, p99 {ms(lat['p99'])} ms over "
        f"{r['frames_with_setpoint']} frames; p50 / decode = "
        + ("-" if ratio is None else f"{ratio:.2f}"),
        "stage (median, ms since the frame was received unless loop_*/plan/decode):",
    ]
    lines += [f"  {k:<12} {v:7.2f}" for k, v in r["stages_ms"].items()]
    lines.append(f"setpoints sha256 {rep['setpoints_sha256'][:16]}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m companion.bench", description=(__doc__ or "").split("\n", 1)[0]
    )
    sub = p.add_subparsers(dest="command", required=True)
    lat = sub.add_parser("latency", help="replay a recording to companion run, in lockstep")
    lat.add_argument("run", type=Path, help="recording folder (run.tlog, companion.toml)")
    lat.add_argument("--config", type=Path, default=None, help="companion config (RUN's)")
    lat.add_argument("--out", type=Path, default=Path("bench-out"), help="output folder")
    lat.add_argument("--frames", type=int, default=100_000, help="frames to replay (all)")
    lat.add_argument("--wait", type=float, default=0.5, help="wait per frame for its setpoint, s")
    lat.add_argument("--json", type=Path, default=None, help="write the figures here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run_latency(args)
    except BenchError as exc:
        print(f"companion.bench: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
