"""Frame sources: MAVLink image reassembly (pure and over real UDP), video files, bad URLs.

For ``mavlink:`` the test plays the autopilot with a real pymavlink connection: it sends
CAMERA_IMAGE_CAPTURED + DATA_TRANSMISSION_HANDSHAKE + ENCAPSULATED_DATA (253-byte
chunks) carrying a real JPEG, built with pymavlink's message classes.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion import frames as frames_module
from companion.config import LinkSection
from companion.frames import FrameSourceError, MavlinkFrameSource, as_bgr, open_frame_source
from companion.image_rx import ImageAssembler
from companion.link import Link

pytestmark = pytest.mark.timeout(30)

CHUNK = 253


def make_image(seed: int = 0, h: int = 120, w: int = 160) -> NDArray[np.uint8]:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, size=(h // 8, w // 8, 3), dtype=np.uint8)
    return np.asarray(cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST), np.uint8)


def jpeg_of(img: NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return bytes(buf.tobytes())


def frame_messages(jpeg: bytes, index: int, t_ms: int, w: int = 160, h: int = 120) -> list[Any]:
    n = -(-len(jpeg) // CHUNK)
    padded = jpeg + bytes(n * CHUNK - len(jpeg))
    msgs: list[Any] = [
        mavlink2.MAVLink_camera_image_captured_message(
            t_ms, 0, 0, 0, 0, 0, 0, [1.0, 0.0, 0.0, 0.0], index, 1, b""
        ),
        mavlink2.MAVLink_data_transmission_handshake_message(
            mavlink2.MAVLINK_DATA_STREAM_IMG_JPEG, len(jpeg), w, h, n, CHUNK, 90
        ),
    ]
    msgs += [
        mavlink2.MAVLink_encapsulated_data_message(k, padded[k * CHUNK : (k + 1) * CHUNK])
        for k in range(n)
    ]
    return msgs


# -- pure reassembly ---------------------------------------------------------------------------
def test_assembler_round_trip_is_bit_exact() -> None:
    jpeg = jpeg_of(make_image())
    asm = ImageAssembler()
    out = [asm.feed(m, 10) for m in frame_messages(jpeg, 4, 1234)]
    assert all(o is None for o in out[:-1])
    img = out[-1]
    assert img is not None and img.jpeg == jpeg
    assert (img.image_index, img.time_boot_ms, img.width, img.height) == (4, 1234, 160, 120)


def test_assembler_drops_missing_bad_and_orphan_chunks() -> None:
    jpeg = jpeg_of(make_image(1))
    asm = ImageAssembler(timeout_ns=1_000)
    msgs = frame_messages(jpeg, 0, 0)
    for m in msgs[:5] + msgs[6:]:  # chunk 3 lost
        assert asm.feed(m, 0) is None
    for m in msgs[:2]:  # the next frame starts: the first is dropped
        asm.feed(m, 0)
    assert asm.dropped["incomplete"] == 1
    asm.feed(mavlink2.MAVLink_encapsulated_data_message(60000, bytes(CHUNK)), 0)
    assert asm.dropped["bad_seqnr"] == 1
    asm.feed(msgs[2], 0)  # a chunk of a frame already dropped
    assert asm.dropped["orphan_chunk"] == 1
    bad = mavlink2.MAVLink_data_transmission_handshake_message(0, 1000, 160, 120, 2, CHUNK, 90)
    asm.feed(bad, 0)  # 1000 bytes do not fit 2 packets of 253
    assert asm.dropped["bad_handshake"] == 1
    asm.feed(msgs[1], 0)
    asm.feed(msgs[2], 5_000)  # older than timeout_ns
    assert asm.dropped["timeout"] == 1
    assert asm.completed == 0


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.integers(0, 40), max_size=120))
def test_assembler_never_raises_and_never_invents_an_image(order: list[int]) -> None:
    jpegs = [jpeg_of(make_image(seed=s, h=40, w=48)) for s in (5, 6)]
    msgs = [frame_messages(j, i, 7 * i, w=48, h=40) for i, j in enumerate(jpegs)]
    flat = msgs[0] + msgs[1]
    asm = ImageAssembler()
    for k in order:  # any interleaving, loss and duplication of the two frames' packets
        img = asm.feed(flat[k % len(flat)], 0)
        if img is not None:
            assert img.image_index is not None
            assert img.jpeg == jpegs[img.image_index]  # bit-exact, and the right frame
    for m in msgs[1]:  # an intact frame after any mess is always received
        img = asm.feed(m, 0)
    assert img is not None and img.jpeg == jpegs[1]


def test_as_bgr_converts_grey_and_refuses_float() -> None:
    grey = np.full((4, 5), 7, np.uint8)
    out = as_bgr(grey)
    assert out is not None and out.shape == (4, 5, 3) and int(out.sum()) == 7 * 60
    assert as_bgr(np.zeros((4, 5, 3), np.float32)) is None


# -- over a real UDP link ----------------------------------------------------------------------
class Camera:
    """The autopilot side: heartbeat and image transmission on a pymavlink connection."""

    def __init__(self, sysid: int = 1) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=sysid)
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=sysid, srcComponent=1)
        self.conn.mav.robust_parsing = True
        self.conn.first_byte = False
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    def _run(self) -> None:
        while not self._stop.is_set():
            with self.lock:
                while self.conn.recv_msg() is not None:
                    pass
                self.conn.mav.send(
                    mavlink2.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)  # fixed wing, ArduPilot
                )
            self._stop.wait(0.1)

    def send_packets(self, msgs: list[Any], corrupt: int | None = None) -> None:
        """Send ``msgs``; the packet at ``corrupt`` gets one payload byte flipped."""
        with self.lock:
            for i, m in enumerate(msgs):
                buf = bytearray(m.pack(self.conn.mav))
                self.conn.mav.seq = (self.conn.mav.seq + 1) % 256
                if i == corrupt:
                    buf[12] ^= 0x55
                self.conn.write(bytes(buf))
                if i % 20 == 19:
                    time.sleep(0.001)  # keep the loopback receive buffer from overflowing

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


@pytest.fixture
def camera_link() -> Any:
    cam = Camera()
    link = Link(LinkSection(url=f"udpout:127.0.0.1:{cam.port}", rates={})).start()
    assert link.wait_connected(3.0)
    src = open_frame_source("mavlink:", link)
    yield cam, link, src
    src.close()
    link.close()
    cam.close()


def test_mavlink_frames_round_trip_bit_exact(camera_link: Any) -> None:
    cam, link, src = camera_link
    for k in range(3):
        img = make_image(seed=10 + k)
        jpeg = jpeg_of(img)
        cam.send_packets(frame_messages(jpeg, index=k, t_ms=1000 + 100 * k))
        frame = src.read(3.0)
        assert frame is not None
        expected = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert expected is not None
        assert frame.image.dtype == np.uint8 and frame.image.shape == (120, 160, 3)
        assert np.array_equal(frame.image, expected)  # the JPEG arrived bit-exact
        assert frame.index == k
        assert frame.stamp_ns == (1000 + 100 * k) * 1_000_000  # CAMERA_IMAGE_CAPTURED time
        # stages: last chunk read -> decoded (on the reader thread) -> taken by read()
        assert frame.decoded_ns is not None and frame.dequeued_ns is not None
        assert frame.rx_ns <= frame.decoded_ns <= frame.dequeued_ns <= time.monotonic_ns()
        # the decode's own duration, within the receive -> decoded interval
        assert frame.decode_ns is not None and 0 < frame.decode_ns <= frame.decoded_ns - frame.rx_ns


def test_mavlink_corrupt_and_truncated_frames_are_dropped(camera_link: Any) -> None:
    cam, link, src = camera_link
    assert isinstance(src, MavlinkFrameSource)
    good = jpeg_of(make_image(seed=3))
    msgs = frame_messages(good, index=0, t_ms=10)
    cam.send_packets(msgs, corrupt=7)  # CRC fails: a chunk is missing
    cam.send_packets(frame_messages(good, index=1, t_ms=20)[:-1])  # truncated: last chunk lost
    garbage = b"\xff\xd8" + bytes(range(256)) * 4  # JPEG start marker, then nonsense
    cam.send_packets(frame_messages(garbage, index=2, t_ms=30))
    cam.send_packets(frame_messages(good, index=3, t_ms=40))
    frame = src.read(3.0)
    assert frame is not None and frame.index == 3 and frame.stamp_ns == 40_000_000
    assert src.read(0.2) is None
    assert src.assembler.dropped["incomplete"] == 2  # the corrupt and the truncated frame
    assert link.stats.bad_data >= 1  # the corrupted packet
    assert src.dropped["decode"] == 1  # the garbage JPEG


def test_decode_listeners_run_while_the_frame_decodes(
    camera_link: Any, caplog: pytest.LogCaptureFixture
) -> None:
    cam, link, src = camera_link
    assert isinstance(src, MavlinkFrameSource)
    calls: list[tuple[int | None, str]] = []
    done = threading.Semaphore(0)

    def listener(stamp_ns: int | None) -> None:
        # on a worker thread, while the reader thread decodes
        calls.append((stamp_ns, threading.current_thread().name))
        done.release()

    def broken(stamp_ns: int | None) -> None:
        raise RuntimeError("listener bug")

    src.add_decode_listener(broken)
    src.add_decode_listener(listener)
    decoder_threads: set[str] = set()
    real = frames_module._imdecode

    def spy(jpeg: bytes) -> np.ndarray | None:
        decoder_threads.add(threading.current_thread().name)
        return real(jpeg)

    frames_module._imdecode = spy
    try:
        for k in range(2):
            jpeg = jpeg_of(make_image(seed=20 + k))
            cam.send_packets(frame_messages(jpeg, index=k, t_ms=500 + 100 * k))
            frame = src.read(3.0)
            assert frame is not None and frame.index == k  # the broken listener cost nothing
            expected = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
            assert np.array_equal(frame.image, expected)
    finally:
        frames_module._imdecode = real
    assert done.acquire(timeout=3.0) and done.acquire(timeout=3.0)
    assert [c[0] for c in calls] == [500_000_000, 600_000_000]  # each frame's stamp, in order
    reader = {c[1] for c in calls}  # the listeners' thread
    assert decoder_threads and not decoder_threads & reader  # not on the decoding thread
    assert "decode listener" in caplog.text and "listener bug" in caplog.text


# -- OpenCV sources ----------------------------------------------------------------------------
def test_file_source_reads_a_video_written_with_videowriter(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    w, h, fps, n = 64, 48, 10.0, 6
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened()
    written = [make_image(seed=k, h=h, w=w) for k in range(n)]
    for img in written:
        writer.write(img)
    writer.release()
    with open_frame_source(f"file:{path}") as src:
        frames = []
        while (f := src.read(1.0)) is not None:
            frames.append(f)
    assert [f.index for f in frames] == list(range(n))
    assert all(f.decoded_ns is None and f.dequeued_ns is None for f in frames)  # no such stages
    for f, img in zip(frames, written, strict=True):
        assert f.image.shape == (h, w, 3) and f.image.dtype == np.uint8
        err = np.abs(f.image.astype(np.int16) - img.astype(np.int16)).mean()
        assert err < 12.0  # MJPEG is lossy: grey levels of 0..255
    stamps = np.array([f.stamp_ns for f in frames], dtype=np.float64)
    assert np.allclose(np.diff(stamps), 1e9 / fps, atol=1e6)  # file time, 100 ms per frame


def test_bad_frame_urls_name_the_url(tmp_path: Path) -> None:
    with pytest.raises(FrameSourceError, match="ftp://x"):
        open_frame_source("ftp://x")
    with pytest.raises(FrameSourceError, match="needs the MAVLink link"):
        open_frame_source("mavlink:")
    missing = tmp_path / "nope.avi"
    with pytest.raises(FrameSourceError, match="nope.avi"):
        open_frame_source(f"file:{missing}")
    with pytest.raises(FrameSourceError, match="/dev/video99"):
        open_frame_source("v4l2:/dev/video99")


def test_slow_consumer_gets_the_newest_frames(camera_link: Any) -> None:
    cam, link, src = camera_link
    jpeg = jpeg_of(make_image(seed=4))
    for k in range(4):
        cam.send_packets(frame_messages(jpeg, index=k, t_ms=100 * k))
    assert wait_for_completed(src, 4)
    got = [f.index for f in iter(lambda: src.read(0.3), None)]
    assert got == [2, 3]  # queue of 2: the two oldest were evicted unread
    assert src.dropped["stale"] == 2


def wait_for_completed(src: Any, n: int, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while src.assembler.completed < n and time.monotonic() < deadline:
        time.sleep(0.01)
    return bool(src.assembler.completed >= n)
