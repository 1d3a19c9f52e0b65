"""Python's cyclic garbage collector, run between frames rather than inside them.

CPython collects its older generations when allocation counts say so, wherever the program
happens to be: in a demo run the companion's generation-1 collections took up to 4.6 ms
(20 per run) and its one generation-2 collection 41 ms, each landing inside some frame's
receive-to-setpoint latency. :class:`CollectorPacer` leaves generation 0 to CPython (about
0.1 ms each) and runs the older generations itself, from the service's main loop after a
frame's setpoint and log are out: generation 1 every ``young_every`` frames (or after
``idle_s`` without one), a full collection every ``full_every_s``. The objects alive at
start (modules, configuration, the feature model) are frozen out of every collection
(``gc.freeze``), so a full collection only walks what the run has made since.
"""

from __future__ import annotations

import gc
import threading
import time

__all__ = ["CollectorPacer"]

_NEVER = 1_000_000  # a generation threshold no run reaches
# The collector is the process's: with several pacers (services in one test process) the
# first to start saves CPython's thresholds and the last to stop restores them.
_lock = threading.Lock()
_active = 0
_saved: tuple[int, int, int] | None = None


class CollectorPacer:
    """Older-generation collections at times the caller chooses (see the module doc).

    Parameters
    ----------
    young_every : int
        Frames between generation-1 collections (CPython's own rule is one per ten
        generation-0 collections, about every 40 frames here).
    idle_s : float, s
        Without frames, a generation-1 collection at most this often.
    full_every_s : float, s
        Full (generation-2) collections at most this often.
    """

    def __init__(self, young_every: int = 10, idle_s: float = 1.0, full_every_s: float = 60.0):
        if not (isinstance(young_every, int) and young_every >= 1):
            raise ValueError(f"young_every must be an int >= 1; got {young_every!r}")
        for name, v in (("idle_s", idle_s), ("full_every_s", full_every_s)):
            if not 0.0 < v < float("inf"):
                raise ValueError(f"{name} must be a finite number > 0; got {v!r}")
        self.young_every = young_every
        self.idle_s = idle_s
        self.full_every_s = full_every_s
        self.young = 0  # generation-1 collections run
        self.full = 0  # full collections run
        self._started = False
        self._frames = 0
        self._last_young = self._last_full = 0.0

    @property
    def active(self) -> bool:
        return self._started

    def start(self, now: float | None = None) -> None:
        """Collect once, freeze what is alive, and take the older generations over."""
        global _active, _saved
        if self._started:
            return
        with _lock:
            if _active == 0:
                gc.collect()
                gc.freeze()
                _saved = gc.get_threshold()
                gc.set_threshold(_saved[0], _NEVER, _NEVER)
            _active += 1
        self._started = True
        t = time.monotonic() if now is None else now
        self._last_young = self._last_full = t
        self._frames = 0

    def step(self, now: float | None = None, frame: bool = False) -> int | None:
        """Call from the main loop, ``frame`` True after a frame was processed; returns the
        generation collected, or None."""
        if not self._started:
            return None
        t = time.monotonic() if now is None else now
        self._frames += int(frame)
        if t - self._last_full >= self.full_every_s:
            gc.collect(2)
            self.full += 1
            self._last_full = self._last_young = t
            self._frames = 0
            return 2
        if self._frames >= self.young_every or (
            not frame and t - self._last_young >= self.idle_s
        ):
            gc.collect(1)
            self.young += 1
            self._last_young = t
            self._frames = 0
            return 1
        return None

    def stop(self) -> None:
        """Give the collector back to CPython (thresholds restored, objects unfrozen)."""
        global _active, _saved
        if not self._started:
            return
        self._started = False
        with _lock:
            _active -= 1
            if _active == 0 and _saved is not None:
                gc.set_threshold(*_saved)
                gc.unfreeze()
                _saved = None
