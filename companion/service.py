"""The companion process's main loop: link, frame source, per-frame hook, systemd glue.

:meth:`Service.run`:

1. opens the MAVLink link (:class:`companion.link.Link`) and the frame source
   (:func:`companion.frames.open_frame_source`); a source that cannot be opened is a
   logged failure, exit code 1 (systemd's ``Restart=on-failure`` retries);
2. waits for the autopilot's heartbeat, telling systemd ``STATUS=waiting ...`` and
   ``EXTEND_TIMEOUT_USEC`` while it waits, then sends ``READY=1`` once the link is up;
3. loops: read a frame (bounded wait), :meth:`Service.process_frame` it, report health in
   the link's HEARTBEAT (MAV_STATE_ACTIVE, or MAV_STATE_CRITICAL when unhealthy), ping
   ``WATCHDOG=1`` at half ``$WATCHDOG_USEC`` *only while healthy*, refresh ``STATUS=``,
   log a stats line every ``stats_period_s``;
4. on SIGTERM or SIGINT (or :meth:`Service.request_stop`, or the end of a file source):
   ``STOPPING=1``, closes the source, the link and the frame log, returns 0. A second
   signal during shutdown kills the process at once (default action).

Latency: each frame record's ``timings_ms`` holds the stages of the latency, in ms since
the frame was received (``Frame.rx_ns``): ``rx_decoded``, ``rx_dequeued`` (handed to the
main loop), ``rx_hook`` (hook start), ``rx_sent`` (the hook's SET_POSITION_TARGET_LOCAL_NED
written to the link) and ``rx_hook_end``; ``latency_ms`` is ``rx_sent``, or ``rx_hook_end``
for a frame without a setpoint. The frame-log record is written after that, outside the
latency.

"Healthy" means the per-frame hook has not failed ``max_consecutive_failures`` frames in
a row. A hook that raises is logged (rate-limited), the frame's log record carries the
error and the loop goes on; when the hook keeps failing the watchdog pings stop, so
systemd restarts the process. The loop itself stalling stops them too. Link loss does
not: the link reconnects by itself and guidance decides what to fly meanwhile.

The per-frame hook (:data:`FrameHook`) is where the refueling and collision chains plug
in. It is called on the main thread with the service (for ``service.link``,
``service.cfg``) and the frame, and returns the fields it wants in the frame's log record
(:data:`companion.logs.FRAME_LOG_KEYS`). The default, :func:`log_frame`, logs the
frame's stamp and size at debug level: nothing more.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import FrameType
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.collector import CollectorPacer
from companion.config import CompanionConfig, parse_frame_url
from companion.frames import (
    Frame,
    FrameSource,
    FrameSourceError,
    OpenCVFrameSource,
    open_frame_source,
)
from companion.link import Link
from companion.logs import FrameLogError, FrameLogWriter, log_event
from companion.sdnotify import Notifier, watchdog_period_s
from companion.telemetry import RateLimitedLog

__all__ = [
    "EXIT_CONFIG",
    "EXIT_FAILURE",
    "EXIT_OK",
    "FrameHook",
    "Service",
    "ServiceError",
    "ServiceStats",
    "log_frame",
]

log = logging.getLogger("companion.service")

EXIT_OK = 0  # stopped on request (signal) or at the end of a file source
EXIT_FAILURE = 1  # a run-time failure (no camera): worth a restart
EXIT_CONFIG = 2  # a bad configuration or command line: a restart would not help

#: ``hook(service, frame) -> fields for the frame log record (or None)``.
FrameHook = Callable[["Service", Frame], Mapping[str, Any] | None]

_SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"  # the message whose send ends the latency
_SENT_WAIT_S = 0.1  # how long a queued setpoint is waited for, s
_EXTEND_S = 5.0  # start-up timeout extension sent while waiting for the autopilot, s


class ServiceError(ValueError):
    """A bad service argument (the message names the value)."""


def log_frame(service: Service, frame: Frame) -> Mapping[str, Any] | None:
    """The default hook: log the frame's index, autopilot stamp and size (debug)."""
    h, w = frame.image.shape[:2]
    log_event(
        log,
        logging.DEBUG,
        "frame",
        "frame received",
        index=frame.index,
        stamp_ns=frame.stamp_ns,
        width=w,
        height=h,
    )
    return None


