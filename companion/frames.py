"""Camera frame sources chosen by URL, all behind one interface (``FrameSource.read``).

URLs (:func:`companion.config.parse_frame_url`):

``mavlink:``
    The SITL's MAVLink image transmission on the companion's link
    (:mod:`companion.image_rx`); each frame is stamped with its CAMERA_IMAGE_CAPTURED
    ``time_boot_ms`` (autopilot time) and carries its ``image_index``.
``v4l2:/dev/videoN``
    A camera through OpenCV's V4L2 backend.
``file:PATH``
    A video file through OpenCV (every frame in order, for replay).
``rtsp://...``, ``http(s)://...``
    A stream through OpenCV (FFmpeg backend).

Every frame is a :class:`Frame`: BGR uint8 image, autopilot-time stamp, index. Live
sources (V4L2, streams) are read by a grabber thread that keeps only the newest
``queue`` frames, so a slow consumer sees fresh frames, not a backlog; OpenCV sources are
stamped by ``time_ns`` (the link's :meth:`~companion.link.Link.now_ns`) when given, a
file without it by its own position (``CAP_PROP_POS_MSEC``). Frames that cannot be
decoded are dropped with a log line, never raised; :attr:`FrameSource.dropped` counts
drops by reason (``decode``, ``format``, ``stale`` = evicted unread by a newer frame).
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.config import ConfigError, parse_frame_url
from companion.image_rx import ImageAssembler, ReceivedImage
from companion.link import Link
from companion.telemetry import RateLimitedLog, TelemetrySample

__all__ = [
    "Frame",
    "FrameSource",
    "FrameSourceError",
    "MavlinkFrameSource",
    "OpenCVFrameSource",
    "as_bgr",
    "open_frame_source",
]

log = logging.getLogger("companion.frames")

TimeFn = Callable[[], int | None]


class FrameSourceError(ValueError):
    """A frame source that cannot be opened (the message names the URL)."""


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR image.
    stamp_ns : int or None, ns
        Capture time in autopilot time (None if no time base is known yet).
    index : int
        Frame index (the sender's ``image_index`` for ``mavlink:``, else a 0-based count).
    rx_ns : int, ns
        Local monotonic time when the frame was received (for ``mavlink:``: when its last
        chunk was read from the socket).
    dequeued_ns, decoded_ns : int or None, ns
        Local monotonic times when the frame left the source's queue and when its image
        was decoded (None where the source has no such stage); the service puts them in
        the frame record's ``timings_ms`` (:meth:`companion.service.Service.process_frame`).
    decode_ns : int or None, ns
        How long the JPEG decode itself took (``mavlink:``), in the record as ``decode``:
        a measure of the machine's speed at that moment, beside the latency.
    """

    image: NDArray[np.uint8]
    stamp_ns: int | None
    index: int
    rx_ns: int
    dequeued_ns: int | None = None
    decoded_ns: int | None = None
    decode_ns: int | None = None


def as_bgr(image: NDArray[Any]) -> NDArray[np.uint8] | None:
    """``image`` as BGR uint8 of shape (H, W, 3) (grey and BGRA converted), else None."""
    if image is None or image.dtype != np.uint8 or image.size == 0:
        return None
    if image.ndim == 2:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    if image.ndim == 3 and image.shape[2] == 4:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGRA2BGR), dtype=np.uint8)
    return None


