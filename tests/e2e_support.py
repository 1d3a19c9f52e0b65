"""Process launching for the end-to-end tests: the SITL, a MAVLink router and the companion
as separate processes on loopback UDP, stopped in every case.

``companion.demo`` runs the SITL and the companion wired directly to each other; these
helpers run the same two commands with a router (MAVProxy) between them, the way
mavlink-router or MAVProxy sit on a real companion computer::

    SITL (bound to sitl_port) <-- udpout -- MAVProxy -- udpin (router_port) <-- udpout -- companion

The pure parts (command lines, log reading) are kept apart from :class:`ProcessGroup`,
which starts processes and always stops them.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from pymavlink.dialects.v20 import common as mavlink2

from companion.demo import JsonlTail

__all__ = [
    "CLIENT_TIMEOUT_S",
    "MAVPROXY",
    "ROOT",
    "FrameLogTail",
    "ImageTransfer",
    "ProcessGroup",
    "TlogContent",
    "UdpSocket",
    "companion_command",
    "free_udp_port",
    "mavproxy_router_command",
    "read_tlog",
    "sitl_command",
    "udp_sockets",
    "wait_until",
]

ROOT = Path(__file__).resolve().parent.parent
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
CLIENT_TIMEOUT_S = 5.0  # s: MAVProxy forgets a udpin client silent this long


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 free right now (the kernel's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- command lines ------------------------------------------------------------------------
def sitl_command(scenario: Path, out: Path, port: int, wait_client_s: float = 60.0) -> list[str]:
    """The demo's SITL command: lockstep, bound to 127.0.0.1:``port``, recording to ``out``."""
    return [sys.executable, "-m", "sitl.cli", "run", "--scenario", str(scenario), "--lockstep",
            "--out", str(out), "--port", str(port), "--wait-client", f"{wait_client_s:g}",
            "--quiet"]  # fmt: skip


def companion_command(config: Path, frame_log: Path) -> list[str]:
    """The demo's companion command."""
    return [sys.executable, "-m", "companion", "run", "--config", str(config),
            "--frame-log", str(frame_log)]  # fmt: skip


def mavproxy_router_command(
    master_port: int, out_port: int, logfile: Path, source_system: int = 254
) -> list[str]:
    """MAVProxy as a pure router between the SITL and the companion.

    Parameters
    ----------
    master_port : int
        The SITL's port; MAVProxy connects with ``udpout`` (the SITL answers its address).
    out_port : int
        MAVProxy listens here (``udpin``) for the companion, which connects with ``udpout``
        and is answered at the address its packets came from.
    logfile : Path
        MAVProxy's telemetry log: every packet from the master and every packet it
        forwarded from the output, each behind an 8-byte timestamp.
    source_system : int
        MAVProxy's own system id: not the companion's (1) and not on the SITL's allow-list
        ({1, 255}), so that MAVProxy's start-up HEARTBEAT cannot count as the SITL's client.

    Notes
    -----
    No modules (``--default-modules=``): with its defaults MAVProxy sends PARAM_REQUEST_LIST,
    MAVFTP and COMMAND_LONG requests, addressed to whichever vehicle it detected first.
    ``--streamrate=-1``: no REQUEST_DATA_STREAM to the vehicle (the companion sets its own
    rates with SET_MESSAGE_INTERVAL; an ArduPilot would let REQUEST_DATA_STREAM override
    them). ``--heartbeat-rate=0``: no periodic HEARTBEAT of MAVProxy's own; it still sends
    one when its main loop starts ("Waiting for heartbeat"), hence ``source_system``. So
    the SITL's ``--wait-client`` waits for the companion's HEARTBEAT, which reaches it only
    through the router. ``--udp-timeout``: the ``udpin`` output sends every packet to each
    address that ever wrote to it; when the companion reconnects (a new socket, a new source
    port) the old address would keep receiving everything unless it is forgotten after
    ``CLIENT_TIMEOUT_S`` of silence (the companion sends a HEARTBEAT every second). MAVProxy
    forwards each packet's original bytes (no re-packing while signing is off), one datagram
    per packet.
    """
    for name, port in (("master_port", master_port), ("out_port", out_port)):
        if not 1 <= port <= 65535:
            raise ValueError(f"{name} = {port!r}: want 1..65535")
    if not 1 <= source_system <= 255 or source_system in (1, 255):
        raise ValueError(f"source_system = {source_system!r}: want 2..254 (not the companion's 1)")
    return [
        sys.executable,
        str(MAVPROXY),
        f"--master=udpout:127.0.0.1:{master_port}",
        f"--out=udpin:127.0.0.1:{out_port}",
        "--daemon",
        "--non-interactive",
        "--default-modules=",
        "--streamrate=-1",
        "--heartbeat-rate=0",
        f"--udp-timeout={CLIENT_TIMEOUT_S:g}",
        f"--source-system={source_system}",
        f"--logfile={logfile}",
    ]


