"""The companion's MAVLink link to its autopilot (and the tanker datalink on the same wire).

What it does (``DESIGN.md``, MAVLink contract):

* opens a pymavlink connection chosen by URL (:func:`companion.config.parse_link_url`:
  ``udpin:``, ``udpout:``, ``tcp:``, ``serial:/dev/ttyX:BAUD``), MAVLink 2 only;
* speaks as the autopilot's system id (configured, or learned from the first autopilot
  HEARTBEAT; until then the provisional id 1), component 191 (MAV_COMP_ID_ONBOARD_COMPUTER),
  HEARTBEAT at 1 Hz with type MAV_TYPE_ONBOARD_CONTROLLER, autopilot MAV_AUTOPILOT_INVALID
  and the system status the caller reports with :meth:`Link.set_health` (MAV_STATE_CRITICAL
  if the caller stops reporting for ``health_timeout_s``);
* requests the configured telemetry rates with MAV_CMD_SET_MESSAGE_INTERVAL, one command
  at a time, each retried every ``rate_retry_s`` until COMMAND_ACK, at most
  ``rate_retries`` times; again every time the autopilot's heartbeat comes back (after a
  reconnect or a heartbeat loss);
* keeps the autopilot time base (:class:`companion.timebase.TimeBase`) from TIMESYNC
  (nanoseconds), SYSTEM_TIME and the messages' own ``time_boot_ms``; answers the
  autopilot's TIMESYNC requests;
* a watchdog: no packet from the autopilot for ``watchdog_s`` -> close and reopen the
  connection (counted, logged, repeated every ``watchdog_s`` while silent); heartbeat
  losses (no HEARTBEAT for ``heartbeat_timeout_s``) counted and logged;
* one reader thread (which also runs the timers): it reads one datagram (or, on a
  stream, one message) at a time, stamps it with the local clock when it is read, and
  hands its messages to the cache and the listeners before reading the next, so that a
  message is never held back behind the rest of a burst;
* :meth:`Link.send` writes on the caller's thread at once (a setpoint is not queued behind
  anything); only when the connection is busy for longer than ``_SEND_WAIT_S`` (a
  reconnect), not open yet, or earlier messages are still waiting does it go to the
  bounded queue of the writer thread (so the order of sends is kept). Every write is
  stamped (:meth:`Link.tx_ns`, :meth:`Link.wait_sent`). One lock makes sure the pymavlink
  object (not thread-safe) is used by one thread at a time; the reader holds it for one
  datagram at a time only;
* listens only to the autopilot's system and the ``allow_sysids`` (the tanker, a GCS):
  everything else is dropped with a rate-limited log line;
* optional MAVLink 2 signing (:mod:`companion.signing`): unsigned packets refused;
* a latest-state cache per (sysid, message type) with the local receive time and the
  autopilot time; non-finite fields flagged (:attr:`TelemetrySample.bad_fields`).

Nothing on the wire raises out of the reader thread: bad packets are counted in
:class:`LinkStats` and logged (logger ``companion.link``).
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.config import LinkSection, LinkUrl, parse_link_url
from companion.rates import RateRequester, set_message_interval
from companion.signing import enable_signing, key_file_is_private, load_signing_key
from companion.telemetry import LinkStats, RateLimitedLog, TelemetrySample, nonfinite_fields
from companion.timebase import TimeBase

__all__ = ["COMPANION_COMPONENT", "Link", "LinkError", "open_connection"]

log = logging.getLogger("companion.link")

#: Our component id: MAV_COMP_ID_ONBOARD_COMPUTER.
COMPANION_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
#: System id used in our heartbeat until the autopilot's is known.
PROVISIONAL_SYSID = 1
_POLL_S = 0.02  # reader wake-up period (timers resolution), s
_DRAIN_MAX = 2000  # messages parsed per wake-up at most (then the timers run)
# What pymavlink's decoder can raise on hostile input that slips past robust parsing.
_PARSE_ERRORS = (mavlink2.MAVError, struct.error, ValueError, IndexError, TypeError, KeyError)
_REOPEN_NS = 1_000_000_000  # a connection that failed to open is retried this often, ns
_UDP_RCVBUF = 1 << 20  # bytes: a 640x480 JPEG frame arrives as one burst of ~300 packets
_SEND_WAIT_S = 0.002  # a send waits this long for the connection, then goes to the writer


def _reset_parser(mav: Any) -> None:
    """Forget the partial packet pymavlink's parser is holding."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2