class FrameSource(ABC):
    """A source of :class:`Frame` objects."""

    def __init__(self) -> None:
        self.dropped: Counter[str] = Counter()
        self._rlog = RateLimitedLog(log)

    def _drop(self, reason: str, fmt: str, *args: object) -> None:
        self.dropped[reason] += 1
        self._rlog.warning(reason, fmt, *args)

    @abstractmethod
    def read(self, timeout_s: float) -> Frame | None:
        """The next frame, waiting up to ``timeout_s``; None if none came (or at the end)."""

    @abstractmethod
    def close(self) -> None:
        """Release the source."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _NewestQueue:
    """A bounded queue where a put on a full queue evicts the oldest item (counted in
    ``counter["stale"]``: frames the consumer was too slow to take)."""

    def __init__(self, size: int, counter: Counter[str]) -> None:
        self.q: queue.Queue[Any] = queue.Queue(maxsize=size)
        self.counter = counter

    def put(self, item: Any) -> None:
        while True:
            try:
                self.q.put_nowait(item)
                return
            except queue.Full:
                try:
                    self.q.get_nowait()
                    self.counter["stale"] += 1
                except queue.Empty:
                    pass

    def get(self, timeout_s: float) -> Any:
        try:
            return self.q.get(timeout=max(timeout_s, 0.0))
        except queue.Empty:
            return None


class MavlinkFrameSource(FrameSource):
    """Frames from MAVLink image transmission on ``link`` (from the autopilot's system).

    The link's reader thread reassembles JPEGs (:class:`companion.image_rx.ImageAssembler`)
    and decodes each one as soon as its last chunk is in (``cv2.imdecode`` releases the
    GIL, so the main thread runs meanwhile), so that :meth:`read` hands over a ready
    frame. Decode listeners (:meth:`add_decode_listener`) run on a worker thread meanwhile.
    A frame that fails to decode, or whose size differs from its handshake, is dropped with
    a log line.
    """

    TYPES = ("CAMERA_IMAGE_CAPTURED", "DATA_TRANSMISSION_HANDSHAKE", "ENCAPSULATED_DATA")

    def __init__(self, link: Link, queue_size: int = 2) -> None:
        super().__init__()
        self.link = link
        self.assembler = ImageAssembler()
        self._q = _NewestQueue(queue_size, self.dropped)
        self._closed = False
        self._decode_listeners: list[Callable[[int | None], None]] = []
        self._worker: ThreadPoolExecutor | None = None  # runs the listeners during a decode
        link.add_listener(self.TYPES, self._on_message)

    def add_decode_listener(self, fn: Callable[[int | None], None]) -> None:
        """Call ``fn(stamp_ns)`` for each complete image as its JPEG decodes: work that
        needs the frame's autopilot time stamp (None if unknown) but not its pixels then
        overlaps the decode.

        The listeners run on a worker thread, in order, and the decode on the link's reader
        thread (``cv2.imdecode`` releases the GIL as soon as it starts, so the worker runs
        at once; the other way round the decode would wait for the GIL). The frame is
        queued when decoded, without waiting for them: a consumer that needs their result
        synchronizes with them itself (:meth:`companion.refuel.RefuelLoop.prepare` holds
        the loop's lock). A listener that raises is logged (rate-limited)."""
        if self._worker is None:
            self._worker = ThreadPoolExecutor(1, thread_name_prefix="frame-plan")
        self._decode_listeners.append(fn)

    def _on_message(self, sample: TelemetrySample) -> None:
        if self._closed or sample.sysid != self.link.sysid:
            return
        img = self.assembler.feed(sample.msg, sample.rx_ns)
        if img is None:
            return
        if img.time_boot_ms is not None:
            stamp: int | None = img.time_boot_ms * 1_000_000
        else:
            stamp = self.link.timebase.now_ns(img.rx_ns)  # no announcement: estimated
        index = img.image_index if img.image_index is not None else self.assembler.completed - 1
        if self._worker is not None:
            try:
                self._worker.submit(self._run_listeners, stamp)
            except RuntimeError:  # shut down (closing): no listeners now
                pass
        t_decode = time.monotonic_ns()
        raw = _imdecode(img.jpeg)
        decode_ns = time.monotonic_ns() - t_decode
        frame = self._frame(img, raw, stamp, index, decode_ns)
        if frame is not None:
            self._q.put(frame)
            # Let go of the GIL now: the consumer just woken takes it at once, instead of
            # when this thread next blocks on the socket (0.16 -> 0.08 ms median in the
            # bench's replay, 2026-12-20).
            time.sleep(0)

    def _run_listeners(self, stamp: int | None) -> None:
        for fn in self._decode_listeners:
            try:
                fn(stamp)
            except Exception as exc:  # a listener must not cost the frame
                self._rlog.warning("listener", "frames: decode listener %r failed: %r", fn, exc)

    def read(self, timeout_s: float) -> Frame | None:
        """The next decoded frame (see :class:`FrameSource`)."""
        frame: Frame | None = self._q.get(timeout_s)
        if frame is None:
            return None
        return dataclasses.replace(frame, dequeued_ns=time.monotonic_ns())

    def _frame(
        self,
        img: ReceivedImage,
        raw: np.ndarray | None,
        stamp: int | None,
        index: int,
        decode_ns: int,
    ) -> Frame | None:
        if raw is None or raw.shape[:2] != (img.height, img.width):
            got = None if raw is None else raw.shape[:2]
            self._drop(
                "decode",
                "frames: image %s (%d bytes) does not decode to %dx%d (got %s); frame dropped",
                img.image_index,
                len(img.jpeg),
                img.width,
                img.height,
                got,
            )
            return None
        image = raw.astype(np.uint8, copy=False)
        return Frame(
            image, stamp, index, img.rx_ns, decoded_ns=time.monotonic_ns(), decode_ns=decode_ns
        )

    def close(self) -> None:
        """Stop taking messages (the link stays open: it is not ours)."""
        self._closed = True
        if self._worker is not None:
            self._worker.shutdown(wait=False)


def _imdecode(jpeg: bytes) -> np.ndarray | None:
    """BGR image of a JPEG, None if it does not decode."""
    raw: np.ndarray | None = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    return raw


class OpenCVFrameSource(FrameSource):
    """Frames through ``cv2.VideoCapture`` (V4L2 device, video file or stream URL).

    Parameters
    ----------
    target : str
        Device path, file path or stream URL.
    api : int
        OpenCV backend (``cv2.CAP_V4L2``, ``cv2.CAP_FFMPEG``, ``cv2.CAP_ANY``).
    live : bool
        Read in a grabber thread keeping the newest ``queue_size`` frames (cameras and
        streams) instead of in :meth:`read` (files: every frame, in order).
    time_ns : callable, optional
        "Now" in autopilot time, ns (the link's ``now_ns``) to stamp frames with.
    """

    def __init__(
        self,
        target: str,
        api: int = cv2.CAP_ANY,
        live: bool = False,
        time_ns: TimeFn | None = None,
        queue_size: int = 2,
    ) -> None:
        super().__init__()
        self.target = target
        self._api = api
        self._time_ns = time_ns
        self._cap = cv2.VideoCapture(target, api)
        if not self._cap.isOpened():
            self._cap.release()
            raise FrameSourceError(f"cannot open video source {target!r}")
        self._index = 0
        self.eof = False
        self._live = live
        self._stop = threading.Event()
        self._q = _NewestQueue(queue_size, self.dropped)
        self._thread: threading.Thread | None = None
        if live:
            self._thread = threading.Thread(target=self._grab, name="frames-grab", daemon=True)
            self._thread.start()

    def _next(self) -> Frame | None:
        ok, raw = self._cap.read()
        rx = time.monotonic_ns()
        if not ok:
            self.eof = True
            return None
        img = as_bgr(raw)
        if img is None:
            self._drop(
                "format",
                "frames: %s gave an unusable frame %s; dropped",
                self.target,
                getattr(raw, "shape", None),
            )
            return None
        if self._time_ns is not None:
            stamp = self._time_ns()
        elif not self._live:
            stamp = int(round(self._cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6))
        else:
            stamp = None
        frame = Frame(img, stamp, self._index, rx)
        self._index += 1
        return frame

    def _grab(self) -> None:
        while not self._stop.is_set():
            frame = self._next()
            if frame is not None:
                self._q.put(frame)
            elif self.eof:
                log.warning("frames: %s ended or failed; reopening in 1 s", self.target)
                self._stop.wait(1.0)
                self._cap.open(self.target, self._api)
                self.eof = False

    def read(self, timeout_s: float) -> Frame | None:
        """The next frame (see :class:`FrameSource`)."""
        if self._live:
            frame: Frame | None = self._q.get(timeout_s)
            return frame
        while not self.eof:
            frame = self._next()
            if frame is not None:
                return frame
        return None

    def close(self) -> None:
        """Stop the grabber and release the capture."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._cap.release()


def open_frame_source(url: str, link: Link | None = None, queue_size: int = 2) -> FrameSource:
    """Open the frame source named by ``url`` (see the module docstring).

    ``link`` is required for ``mavlink:`` and, when given, stamps OpenCV frames with the
    autopilot time base.
    """
    try:
        u = parse_frame_url(url)
    except ConfigError as exc:
        raise FrameSourceError(str(exc)) from None
    if u.scheme == "mavlink":
        if link is None:
            raise FrameSourceError(f"frame source {url!r} needs the MAVLink link")
        return MavlinkFrameSource(link, queue_size)
    time_ns = link.now_ns if link is not None else None
    if u.scheme == "v4l2":
        return OpenCVFrameSource(u.target, cv2.CAP_V4L2, True, time_ns, queue_size)
    if u.scheme == "file":
        return OpenCVFrameSource(u.target, cv2.CAP_ANY, False, time_ns, queue_size)
    return OpenCVFrameSource(u.target, cv2.CAP_FFMPEG, True, time_ns, queue_size)