# -- logs ---------------------------------------------------------------------------------
@dataclass
class ImageTransfer:
    """One camera frame seen in a telemetry log (from its CAMERA_IMAGE_CAPTURED on)."""

    image_index: int
    time_boot_ms: int
    packets: int | None = None  # ENCAPSULATED_DATA packets the handshake announced
    chunks: int = 0  # ENCAPSULATED_DATA packets logged


@dataclass
class TlogContent:
    """What a telemetry log holds.

    Attributes
    ----------
    counts : Counter
        ``(sysid, compid, message type) -> count``.
    images : list of ImageTransfer
        In log order.
    setpoint_stamps : set of int, ms
        ``time_boot_ms`` of every SET_POSITION_TARGET_LOCAL_NED from the companion (1, 191).
    """

    counts: Counter[tuple[int, int, str]] = field(default_factory=Counter)
    images: list[ImageTransfer] = field(default_factory=list)
    setpoint_stamps: set[int] = field(default_factory=set)


def _tlog_packets(data: bytes) -> list[bytes]:
    """Split a telemetry log into its MAVLink packets (each record: an 8-byte big-endian
    timestamp in microseconds, then one MAVLink 1 or 2 packet)."""
    packets, i = [], 0
    while i + 8 + 8 <= len(data):
        j = i + 8
        magic, length = data[j], data[j + 1]
        if magic == mavlink2.PROTOCOL_MARKER_V2:
            signed = data[j + 2] & mavlink2.MAVLINK_IFLAG_SIGNED
            end = j + 10 + length + 2 + (mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
        elif magic == mavlink2.PROTOCOL_MARKER_V1:
            end = j + 6 + length + 2
        else:
            raise ValueError(f"tlog byte {j}: {magic:#04x} is no MAVLink start marker")
        if end > len(data):
            break  # a record cut short when the writer stopped
        packets.append(data[j:end])
        i = end
    return packets


def read_tlog(path: Path) -> TlogContent:
    """Read a telemetry log: the SITL's ``run.tlog`` or MAVProxy's ``--logfile``."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    out = TlogContent()
    for packet in _tlog_packets(path.read_bytes()):
        for m in mav.parse_buffer(packet) or []:
            kind = m.get_type()
            if kind == "BAD_DATA":
                continue
            src = (m.get_srcSystem(), m.get_srcComponent())
            out.counts[(*src, kind)] += 1
            if kind == "CAMERA_IMAGE_CAPTURED":
                out.images.append(ImageTransfer(int(m.image_index), int(m.time_boot_ms)))
            elif kind == "DATA_TRANSMISSION_HANDSHAKE" and out.images:
                out.images[-1].packets = int(m.packets)
            elif kind == "ENCAPSULATED_DATA" and out.images:
                out.images[-1].chunks += 1
            elif kind == "SET_POSITION_TARGET_LOCAL_NED" and src == (1, 191):
                out.setpoint_stamps.add(int(m.time_boot_ms))
    return out


@dataclass(frozen=True)
class UdpSocket:
    """A process's UDP socket as the kernel reports it (``/proc/net/udp``, Linux)."""

    port: int  # local port
    rx_queue_bytes: int  # waiting to be read
    drops: int  # datagrams dropped on arrival (receive buffer full)


def udp_sockets(pid: int) -> list[UdpSocket]:
    """The IPv4 UDP sockets process ``pid`` holds; empty if the process is gone."""
    inodes = set()
    try:
        fds = list(Path(f"/proc/{pid}/fd").iterdir())
    except OSError:
        return []
    for fd in fds:
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[len("socket:[") : -1]))
    found = []
    for line in Path("/proc/net/udp").read_text(encoding="ascii").splitlines()[1:]:
        f = line.split()
        if int(f[9]) in inodes:
            port = int(f[1].rpartition(":")[2], 16)
            rx = int(f[4].rpartition(":")[2], 16)
            found.append(UdpSocket(port, rx, int(f[12])))
    return found