def _stream_closed(conn: Any, url: LinkUrl) -> bool:
    """True if a readable TCP socket is at end of file (the peer closed it)."""
    if url.scheme != "tcp":
        return False
    try:
        return conn.port.recv(1, socket.MSG_PEEK) == b""
    except BlockingIOError:
        return False


class LinkError(ValueError):
    """A bad link argument (the message names the value)."""


def open_connection(url: LinkUrl, source_system: int) -> Any:
    """Open a pymavlink connection for ``url`` speaking MAVLink 2 as (source_system, 191).

    Raises ``OSError`` (or pyserial's ``SerialException``, an ``OSError``) if it cannot.
    """
    if url.scheme == "serial":
        conn = mavutil.mavlink_connection(
            url.host,
            baud=url.baud,
            source_system=source_system,
            source_component=COMPANION_COMPONENT,
            autoreconnect=False,
        )
    else:
        conn = mavutil.mavlink_connection(
            url.device,
            source_system=source_system,
            source_component=COMPANION_COMPONENT,
            retries=0,
            autoreconnect=False,
        )
    if url.scheme in ("udpin", "udpout"):
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RCVBUF)
    # MAVLink 2 from the first byte, whatever mavutil's process-wide default is.
    conn.mav = mavlink2.MAVLink(conn, srcSystem=source_system, srcComponent=COMPANION_COMPONENT)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False
    return conn


Listener = Callable[[TelemetrySample], None]