@dataclass
class ServiceStats:
    """Counters of the main loop."""

    frames: int = 0  # frames processed
    hook_failures: int = 0  # frames whose hook raised
    consecutive_failures: int = 0  # ... in a row, now
    frame_log_errors: int = 0  # records the frame log refused or could not write
    watchdog_pings: int = 0  # WATCHDOG=1 sent


class Service:
    """The companion process (see the module docstring).

    Parameters
    ----------
    cfg : CompanionConfig
        The validated configuration.
    hook : FrameHook
        Called for each frame (default :func:`log_frame`).
    notifier : Notifier, optional
        systemd notifications (default: from ``$NOTIFY_SOCKET``).
    frame_log : FrameLogWriter, optional
        Where per-frame records go (none by default). Closed by :meth:`run`.
    watchdog_s : float, optional
        ``WATCHDOG=1`` period, s (default: half ``$WATCHDOG_USEC``; None: no pings).
    max_consecutive_failures : int
        Hook failures in a row after which the loop counts as unhealthy.
    stats_period_s, status_period_s : float
        How often a stats log line and a ``STATUS=`` update are made, s.
    """

    def __init__(
        self,
        cfg: CompanionConfig,
        hook: FrameHook = log_frame,
        *,
        notifier: Notifier | None = None,
        frame_log: FrameLogWriter | None = None,
        watchdog_s: float | None = None,
        max_consecutive_failures: int = 10,
        stats_period_s: float = 10.0,
        status_period_s: float = 1.0,
        collector: CollectorPacer | None = None,
    ) -> None:
        if isinstance(max_consecutive_failures, bool) or max_consecutive_failures < 1:
            raise ServiceError(f"max_consecutive_failures = {max_consecutive_failures!r}: >= 1")
        for name, v in (("stats_period_s", stats_period_s), ("status_period_s", status_period_s)):
            if not v > 0:
                raise ServiceError(f"{name} = {v!r}: must be > 0")
        self.cfg = cfg
        self.hook = hook
        self.notifier = Notifier() if notifier is None else notifier
        self.frame_log = frame_log
        self.watchdog_s = watchdog_period_s() if watchdog_s is None else watchdog_s
        if self.watchdog_s is not None and not self.watchdog_s > 0:
            raise ServiceError(f"watchdog_s = {self.watchdog_s!r}: must be > 0")
        self.max_consecutive_failures = max_consecutive_failures
        self.stats_period_s = stats_period_s
        self.status_period_s = status_period_s
        self.stats = ServiceStats()
        # the garbage collector's older generations between frames (companion.collector)
        self.collector = CollectorPacer() if collector is None else collector
        self.link: Link | None = None
        self.source: FrameSource | None = None
        self._stop = threading.Event()
        self._stop_reason = ""
        self._old_handlers: dict[int, Any] = {}
        self._rlog = RateLimitedLog(log)

    # -- control --------------------------------------------------------------------------
    def request_stop(self, reason: str = "requested") -> None:
        """Ask the loop to stop (safe from a signal handler or another thread)."""
        if not self._stop.is_set():
            self._stop_reason = reason
            self._stop.set()

    @property
    def healthy(self) -> bool:
        """False once the hook has failed ``max_consecutive_failures`` frames in a row."""
        return self.stats.consecutive_failures < self.max_consecutive_failures

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.request_stop(signal.Signals(signum).name)
        signal.signal(signum, signal.SIG_DFL)  # a second one ends the process at once

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signals are delivered to the main thread only; use request_stop
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._old_handlers[sig] = signal.signal(sig, self._on_signal)

    def _restore_signals(self) -> None:
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        self._old_handlers.clear()

    # -- the process ----------------------------------------------------------------------
    def run(self) -> int:
        """Run until stopped; return the process exit code (:data:`EXIT_OK`, ...).

        A :class:`companion.signing.SigningKeyError` (bad key file) propagates: it is a
        configuration error for the caller to report.
        """
        self._install_signals()
        try:
            self.link = Link(self.cfg.link).start()
            try:
                self.source = open_frame_source(
                    self.cfg.frames.url, self.link, self.cfg.frames.queue
                )
            except FrameSourceError as exc:
                log_event(
                    log, logging.ERROR, "source_failed", f"{exc}; exiting", url=self.cfg.frames.url
                )
                self.request_stop("frame source failed")
                return EXIT_FAILURE
            log_event(
                log,
                logging.INFO,
                "started",
                "link and frame source open; waiting for the autopilot",
                link=self.cfg.link.url,
                frames=self.cfg.frames.url,
                watchdog_s=self.watchdog_s if self.watchdog_s is not None else "off",
            )
            if self._wait_link():
                self.collector.start()
                self._loop()
        finally:
            self._shutdown()
        return EXIT_OK

    def _wait_link(self) -> bool:
        """Wait for the autopilot heartbeat, then READY=1; False if stopped first."""
        link = self.link
        assert link is not None
        waiting = f"waiting for autopilot heartbeat on {self.cfg.link.url}"
        next_note = 0.0
        while not self._stop.is_set():
            if link.wait_connected(0.1):
                status = f"running: autopilot {link.sysid} on {self.cfg.link.url}"
                self.notifier.ready(status)
                log_event(
                    log,
                    logging.INFO,
                    "ready",
                    "autopilot link up; ready",
                    sysid=link.sysid,
                    url=self.cfg.link.url,
                )
                return True
            now = time.monotonic()
            if now >= next_note:
                next_note = now + 1.0
                self.notifier.notify(STATUS=waiting, EXTEND_TIMEOUT_USEC=int(_EXTEND_S * 1e6))
        return False

    def _loop(self) -> None:
        link, source = self.link, self.source
        assert link is not None and source is not None
        timeout = 0.1 if self.watchdog_s is None else min(0.1, self.watchdog_s / 2)
        next_ping = next_status = 0.0
        next_stats = time.monotonic() + self.stats_period_s
        window_t, window_frames = time.monotonic(), 0
        was_healthy = True
        replay = parse_frame_url(self.cfg.frames.url).scheme == "file"
        while not self._stop.is_set():
            frame = source.read(timeout)
            if frame is not None:
                self.process_frame(frame)
            elif replay and isinstance(source, OpenCVFrameSource) and source.eof:
                log_event(log, logging.INFO, "source_ended", "frame source ended; stopping")
                self.request_stop("frame source ended")
                break
            self.collector.step(frame=frame is not None)  # after the frame's setpoint and log
            healthy = self.healthy
            if healthy != was_healthy:
                self._health_changed(healthy)
                was_healthy = healthy
            link.set_health(mavlink2.MAV_STATE_ACTIVE if healthy else mavlink2.MAV_STATE_CRITICAL)
            now = time.monotonic()
            if healthy and self.watchdog_s is not None and now >= next_ping:
                next_ping = now + self.watchdog_s
                if self.notifier.watchdog():
                    self.stats.watchdog_pings += 1
            if now >= next_status:
                next_status = now + self.status_period_s
                fps = (self.stats.frames - window_frames) / max(now - window_t, 1e-9)
                window_t, window_frames = now, self.stats.frames
                self.notifier.status(self._status_text(link, healthy, fps))
            if now >= next_stats:
                next_stats = now + self.stats_period_s
                self._log_stats(link, source)

    def _status_text(self, link: Link, healthy: bool, fps: float) -> str:
        state = "link up" if link.connected else "LINK DOWN (reconnecting)"
        health = "healthy" if healthy else "UNHEALTHY (frame processing failing)"
        return f"running: {state}, {self.stats.frames} frames ({fps:.1f} fps), {health}"

    def _health_changed(self, healthy: bool) -> None:
        if healthy:
            log_event(log, logging.WARNING, "healthy", "frame processing recovered; healthy")
        else:
            log_event(
                log,
                logging.ERROR,
                "unhealthy",
                "frame processing failed on every recent frame; reporting MAV_STATE_CRITICAL "
                "and withholding the systemd watchdog (systemd will restart the companion)",
                consecutive_failures=self.stats.consecutive_failures,
            )

    def _log_stats(self, link: Link, source: FrameSource) -> None:
        ls = link.stats
        log_event(
            log,
            logging.INFO,
            "stats",
            "main loop stats",
            frames=self.stats.frames,
            hook_failures=self.stats.hook_failures,
            frames_dropped=sum(source.dropped.values()),
            link_up=link.connected,
            rx=ls.rx_messages,
            tx=ls.tx_messages,
            reconnects=ls.reconnects,
            bad_data=ls.bad_data,
            refused_unsigned=ls.refused_unsigned,
            dropped_foreign=ls.dropped_foreign,
            nonfinite=ls.nonfinite,
            tx_dropped=ls.tx_dropped,
            heartbeat_losses=ls.heartbeat_losses,
            watchdog_pings=self.stats.watchdog_pings,
        )

    def process_frame(self, frame: Frame) -> None:
        """Run the hook on ``frame``, time it, count it and write its frame-log record."""
        h, w = frame.image.shape[:2]
        if self.stats.frames == 0:
            log_event(
                log,
                logging.INFO,
                "first_frame",
                "first frame received",
                index=frame.index,
                stamp_ns=frame.stamp_ns,
                width=w,
                height=h,
            )
        record: dict[str, Any] = {
            "index": frame.index,
            "stamp_ns": frame.stamp_ns,
            "rx_ns": frame.rx_ns,
            "width": w,
            "height": h,
        }
        link = self.link
        submitted = link.tx_submitted(_SETPOINT) if link is not None else 0
        t0 = time.monotonic_ns()
        try:
            out = self.hook(self, frame)
        # The supervision boundary: one bad frame (or one bug on odd input) must not end
        # the process; persistent failure is caught by the health check instead.
        except Exception as exc:
            self.stats.hook_failures += 1
            self.stats.consecutive_failures += 1
            record["error"] = f"{type(exc).__name__}: {exc}"
            self._rlog.warning(
                "hook",
                "frame %d: processing failed (%s: %s); frame skipped (%d in a row)",
                frame.index,
                type(exc).__name__,
                exc,
                self.stats.consecutive_failures,
            )
        else:
            self.stats.consecutive_failures = 0
            if out:
                record.update(out)
        t1 = time.monotonic_ns()
        sent = self._setpoint_sent_ns(link, submitted)
        timings = dict(record.get("timings_ms") or {})
        timings["hook"] = (t1 - t0) / 1e6
        if frame.decode_ns is not None:
            timings["decode"] = frame.decode_ns / 1e6
        for key, ns in (
            ("rx_dequeued", frame.dequeued_ns),
            ("rx_decoded", frame.decoded_ns),
            ("rx_hook", t0),
            ("rx_sent", sent),
            ("rx_hook_end", t1),
        ):
            if ns is not None:
                timings[key] = (ns - frame.rx_ns) / 1e6
        record["timings_ms"] = timings
        # frame received -> setpoint written to the link (or, with no setpoint for this
        # frame, -> the hook's end)
        record["latency_ms"] = ((t1 if sent is None else sent) - frame.rx_ns) / 1e6
        self.stats.frames += 1
        if self.frame_log is not None:
            try:
                self.frame_log.write(record)
            except (FrameLogError, OSError) as exc:
                self.stats.frame_log_errors += 1
                self._rlog.warning("framelog", "frame %d: not logged (%s)", frame.index, exc)

    @staticmethod
    def _setpoint_sent_ns(link: Link | None, submitted: int) -> int | None:
        """When the hook's (last) setpoint was written to the link, ns; None if the hook
        sent none. A setpoint the link had to queue is waited for (it is written by the
        link's writer thread); one that was dropped or is still not written after
        ``_SENT_WAIT_S`` counts as sent now (an upper bound)."""
        if link is None:
            return None
        n = link.tx_submitted(_SETPOINT)
        if n <= submitted:
            return None
        sent = link.wait_sent(_SETPOINT, n, _SENT_WAIT_S)
        return time.monotonic_ns() if sent is None else sent

    def _shutdown(self) -> None:
        reason = self._stop_reason or "exiting"
        self.notifier.stopping(f"stopping: {reason}")
        log_event(
            log,
            logging.INFO,
            "stopping",
            "stopping; closing the frame source and the link",
            reason=reason,
            frames=self.stats.frames,
        )
        if self.link is not None and self.source is not None:
            self._log_stats(self.link, self.source)  # the totals, past the last period
        if self.source is not None:
            self.source.close()
        if self.link is not None:
            self.link.close()
        if self.frame_log is not None:
            self.frame_log.close()
        self.collector.stop()
        self.notifier.close()
        self._restore_signals()