class FrameLogTail(JsonlTail):
    """The companion's per-frame log read while it grows: the phase and how long (in
    autopilot time) the current ``hold`` has lasted, as the companion itself sees it."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.records = 0
        self.phase = "-"
        self.t_s = 0.0
        self.hold_since_s: float | None = None

    def read(self) -> list[dict[str, Any]]:
        """Take in the complete lines appended since the last call (and return them)."""
        rows = super().read()
        for r in rows:
            self.records += 1
            if r.get("stamp_ns") is None:
                continue
            self.t_s = float(r["stamp_ns"]) * 1e-9
            self.phase = str(r.get("phase", "-"))
            if self.phase != "hold":
                self.hold_since_s = None
            elif self.hold_since_s is None:
                self.hold_since_s = self.t_s
        return rows

    def hold_s(self) -> float:
        """Autopilot seconds the current hold has lasted (0 outside hold)."""
        return 0.0 if self.hold_since_s is None else self.t_s - self.hold_since_s


# -- processes ----------------------------------------------------------------------------
@dataclass
class _Managed:
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    log: IO[bytes]
    stop_signal: int


@dataclass
class ProcessGroup:
    """Started processes, each logging to ``<dir>/<name>.log``; :meth:`close` (also on
    leaving the ``with`` block, whatever happened) stops them in start order with their
    own signal, kills any that do not exit within ``stop_timeout_s``, and closes the logs.
    """

    log_dir: Path
    stop_timeout_s: float = 10.0
    members: list[_Managed] = field(default_factory=list)
    return_codes: dict[str, int] = field(default_factory=dict)

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(
        self,
        name: str,
        cmd: list[str],
        stop_signal: int = signal.SIGTERM,
        env: dict[str, str] | None = None,
    ) -> subprocess.Popen[bytes]:
        """Start ``cmd`` from the project root with the project on ``PYTHONPATH``."""
        if any(m.name == name for m in self.members):
            raise ValueError(f"name = {name!r}: already started")
        base = dict(
            os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
        )
        log_path = self.log_dir / f"{name}.log"
        log = log_path.open("wb")
        try:
            proc = subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, env={**base, **(env or {})}, cwd=ROOT
            )
        except OSError:
            log.close()
            raise
        self.members.append(_Managed(name, proc, log_path, log, stop_signal))
        return proc

    def exited(self) -> str | None:
        """``"<name> exited (<code>)"`` for the first member that has exited, else None."""
        for m in self.members:
            if m.proc.poll() is not None:
                return f"{m.name} exited ({m.proc.returncode})"
        return None

    def pid(self, name: str) -> int:
        """The process id of the member ``name``."""
        for m in self.members:
            if m.name == name:
                return int(m.proc.pid)
        raise ValueError(f"name = {name!r}: no such process")

    def log_text(self, name: str) -> str:
        """What the member ``name`` wrote so far."""
        for m in self.members:
            if m.name == name:
                m.log.flush()
                return m.log_path.read_text(encoding="utf-8", errors="replace")
        raise ValueError(f"name = {name!r}: no such process")

    def close(self) -> None:
        """Stop every member (idempotent); return codes go to :attr:`return_codes`."""
        for m in self.members:
            if m.proc.poll() is None:
                m.proc.send_signal(m.stop_signal)
                try:
                    m.proc.wait(self.stop_timeout_s)
                except subprocess.TimeoutExpired:
                    m.proc.kill()
                    m.proc.wait()
            self.return_codes.setdefault(m.name, int(m.proc.returncode))
            m.log.close()


def wait_until(
    done: Callable[[], bool], group: ProcessGroup, time_limit_s: float, period_s: float = 0.25
) -> str:
    """Poll ``done()`` until it is true (``"done"``), a member exits (why) or
    ``time_limit_s`` of wall time passes (``"time limit"``)."""
    deadline = time.monotonic() + time_limit_s
    while time.monotonic() < deadline:
        if done():
            return "done"
        if (why := group.exited()) is not None:
            return why
        time.sleep(period_s)
    return "time limit"