class Link:
    """The MAVLink link (see the module docstring).

    Parameters
    ----------
    cfg : LinkSection
        The ``[link]`` config section.
    clock_ns : callable
        Local monotonic clock, ns.
    """

    def __init__(self, cfg: LinkSection, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        cfg.check("link")
        self.cfg = cfg
        self.url: LinkUrl = parse_link_url(cfg.url)
        self._clock = clock_ns
        self._key = load_signing_key(cfg.signing_key_file) if cfg.signing_key_file else None
        if self._key is not None and not key_file_is_private(cfg.signing_key_file):
            log.warning(
                "link: signing key file %s is readable by others; chmod 600 it",
                cfg.signing_key_file,
            )
        self.timebase = TimeBase()
        self._allow = frozenset(cfg.allow_sysids)
        self._sysid: int | None = cfg.sysid or None
        self._io_lock = threading.Lock()
        self._state_lock = threading.Condition()
        self._conn: Any = None
        self._txq: queue.Queue[Any] = queue.Queue(maxsize=cfg.queue_size)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stats = LinkStats()
        self._stats_lock = threading.Lock()
        self._cache: dict[tuple[int, str], TelemetrySample] = {}
        self._tx_ns: dict[str, int] = {}  # by message type: when the last one was written
        self._tx_done: dict[str, int] = {}  # ... how many were written or dropped
        self._tx_submitted: dict[str, int] = {}  # ... how many send() was given
        self._tx_last_ok: dict[str, bool] = {}  # ... whether the last one was written
        self._tx_queued = 0  # messages given to the writer thread and not yet written
        self._tx_cond = threading.Condition()
        self._listeners: dict[str, list[Listener]] = {}
        self._rlog = RateLimitedLog(log)
        self._health = mavlink2.MAV_STATE_BOOT
        self._health_ns: int | None = None
        # timers and link state, owned by the reader thread
        self._up = False
        self._last_rx_ns = self._last_hb_ns = self._last_open_ns = 0
        self._next_hb_ns = self._next_ts_ns = 0
        self.rates = RateRequester(cfg.rates, int(cfg.rate_retry_s * 1e9), cfg.rate_retries)

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> Link:
        """Open the connection and start the reader and writer threads."""
        if self._threads:
            raise LinkError("link already started")
        self._open()
        for name, target in (("reader", self._reader), ("writer", self._writer)):
            t = threading.Thread(target=target, name=f"link-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stop the threads and close the connection."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        with self._io_lock:
            self._close_conn()

    def __enter__(self) -> Link:
        return self if self._threads else self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- public state ---------------------------------------------------------------------
    @property
    def sysid(self) -> int | None:
        """The autopilot's system id (configured or learned), None until known."""
        return self._sysid

    @property
    def connected(self) -> bool:
        """True while the autopilot's heartbeat is fresh."""
        return self._up

    @property
    def stats(self) -> LinkStats:
        """A snapshot of the counters."""
        with self._stats_lock:
            return dataclasses.replace(
                self._stats,
                rate_requests_sent=self.rates.sent,
                rate_requests_acked=self.rates.acked,
                rate_requests_failed=self.rates.failed,
            )

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The local (host, port) of a socket link (e.g. an ephemeral ``udpin`` port)."""
        with self._io_lock:
            port = getattr(self._conn, "port", None)
            if port is None or not hasattr(port, "getsockname"):
                return None
            host, p = port.getsockname()[:2]
            return str(host), int(p)

    def now_ns(self) -> int | None:
        """The autopilot's boot time at this instant, ns (None before any was seen)."""
        return self.timebase.now_ns(self._clock())

    def tx_ns(self, msg_type: str) -> int | None:
        """Local monotonic time (ns) the last ``msg_type`` message was written to the
        connection, None if none was."""
        return self._tx_ns.get(msg_type)

    def tx_submitted(self, msg_type: str) -> int:
        """How many ``msg_type`` messages :meth:`send` has been given."""
        return self._tx_submitted.get(msg_type, 0)

    def wait_sent(self, msg_type: str, n: int, timeout_s: float) -> int | None:
        """Wait up to ``timeout_s`` until the ``n``-th ``msg_type`` message given to
        :meth:`send` has been written (or dropped); the local monotonic time (ns) of the
        last write of that type, or None if it timed out or the message was dropped."""
        deadline = time.monotonic() + timeout_s
        with self._tx_cond:
            while self._tx_done.get(msg_type, 0) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._tx_cond.wait(left)
            written = self._tx_ns.get(msg_type)
            return written if self._tx_last_ok.get(msg_type, False) else None

    def set_health(self, system_status: int) -> None:
        """Report our health (a MAV_STATE value) for the next heartbeats."""
        if isinstance(system_status, bool) or not 0 <= int(system_status) <= 8:
            raise LinkError(f"system_status must be a MAV_STATE 0..8; got {system_status!r}")
        self._health = int(system_status)
        self._health_ns = self._clock()

    def latest(self, msg_type: str, sysid: int | None = None) -> TelemetrySample | None:
        """The newest sample of ``msg_type`` from ``sysid`` (default: the autopilot)."""
        sid = self._sysid if sysid is None else sysid
        if sid is None:
            return None
        with self._state_lock:
            return self._cache.get((sid, msg_type))

    def wait_for(
        self, msg_type: str, timeout_s: float, sysid: int | None = None, after_ns: int = -1
    ) -> TelemetrySample | None:
        """Wait up to ``timeout_s`` for a sample of ``msg_type`` received after ``after_ns``."""
        deadline = time.monotonic() + timeout_s
        with self._state_lock:
            while True:
                s = self.latest(msg_type, sysid)
                if s is not None and s.rx_ns > after_ns:
                    return s
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._state_lock.wait(min(left, 0.05))

    def wait_connected(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the autopilot's heartbeat."""
        deadline = time.monotonic() + timeout_s
        while not self._up and time.monotonic() < deadline:
            time.sleep(0.01)
        return self._up

    def add_listener(self, msg_types: Iterable[str], callback: Listener) -> None:
        """Call ``callback(sample)`` on the reader thread for each accepted message of
        ``msg_types`` (it must be quick and must not block)."""
        with self._state_lock:
            for t in msg_types:
                self._listeners.setdefault(t, []).append(callback)

    def send(self, msg: Any) -> bool:
        """Send ``msg``: written now on the caller's thread (see the module docstring), else
        queued for the writer; False (counted) if the queue is full."""
        kind = msg.get_type()
        with self._tx_cond:
            self._tx_submitted[kind] = self._tx_submitted.get(kind, 0) + 1
        direct = self._conn is not None and self._tx_queued == 0
        if direct and self._io_lock.acquire(timeout=_SEND_WAIT_S):
            try:
                if self._conn is not None and self._tx_queued == 0:  # none queued before it
                    self._write(msg, kind)
                    return True
            finally:
                self._io_lock.release()
        with self._tx_cond:
            self._tx_queued += 1
        try:
            self._txq.put_nowait(msg)
            return True
        except queue.Full:
            with self._tx_cond:
                self._tx_queued -= 1
            self._inc("tx_dropped")
            self._sent(kind, None)
            self._rlog.warning(
                "txq", "link: send queue full (%d); %s dropped", self.cfg.queue_size, kind
            )
            return False

    def _write(self, msg: Any, kind: str) -> None:
        """Write ``msg`` to the connection (the caller holds the I/O lock)."""
        if self._conn is None:
            self._inc("tx_dropped")
            self._sent(kind, None)
            return
        try:
            self._conn.mav.send(msg)
        except (OSError, struct.error, TypeError, ValueError) as exc:
            self._inc("tx_errors")
            self._sent(kind, None)
            self._rlog.warning("tx", "link: sending %s failed (%s); dropped", kind, exc)
            return
        self._sent(kind, self._clock())
        self._inc("tx_messages")

    def _sent(self, kind: str, ns: int | None) -> None:
        with self._tx_cond:
            self._tx_done[kind] = self._tx_done.get(kind, 0) + 1
            self._tx_last_ok[kind] = ns is not None
            if ns is not None:
                self._tx_ns[kind] = ns
            self._tx_cond.notify_all()

    # -- connection -----------------------------------------------------------------------
    def _open(self) -> None:
        self._last_open_ns = self._clock()
        with self._io_lock:
            self._close_conn()
            try:
                conn = open_connection(self.url, self._sysid or PROVISIONAL_SYSID)
            except OSError as exc:
                self._inc("open_failures")
                self._rlog.warning("open", "link: cannot open %s (%s); retrying", self.cfg.url, exc)
                return
            if self._key is not None:
                enable_signing(conn, self._key)
            self._conn = conn

    def _close_conn(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError as exc:
                log.info("link: closing %s: %s", self.cfg.url, exc)
            self._conn = None

    # -- writer thread --------------------------------------------------------------------
    def _writer(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._txq.get(timeout=0.1)
            except queue.Empty:
                continue
            with self._io_lock:
                self._write(msg, msg.get_type())
                with self._tx_cond:
                    self._tx_queued -= 1

    # -- reader thread --------------------------------------------------------------------
    def _reader(self) -> None:
        while not self._stop.is_set():
            conn = self._conn
            if conn is None:
                time.sleep(_POLL_S)
                if self._clock() - self._last_open_ns > _REOPEN_NS:
                    self._open()
            else:
                try:
                    if conn.select(_POLL_S):
                        self._receive(conn)
                except OSError as exc:
                    self._reconnect(f"receive failed ({exc})")
            self._tick(self._clock())

    def _receive(self, conn: Any) -> None:
        """Read and handle what is waiting, one datagram (stream: one message) at a time:
        each is parsed under the I/O lock, stamped when read, and handled (cache,
        listeners) before the next is read; at most ``_DRAIN_MAX`` reads, then the timers
        run."""
        if self.url.scheme == "tcp":
            with self._io_lock:
                if self._conn is conn and _stream_closed(conn, self.url):
                    raise ConnectionResetError("connection closed by the peer")
        udp = self.url.scheme in ("udpin", "udpout")
        for _ in range(_DRAIN_MAX):
            with self._io_lock:
                if self._conn is not conn:
                    return
                msgs = self._read_datagram(conn) if udp else self._read_stream(conn)
            if msgs is None:
                return
            for m, rx_ns in msgs:
                self._handle(m, rx_ns)

    def _parse_error(self, exc: Exception) -> None:
        self._inc("bad_data")
        self._rlog.warning("parse", "link: undecodable packet dropped (%r)", exc)

    def _read_stream(self, conn: Any) -> list[tuple[Any, int]] | None:
        """One message from a stream connection (caller holds the I/O lock); None when
        nothing complete is waiting."""
        try:
            m = conn.recv_msg()
        except _PARSE_ERRORS as exc:  # the parser has already skipped the bad packet
            self._parse_error(exc)
            return []
        return None if m is None else [(m, self._clock())]

    def _read_datagram(self, conn: Any) -> list[tuple[Any, int]] | None:
        """The messages of one UDP datagram, stamped when it was read (caller holds the
        I/O lock); None when nothing is waiting. Hostile input is counted.

        A datagram carries whole packets: a partial packet left over from the previous
        datagram can never complete and is discarded, so that a truncated packet cannot
        swallow the valid ones after it.
        """
        mav = conn.mav
        data = conn.recv()
        rx_ns = self._clock()
        if not data and mav.buf_len() == 0:
            return None
        if data and mav.buf_len() > 0:
            self._inc("bad_data")
            self._rlog.warning(
                "partial", "link: truncated packet (%d bytes) dropped", mav.buf_len()
            )
            _reset_parser(mav)
        out: list[tuple[Any, int]] = []
        chunk = data
        while True:
            left = mav.buf_len() + len(chunk)
            try:
                m = mav.parse_char(chunk)
            except _PARSE_ERRORS as exc:  # the parser has skipped the bad packet
                self._parse_error(exc)
                if mav.buf_len() >= left:  # ... or not: drop the rest of the datagram
                    _reset_parser(mav)
                    return out
                chunk = b""
                continue
            if m is None:
                return out if data or out else None
            out.append((m, rx_ns))
            chunk = b""

    def _reconnect(self, why: str) -> None:
        self._inc("reconnects")
        log.warning(
            "link: %s on %s; reconnecting (reconnect #%d)",
            why,
            self.cfg.url,
            self._stats.reconnects,
        )
        self._set_down()
        self._open()

    def _inc(self, counter: str) -> None:
        with self._stats_lock:
            setattr(self._stats, counter, getattr(self._stats, counter) + 1)

    def _set_down(self) -> None:
        self._up = False
        self.rates.cancel()

    # -- incoming -------------------------------------------------------------------------
    def _handle(self, m: Any, now: int) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(m, "reason", ""))
            if "signature" in reason.lower():
                self._inc("refused_unsigned")
                self._rlog.warning(
                    "unsigned", "link: refused an unsigned or badly signed packet (signing is on)"
                )
            elif reason:  # an empty reason is a partial buffer, not an error
                self._inc("bad_data")
                self._rlog.warning("bad", "link: malformed packet dropped: %s", reason)
            return
        if kind.startswith("UNKNOWN_"):  # an id outside the dialect: no CRC check possible
            self._inc("bad_data")
            self._rlog.warning("unknown", "link: message of unknown id dropped (%s)", kind)
            return
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        if src == (self._sysid or PROVISIONAL_SYSID) and comp == COMPANION_COMPONENT:
            return  # our own echo
        if self._sysid is None and kind == "HEARTBEAT" and self._is_autopilot(m, src):
            self._learn_sysid(src)
        if src != self._sysid and src not in self._allow:
            if self._sysid is None:
                self._inc("dropped_before_sysid")
                self._rlog.warning(
                    "nosysid",
                    "link: dropped %s from system %d: no autopilot "
                    "heartbeat seen yet (set link.sysid to fix the id)",
                    kind,
                    src,
                )
                return
            self._inc("dropped_foreign")
            self._rlog.warning(
                f"foreign{src}",
                "link: dropped %s from system %d (listening to %s)",
                kind,
                src,
                self._listening(),
            )
            return
        self._inc("rx_messages")
        from_ap = src == self._sysid
        if from_ap:
            self._from_autopilot(m, kind, now)
        boot_ms = getattr(m, "time_boot_ms", None)
        if from_ap and isinstance(boot_ms, int):
            ap_ns: int | None = boot_ms * 1_000_000
        else:
            ap_ns = self.timebase.now_ns(now)
        bad = nonfinite_fields(m)
        if bad:
            self._inc("nonfinite")
            self._rlog.warning(
                f"nan{kind}",
                "link: %s from system %d has non-finite %s; flagged",
                kind,
                src,
                ", ".join(bad),
            )
        sample = TelemetrySample(m, src, comp, now, ap_ns, bad)
        with self._state_lock:
            self._cache[(src, kind)] = sample
            listeners = list(self._listeners.get(kind, ()))
            self._state_lock.notify_all()
        for cb in listeners:
            try:
                cb(sample)
            except Exception:  # a listener bug must not stop the reader thread
                log.exception("link: listener for %s failed", kind)

    @staticmethod
    def _is_autopilot(m: Any, src: int) -> bool:
        return (
            src != 255
            and m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID
            and m.type not in (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)
        )

    def _learn_sysid(self, src: int) -> None:
        if src in self._allow:
            return  # an allow-listed system (the tanker) is not our autopilot
        self._sysid = src
        with self._io_lock:
            if self._conn is not None:
                self._conn.mav.srcSystem = src
        log.info(
            "link: autopilot is system %d; speaking as (%d, %d)", src, src, COMPANION_COMPONENT
        )

    def _listening(self) -> str:
        ids = set(self._allow) | ({self._sysid} if self._sysid is not None else set())
        return str(sorted(ids))

    def _from_autopilot(self, m: Any, kind: str, now: int) -> None:
        self._last_rx_ns = now
        if kind == "HEARTBEAT":
            self._last_hb_ns = now
            if not self._up:
                self._up = True
                log.info(
                    "link: autopilot %d heartbeat acquired; requesting %d rates",
                    self._sysid,
                    len(self.cfg.rates),
                )
                self.rates.restart()
        elif kind == "TIMESYNC":
            if m.tc1 == 0:  # the autopilot asks our time
                self.send(mavlink2.MAVLink_timesync_message(self._clock(), m.ts1))
            elif self.timebase.observe_timesync(m.tc1, m.ts1, now):
                self._inc("timesync_replies")
        elif kind == "SYSTEM_TIME":
            self.timebase.observe_system_time(m.time_boot_ms, now)
        elif kind == "COMMAND_ACK" and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.rates.on_ack(m.result)
        boot_ms = getattr(m, "time_boot_ms", None)
        if isinstance(boot_ms, int) and kind != "SYSTEM_TIME":
            self.timebase.observe_message_time(boot_ms, now)

    # -- timers ---------------------------------------------------------------------------
    def _tick(self, now: int) -> None:
        if now >= self._next_hb_ns:
            self._next_hb_ns = now + 1_000_000_000
            self.send(self._heartbeat(now))
        if now >= self._next_ts_ns:
            self._next_ts_ns = now + int(self.cfg.timesync_interval_s * 1e9)
            self.send(mavlink2.MAVLink_timesync_message(0, self._clock()))
        if self._up and now - self._last_hb_ns > self.cfg.heartbeat_timeout_s * 1e9:
            self._inc("heartbeat_losses")
            log.warning(
                "link: no heartbeat from autopilot %d for %.1f s (loss #%d)",
                self._sysid,
                (now - self._last_hb_ns) / 1e9,
                self._stats.heartbeat_losses,
            )
            self._set_down()
        quiet = now - max(self._last_rx_ns, self._last_open_ns)
        if quiet > self.cfg.watchdog_s * 1e9:
            self._reconnect(f"no packets for {quiet / 1e9:.1f} s")
        if self._up and (req := self.rates.due(now)) is not None:
            self.send(set_message_interval(req, self._sysid or 0))

    def _heartbeat(self, now: int) -> Any:
        status = self._health
        stale = self._health_ns is not None and (
            now - self._health_ns > self.cfg.health_timeout_s * 1e9
        )
        if stale:
            status = mavlink2.MAV_STATE_CRITICAL
        return mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, status, 3
        )
