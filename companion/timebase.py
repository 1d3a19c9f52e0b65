"""Autopilot time base: "now" on the autopilot's boot clock, from TIMESYNC and message times.

Every output of the companion is stamped in autopilot time (``DESIGN.md``, MAVLink
contract), so that lockstep and faster-than-real-time SITL runs stay consistent. The
autopilot clock is modelled as an affine function of the companion's monotonic clock,

    t_ap = a + b * t_local        (ns)

fitted by least squares over the most recent anchor points ``(t_local, t_ap)``:

* TIMESYNC (preferred): we send ``tc1 = 0, ts1 = t_local_send``; the autopilot answers
  ``tc1 = t_ap, ts1`` echoed; the anchor is ``(ts1 + rtt / 2, tc1)``; replies whose round
  trip exceeds ``max_rtt_ns`` are refused;
* SYSTEM_TIME ``time_boot_ms`` (fallback while no TIMESYNC anchor is fresh): anchor
  ``(t_receive, time_boot_ms)``, biased late by the one-way delay.

``b`` is the clock rate ratio (1 in real time, e.g. 10 in a 10x faster-than-real-time run);
it is fitted only once the anchors span ``min_rate_span_ns``, otherwise ``b = 1``. Every
message's own time field (``time_boot_ms``) is also observed: "now" is never earlier than
the newest autopilot time seen on the wire, never more than ``max_lead_ns`` later (a
lockstep simulator that pauses waiting for the companion pauses the estimate too), and
never goes backwards.

The class is pure: the caller passes the local monotonic time of each observation.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["TimeBase", "TimeBaseError", "TimeEstimate"]


class TimeBaseError(ValueError):
    """A bad time-base parameter (the message names the value)."""


@dataclass(frozen=True)
class TimeEstimate:
    """Current clock model ``t_ap = offset_ns + rate * t_local`` and where it came from.

    Attributes
    ----------
    offset_ns : float, ns
        ``a`` of the model.
    rate : float
        ``b``, autopilot seconds per local second.
    source : {'timesync', 'system_time', 'none'}
        Kind of the anchors in use.
    n_anchors : int
        Anchors in the fit.
    """

    offset_ns: float
    rate: float
    source: str
    n_anchors: int


class TimeBase:
    """Estimate of the autopilot's boot clock (thread-safe; pure, no I/O).

    Parameters
    ----------
    window : int
        Anchors kept per source.
    max_rtt_ns : int, ns
        TIMESYNC replies with a longer round trip are refused.
    min_rate_span_ns : int, ns
        Local-time span the anchors must cover before the rate ``b`` is fitted.
    max_lead_ns : int, ns
        Largest extrapolation beyond the newest autopilot time seen on the wire.
    timesync_stale_ns : int, ns
        A TIMESYNC anchor older than this no longer wins over SYSTEM_TIME.
    reboot_jump_ns : int, ns
        An autopilot time this far behind the newest one seen means the autopilot
        rebooted: everything is forgotten (counted in :attr:`reboots`).
    """

    def __init__(
        self,
        window: int = 16,
        max_rtt_ns: int = 500_000_000,
        min_rate_span_ns: int = 1_000_000_000,
        max_lead_ns: int = 1_000_000_000,
        timesync_stale_ns: int = 10_000_000_000,
        reboot_jump_ns: int = 5_000_000_000,
    ) -> None:
        for name, v in (
            ("window", window),
            ("max_rtt_ns", max_rtt_ns),
            ("min_rate_span_ns", min_rate_span_ns),
            ("max_lead_ns", max_lead_ns),
            ("timesync_stale_ns", timesync_stale_ns),
            ("reboot_jump_ns", reboot_jump_ns),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < (2 if name == "window" else 1):
                raise TimeBaseError(f"{name} must be a positive integer (window >= 2); got {v!r}")
        self.max_rtt_ns = max_rtt_ns
        self.min_rate_span_ns = min_rate_span_ns
        self.max_lead_ns = max_lead_ns
        self.timesync_stale_ns = timesync_stale_ns
        self.reboot_jump_ns = reboot_jump_ns
        self.reboots = 0
        self._lock = threading.Lock()
        self._anchors: dict[str, deque[tuple[int, int]]] = {
            "timesync": deque(maxlen=window),
            "system_time": deque(maxlen=window),
        }
        self._newest_ap_ns: int | None = None
        self._newest_local_ns: int | None = None
        self._last_out_ns: int | None = None
        self.refused_timesync = 0
        # The fit of each source, until its anchors change: "now" is asked for every
        # message received (an image is 150 of them) and the fit is numpy work.
        self._fits: dict[str, TimeEstimate] = {}

    # -- observations ---------------------------------------------------------------------
    def observe_timesync(self, tc1_ns: int, ts1_ns: int, local_rx_ns: int) -> bool:
        """Use a TIMESYNC reply; returns False (and counts it) if refused.

        Parameters
        ----------
        tc1_ns : int, ns
            Autopilot time when it answered.
        ts1_ns : int, ns
            Our local monotonic time when we sent the request (echoed).
        local_rx_ns : int, ns
            Our local monotonic time at reception.
        """
        rtt = local_rx_ns - ts1_ns
        if tc1_ns <= 0 or not 0 <= rtt <= self.max_rtt_ns:
            with self._lock:
                self.refused_timesync += 1
            return False
        with self._lock:
            self._note_ap_time(tc1_ns, local_rx_ns)
            self._anchors["timesync"].append((ts1_ns + rtt // 2, tc1_ns))
            self._fits.pop("timesync", None)
        return True

    def observe_system_time(self, time_boot_ms: int, local_rx_ns: int) -> None:
        """Use SYSTEM_TIME's ``time_boot_ms`` (ms) received at ``local_rx_ns`` (ns)."""
        ap = int(time_boot_ms) * 1_000_000
        with self._lock:
            self._note_ap_time(ap, local_rx_ns)
            self._anchors["system_time"].append((local_rx_ns, ap))
            self._fits.pop("system_time", None)

    def observe_message_time(self, time_boot_ms: int, local_rx_ns: int) -> None:
        """A message's own ``time_boot_ms`` (ms): a lower bound for "now"."""
        with self._lock:
            self._note_ap_time(int(time_boot_ms) * 1_000_000, local_rx_ns)

    def _note_ap_time(self, ap_ns: int, local_ns: int) -> None:
        if self._newest_ap_ns is not None and ap_ns < self._newest_ap_ns - self.reboot_jump_ns:
            self._reset()  # the autopilot clock restarted: it rebooted
            self.reboots += 1
        if self._newest_ap_ns is None or ap_ns >= self._newest_ap_ns:
            self._newest_ap_ns = ap_ns
            self._newest_local_ns = local_ns

    # -- estimate -------------------------------------------------------------------------
    def _source(self, local_ns: int) -> str:
        ts = self._anchors["timesync"]
        if ts and local_ns - ts[-1][0] <= self.timesync_stale_ns:
            return "timesync"
        if self._anchors["system_time"]:
            return "system_time"
        return "timesync" if ts else "none"

    def estimate(self, local_ns: int) -> TimeEstimate:
        """The clock model in use at local time ``local_ns`` (ns)."""
        with self._lock:
            return self._estimate(local_ns)

    def _estimate(self, local_ns: int) -> TimeEstimate:
        source = self._source(local_ns)
        if source == "none":
            return TimeEstimate(float("nan"), 1.0, "none", 0)
        fit = self._fits.get(source)
        if fit is None:
            fit = self._fits[source] = self._fit(source)
        return fit

    def _fit(self, source: str) -> TimeEstimate:
        pts = np.array(self._anchors[source], dtype=np.float64)
        t_loc, t_ap = pts[:, 0], pts[:, 1]
        rate = 1.0
        if len(pts) >= 3 and t_loc[-1] - t_loc[0] >= self.min_rate_span_ns:
            dl = t_loc - t_loc.mean()
            rate = float(np.dot(dl, t_ap - t_ap.mean()) / np.dot(dl, dl))
            if not np.isfinite(rate) or rate <= 0.0:
                rate = 1.0
        if source == "timesync":  # half the round trip is symmetric: trust the best anchor
            offset = float(np.median(t_ap - rate * t_loc))
        else:  # one-way delay only makes anchors late: the earliest-looking one is best
            offset = float(np.max(t_ap - rate * t_loc))
        return TimeEstimate(offset, rate, source, len(pts))

    def now_ns(self, local_ns: int) -> int | None:
        """Autopilot boot time (ns) at local monotonic time ``local_ns``; None if unknown."""
        with self._lock:
            est = self._estimate(local_ns)
            if est.source == "none":
                if self._newest_ap_ns is None or self._newest_local_ns is None:
                    return None
                t = float(self._newest_ap_ns + (local_ns - self._newest_local_ns))
            else:
                t = est.offset_ns + est.rate * local_ns
            if self._newest_ap_ns is not None:
                t = min(max(t, self._newest_ap_ns), self._newest_ap_ns + self.max_lead_ns)
            out = int(round(t))
            if self._last_out_ns is not None and out < self._last_out_ns:
                out = self._last_out_ns
            self._last_out_ns = out
            return out

    def newest_autopilot_ns(self) -> int | None:
        """The newest autopilot time seen in any message (ns), or None."""
        with self._lock:
            return self._newest_ap_ns

    def reset(self) -> None:
        """Forget everything (after the autopilot rebooted: its clock restarted)."""
        with self._lock:
            self._reset()

    def _reset(self) -> None:
        for q in self._anchors.values():
            q.clear()
        self._fits.clear()
        self._newest_ap_ns = self._newest_local_ns = self._last_out_ns = None
