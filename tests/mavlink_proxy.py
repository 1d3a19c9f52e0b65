"""A fault-injecting MAVLink man in the middle on loopback UDP (test support).

::

    SITL (127.0.0.1:sitl_port) <-- back socket -- FaultProxy -- front socket <-- udpout -- companion

The proxy parses every datagram with pymavlink and forwards it. Companion -> SITL traffic
is forwarded byte for byte (and recorded: setpoints, commands, whether it was signed with
the key). SITL -> companion traffic is re-packed packet by packet, keeping each packet's
system, component and sequence number, signed with ``key`` when one is given (the proxy
is then the signing router in front of a companion with signing on), one datagram out per
datagram in. On the way it applies the faults of a :class:`FaultPlan`, keyed to the
simulation time it reads from the SITL's own messages:

``corrupt``
    JPEG bytes changed inside ENCAPSULATED_DATA, re-packed so that the MAVLink CRC (and
    signature) are valid: a corrupt JPEG reaches the decoder. Frames alternate between a
    destroyed header (undecodable) and scrambled scan data (decodes to garbage).
``truncate``
    Frames alternate between a dropped middle chunk, dropped tail chunks, and a chunk cut
    in half at the end of its datagram (a truncated MAVLink packet).
``nan``
    Every other ATTITUDE, LOCAL_POSITION_NED and HIGHRES_IMU (of the UAV and the tanker)
    with every float field NaN (or +inf, alternately).
``foreign``
    After each frame announcement: COMMAND_LONG (DO_SET_MODE, ARM_DISARM) and SET_MODE
    from system :data:`FOREIGN_CMD_SYSID`, and an autopilot-like HEARTBEAT, ATTITUDE and
    LOCAL_POSITION_NED from system :data:`FOREIGN_TLM_SYSID` (validly signed: a system that
    holds the key but is not on the allow-list).
``unsigned``
    After each frame announcement, as the autopilot (1, 1): an unsigned ATTITUDE with a
    wrong attitude, an unsigned COMMAND_LONG, and a HEARTBEAT signed with a wrong key and a
    timestamp a day ahead (a forger trying to lock the genuine stream out).
``blank``
    Each frame replaced by a uniform grey JPEG of the same size (no corners).
``silence``
    Nothing in either direction for at least ``silence_s`` wall seconds, ending just before
    a frame announcement (the first thing the companion hears again is a frame) at a moment
    when the companion's newest socket is known (:meth:`FaultProxy._address_settled`).
``probe``
    ``probe_after_s`` simulated seconds after the silence, one more packet for each of the
    companion's rate-limited log keys (a COMMAND_LONG from :data:`FOREIGN_CMD_SYSID`, a
    HEARTBEAT from :data:`FOREIGN_TLM_SYSID`, an unsigned ATTITUDE, a NaN message of each
    type): its log line carries the exact count of the suppressed ones before it.

Every fault applied is recorded (:attr:`FaultProxy.faults`) with the wall time, the
simulation time and the image index it touched.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = [
    "FOREIGN_CMD_SYSID",
    "FOREIGN_TLM_SYSID",
    "NAN_TYPES",
    "Fault",
    "FaultPlan",
    "FaultProxy",
    "WireSetpoint",
    "Window",
    "blank_jpeg",
]

FOREIGN_CMD_SYSID = 77
FOREIGN_TLM_SYSID = 78
NAN_TYPES = ("ATTITUDE", "LOCAL_POSITION_NED", "HIGHRES_IMU")
PAYLOAD = 253  # bytes of image data per ENCAPSULATED_DATA
_EPOCH_2015 = 1420070400  # MAVLink signing timestamps count 10 us from 2015-01-01
_WRONG_KEY = bytes(range(100, 132))
_DAY_10US = 24 * 3600 * 100_000


def _signing_now() -> int:
    return int((time.time() - _EPOCH_2015) * 100_000)


@dataclass(frozen=True)
class Window:
    """Simulation seconds ``[start_s, end_s)``."""

    start_s: float
    end_s: float

    def __contains__(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


@dataclass(frozen=True)
class FaultPlan:
    """When each fault is applied (simulation seconds; None: never)."""

    corrupt: Window | None = None
    truncate: Window | None = None
    nan: Window | None = None
    foreign: Window | None = None
    unsigned: Window | None = None
    blank: Window | None = None
    silence_at_s: float | None = None
    silence_s: float = 10.0
    probe_after_s: float = 1.0


@dataclass(frozen=True)
class Fault:
    """One fault applied: what, when (wall clock ``time.time()`` and simulation ms), and
    the image index it touched (None for telemetry and injections)."""

    kind: str
    wall_s: float
    sim_ms: int
    image_index: int | None = None
    detail: str = ""


@dataclass(frozen=True)
class WireSetpoint:
    """A SET_POSITION_TARGET_LOCAL_NED the companion sent, as it went over the wire."""

    wall_s: float
    time_boot_ms: int
    type_mask: int
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    acceleration: tuple[float, float, float]


def blank_jpeg(width: int, height: int, quality: int = 90, level: int = 128) -> bytes:
    """A uniform grey JPEG (no corners anywhere)."""
    img = np.full((height, width, 3), level, np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2.imencode failed on a grey image")
    return bytes(buf.tobytes())


def _chunks(jpeg: bytes) -> list[list[int]]:
    out = []
    for k in range(0, len(jpeg), PAYLOAD):
        part = jpeg[k : k + PAYLOAD]
        out.append(list(part + bytes(PAYLOAD - len(part))))
    return out


@dataclass
class _FrameState:
    """The frame being forwarded: its index and what happens to it."""

    index: int | None = None
    fault: str | None = None
    packets: int = 0
    replaced: bool = False


class FaultProxy:
    """The man in the middle (see the module docstring).

    Parameters
    ----------
    sitl_port : int
        Where the SITL listens on 127.0.0.1.
    plan : FaultPlan
    key : bytes, optional
        32-byte signing secret: re-sign the SITL's traffic and check the companion's.
    seed : int
        Seed of the byte scrambling.
    """

    def __init__(
        self, sitl_port: int, plan: FaultPlan, key: bytes | None = None, seed: int = 0
    ) -> None:
        if not 1 <= sitl_port <= 65535:
            raise ValueError(f"sitl_port = {sitl_port!r}: want 1..65535")
        if key is not None and len(key) != 32:
            raise ValueError(f"key has {len(key)} bytes; want 32")
        self.plan = plan
        self.key = key
        self.sitl = ("127.0.0.1", sitl_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        for s in (self.front, self.back):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 21)
            s.setblocking(False)
        self._rng = np.random.default_rng(seed)
        self._from_sitl = mavlink2.MAVLink(None)
        self._from_sitl.robust_parsing = True
        self._from_comp = mavlink2.MAVLink(None)
        self._from_comp.robust_parsing = True
        if key is not None:  # verify what the companion signs
            self._from_comp.signing.secret_key = key
            self._from_comp.signing.timestamp = _signing_now()
        self._packer = mavlink2.MAVLink(None)
        self._plain = mavlink2.MAVLink(None)  # unsigned packets
        self._forger = mavlink2.MAVLink(None)  # wrong key, timestamps a day ahead
        self._forger.signing.secret_key = _WRONG_KEY
        self._forger.signing.sign_outgoing = True
        self._forger.signing.timestamp = _signing_now() + _DAY_10US
        if key is not None:
            self._packer.signing.secret_key = key
            self._packer.signing.sign_outgoing = True
        self._blank: bytes | None = None
        # state of the forwarding thread
        self.companion: tuple[str, int] | None = None
        self.companion_addrs: list[tuple[float, tuple[str, int]]] = []
        self.sim_ms = 0
        self._frame = _FrameState()
        self._in_window: Counter[str] = Counter()
        self._nan_seen: Counter[str] = Counter()
        self._nan_probe_due: set[str] = set()
        self._probed = False
        # what was seen and done (read by the test once stopped)
        self.faults: list[Fault] = []
        self.setpoints: list[WireSetpoint] = []
        self.to_sitl: Counter[str] = Counter()
        self.to_sitl_after_silence: Counter[str] = Counter()
        self.from_sitl: Counter[str] = Counter()
        self.companion_unsigned = 0
        self.companion_signed_ok = 0
        self.companion_bad = 0
        self.silence_start: tuple[float, int] | None = None  # (wall, sim ms)
        self.silence_end: tuple[float, int] | None = None
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-proxy", daemon=True)

    # -- lifecycle ------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port the companion connects to (``udpout:127.0.0.1:PORT``)."""
        return int(self.front.getsockname()[1])

    def start(self) -> FaultProxy:
        """Start forwarding (one thread)."""
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop forwarding and close both sockets."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.front.close()
        self.back.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def silent(self) -> bool:
        """True while the link is cut."""
        return self.silence_start is not None and self.silence_end is None

    @property
    def probed(self) -> bool:
        """True once every probe (foreign, unsigned, NaN of each type) has been sent."""
        return self._probed and not self._nan_probe_due

    def count(self, kind: str) -> int:
        """How many faults of ``kind`` were applied."""
        return sum(1 for f in self.faults if f.kind == kind)

    def images(self, kind: str) -> list[int]:
        """The image indices of the frames that got fault ``kind``."""
        return [f.image_index for f in self.faults if f.kind == kind and f.image_index is not None]

    # -- the loop -------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            except (OSError, ValueError):
                return
            for sock in ready:
                for _ in range(256):
                    try:
                        data, addr = sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError as exc:  # an ICMP error from a closed peer port
                        self.errors.append(f"recv: {exc}")
                        break
                    try:
                        if sock is self.front:
                            self._companion_datagram(data, addr)
                        else:
                            self._sitl_datagram(data)
                    except Exception as exc:  # recorded for the test to show, never fatal
                        self.errors.append(f"{type(exc).__name__}: {exc}")

    def _send(self, sock: socket.socket, data: bytes, addr: tuple[str, int] | None) -> None:
        if addr is None or not data:
            return
        try:
            sock.sendto(data, addr)
        except OSError as exc:
            self.errors.append(f"send to {addr}: {exc}")

    # -- companion -> SITL ----------------------------------------------------------------
    def _companion_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr != self.companion:
            self.companion = addr
            self.companion_addrs.append((time.time(), addr))
        msgs = self._from_comp.parse_buffer(data) or []
        if self.silent:
            return
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")).lower():
                    self.companion_unsigned += 1
                else:
                    self.companion_bad += 1
                continue
            if self.key is not None and m.get_signed():
                self.companion_signed_ok += 1
            self.to_sitl[kind] += 1
            if self.silence_end is not None:
                self.to_sitl_after_silence[kind] += 1
                if kind == "COMMAND_LONG":
                    self.to_sitl_after_silence[f"COMMAND_LONG/{m.command}"] += 1
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                self.setpoints.append(
                    WireSetpoint(
                        time.time(), int(m.time_boot_ms), int(m.type_mask),
                        (m.x, m.y, m.z), (m.vx, m.vy, m.vz), (m.afx, m.afy, m.afz),
                    )
                )  # fmt: skip
        self._send(self.back, data, self.sitl)

    # -- SITL -> companion ----------------------------------------------------------------
    def _sitl_datagram(self, data: bytes) -> None:
        msgs = self._from_sitl.parse_buffer(data) or []
        self._from_sitl.buf = bytearray()  # a datagram holds whole packets
        self._from_sitl.buf_index = 0
        self._from_sitl.expected_length = mavlink2.HEADER_LEN_V1 + 2
        out: list[bytes] = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            self._clock(m)
            if self._silence_gate(m):
                out.clear()
                continue
            out.extend(self._forward(m))
        if self.silent:
            return
        datagram = bytearray()
        for p in out:
            if p == b"":  # a cut: what came before leaves as one datagram
                self._send(self.front, bytes(datagram), self.companion)
                datagram = bytearray()
            else:
                datagram += p
        self._send(self.front, bytes(datagram), self.companion)

    def _clock(self, m: Any) -> None:
        self.from_sitl[m.get_type()] += 1
        boot = getattr(m, "time_boot_ms", None)
        if m.get_srcSystem() == 1 and isinstance(boot, int):
            self.sim_ms = max(self.sim_ms, boot)

    def _silence_gate(self, m: Any) -> bool:
        """True while ``m`` is swallowed by the silence (starting or going on)."""
        p = self.plan
        if p.silence_at_s is None or self.silence_end is not None:
            return False
        now = time.time()
        if self.silence_start is None:
            if self.sim_ms < p.silence_at_s * 1000:
                return False
            self.silence_start = (now, self.sim_ms)
            self.faults.append(Fault("silence", now, self.sim_ms, detail=f"{p.silence_s:g} s"))
            return True
        if (
            now - self.silence_start[0] >= p.silence_s
            and m.get_type() == "CAMERA_IMAGE_CAPTURED"
            and self._address_settled(now)
        ):
            self.silence_end = (now, int(m.time_boot_ms))
            return False
        return True

    def _address_settled(self, now: float) -> bool:
        """True when the companion's newest socket is known and its next reconnect is not
        due: it reopens its socket every 5 s while it hears nothing and speaks from the new
        one within 1 s (its heartbeat period); frames sent between a reopening and the new
        socket's first datagram would go to the closed one."""
        if not self.companion_addrs:
            return False
        age = now - self.companion_addrs[-1][0]
        return 0.5 <= age <= 3.5

    def _active(self, w: Window | None) -> bool:
        return w is not None and self.sim_ms / 1000.0 in w

    def _fault(self, kind: str, image: int | None = None, detail: str = "") -> None:
        self.faults.append(Fault(kind, time.time(), self.sim_ms, image, detail))

    def _pack(self, m: Any, mav: mavlink2.MAVLink | None = None, src: tuple[int, int] | None = None,
              seq: int | None = None) -> bytes:  # fmt: skip
        """``m`` packed as (src) with sequence ``seq`` (default: its own), signed by ``mav``."""
        mav = self._packer if mav is None else mav
        mav.srcSystem, mav.srcComponent = src or (m.get_srcSystem(), m.get_srcComponent())
        mav.seq = m.get_seq() if seq is None else seq
        if mav.signing.secret_key is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, _signing_now())
        return bytes(m.pack(mav))

    def _forward(self, m: Any) -> list[bytes]:
        kind = m.get_type()
        if kind == "CAMERA_IMAGE_CAPTURED":
            return [self._pack(m), *self._on_capture(m)]
        if kind == "DATA_TRANSMISSION_HANDSHAKE":
            return self._on_handshake(m)
        if kind == "ENCAPSULATED_DATA":
            return self._on_chunk(m)
        if kind in NAN_TYPES:
            return [self._pack(self._maybe_nan(m))]
        return [self._pack(m)]

    # -- frames -----------------------------------------------------------------------------
    def _on_capture(self, m: Any) -> list[bytes]:
        p = self.plan
        fr = _FrameState(index=int(m.image_index))
        for name, w, cycle in (("corrupt", p.corrupt, ("corrupt_header", "corrupt_scan", None)),
                               ("truncate", p.truncate, ("drop_chunk", "drop_tail", "cut_packet",
                                                          None)),
                               ("blank", p.blank, ("blank",))):  # fmt: skip
            if self._active(w):
                fr.fault = cycle[self._in_window[name] % len(cycle)]
                self._in_window[name] += 1
        self._frame = fr
        extra: list[bytes] = []
        if self._active(p.foreign):
            extra += self._foreign("foreign")
        if self._active(p.unsigned):
            extra += self._unsigned("unsigned")
        if self._probe_due():
            self._probed = True
            # one packet per rate-limited log key (the sender's system id; "unsigned")
            extra += self._foreign("probe_foreign", probe=True)
            extra += self._unsigned("probe_unsigned", probe=True)
            self._nan_probe_due = set(NAN_TYPES)
        return extra

    def _probe_due(self) -> bool:
        end = self.silence_end
        return (
            not self._probed
            and end is not None
            and self.sim_ms >= end[1] + self.plan.probe_after_s * 1000
        )

    def _on_handshake(self, m: Any) -> list[bytes]:
        fr = self._frame
        fr.packets = int(m.packets)
        if fr.fault != "blank":
            return [self._pack(m)]
        if self._blank is None:
            self._blank = blank_jpeg(int(m.width), int(m.height), int(m.jpg_quality))
        jpeg = self._blank
        chunks = _chunks(jpeg)
        hs = mavlink2.MAVLink_data_transmission_handshake_message(
            m.type, len(jpeg), m.width, m.height, len(chunks), PAYLOAD, m.jpg_quality
        )
        src = (m.get_srcSystem(), m.get_srcComponent())
        out = [self._pack(hs, src=src, seq=m.get_seq())]
        for k, c in enumerate(chunks):
            msg = mavlink2.MAVLink_encapsulated_data_message(k, c)
            out.append(self._pack(msg, src=src, seq=(m.get_seq() + 1 + k) % 256))
        fr.replaced = True
        self._fault("blank", fr.index, f"{len(jpeg)} bytes in {len(chunks)} chunks")
        return out

    def _on_chunk(self, m: Any) -> list[bytes]:
        fr = self._frame
        k, n = int(m.seqnr), fr.packets
        if fr.replaced:
            return []  # the original of a replaced frame
        if fr.fault == "corrupt_header" and k == 0:
            data = list(m.data)
            data[2:130] = self._rng.integers(0, 256, 128).tolist()  # keep SOI: reach the decoder
            m.data = data
            self._fault("corrupt_header", fr.index, "bytes 2..129 scrambled")
        elif fr.fault == "corrupt_scan" and k in (n // 3, n // 2):
            m.data = self._rng.integers(0, 256, PAYLOAD).tolist()
            self._fault("corrupt_scan", fr.index, f"chunk {k} scrambled")
        elif fr.fault == "drop_chunk" and k == n // 2:
            self._fault("drop_chunk", fr.index, f"chunk {k} of {n} dropped")
            return []
        elif fr.fault == "drop_tail" and k >= n - n // 3:
            if k == n - n // 3:
                self._fault("drop_tail", fr.index, f"chunks {k}..{n - 1} dropped")
            return []
        elif fr.fault == "cut_packet" and k == n // 2:
            packet = self._pack(m)
            self._fault("cut_packet", fr.index, f"chunk {k} cut to {len(packet) // 2} bytes")
            return [packet[: len(packet) // 2], b""]
        return [self._pack(m)]

    # -- telemetry ----------------------------------------------------------------------------
    def _maybe_nan(self, m: Any) -> Any:
        kind = m.get_type()
        self._nan_seen[kind] += 1
        probe = kind in self._nan_probe_due and m.get_srcSystem() == 1
        if not probe and not (self._active(self.plan.nan) and self._nan_seen[kind] % 2 == 0):
            return m
        self._nan_probe_due.discard(kind)
        bad = math.inf if self._nan_seen[kind] % 4 == 0 and not probe else math.nan
        names = [f for f in m.get_fieldnames() if isinstance(getattr(m, f), float)]
        for f in names:
            setattr(m, f, bad)
        self._fault("probe_nan" if probe else "nan", None, f"{kind} from {m.get_srcSystem()}")
        return m

    # -- injections ---------------------------------------------------------------------------
    def _injected(self, kind: str, msgs: Iterable[tuple[Any, tuple[int, int]]],
                  mav: mavlink2.MAVLink | None = None) -> list[bytes]:  # fmt: skip
        out = []
        for msg, src in msgs:
            out.append(self._pack(msg, mav, src, seq=0))
            self._fault(kind, None, f"{msg.get_type()} from {src[0]}")
        return out

    def _foreign(self, kind: str, probe: bool = False) -> list[bytes]:
        t = self.sim_ms
        cmd = (FOREIGN_CMD_SYSID, 190)
        tlm = (FOREIGN_TLM_SYSID, 1)
        msgs = [
            (mavlink2.MAVLink_command_long_message(
                1, 191, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 0, 0, 0, 0, 0, 0), cmd),
            (mavlink2.MAVLink_command_long_message(
                1, 191, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0), cmd),
            (mavlink2.MAVLink_set_mode_message(1, 0, 0), cmd),
            (mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                mavlink2.MAV_STATE_ACTIVE, 3), tlm),
            (mavlink2.MAVLink_attitude_message(t, 1.2, -0.8, 2.0, 0, 0, 0), tlm),
            (mavlink2.MAVLink_local_position_ned_message(t, 900.0, 400.0, 50.0, 0, 0, 0), tlm),
        ]  # fmt: skip
        return self._injected(kind, [msgs[0], msgs[3]] if probe else msgs)

    def _unsigned(self, kind: str, probe: bool = False) -> list[bytes]:
        t = self.sim_ms
        ap = (1, 1)
        msgs = [
            (mavlink2.MAVLink_attitude_message(t, 1.0, 0.5, -1.0, 0, 0, 0), ap),
            (mavlink2.MAVLink_command_long_message(
                1, 191, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 0, 0, 0, 0, 0, 0), ap),
        ]  # fmt: skip
        out = self._injected(kind, msgs[:1] if probe else msgs, self._plain)
        if probe:
            return out
        hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0,
            mavlink2.MAV_STATE_ACTIVE, 3,
        )  # fmt: skip
        # the forger's timestamps run a day ahead of the genuine signer's
        self._forger.signing.timestamp = max(
            self._forger.signing.timestamp, _signing_now() + _DAY_10US
        )
        self._forger.signing.link_id = self._packer.signing.link_id
        out += self._injected(kind, [(hb, ap)], self._forger)
        return out
