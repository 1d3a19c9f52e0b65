"""The fault proxy itself, between two real UDP sockets: it forwards faithfully, and the
faults it makes are what the closed-loop tests claim (valid CRC and signature around a
corrupt JPEG, a blank frame without corners)."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import cv2
import numpy as np
import pytest
from mavlink_proxy import FaultPlan, FaultProxy, Window
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

pytestmark = pytest.mark.timeout(30)

KEY = bytes(range(50, 82))


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


class Wire:
    """A fake SITL and a fake companion on either side of a proxy."""

    def __init__(self, plan: FaultPlan, key: bytes | None) -> None:
        self.sitl, self.comp = _sock(), _sock()
        self.proxy = FaultProxy(self.sitl.getsockname()[1], plan, key=key).start()
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        hello = mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(self.mav)
        self.comp.sendto(hello, ("127.0.0.1", self.proxy.port))
        data, self.back = self.sitl.recvfrom(65535)
        self.hello = (bytes(hello), data)

    def send(self, msgs: list[mavlink2.MAVLink_message]) -> bytes:
        data = b"".join(bytes(m.pack(self.mav)) for m in msgs)
        self.sitl.sendto(data, self.back)
        return data

    def receive(self, n: int) -> list[bytes]:
        return [self.comp.recvfrom(65535)[0] for _ in range(n)]

    def close(self) -> None:
        self.proxy.close()
        self.sitl.close()
        self.comp.close()


@pytest.fixture
def frame() -> tuple[bytes, list[mavlink2.MAVLink_message]]:
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur((rng.random((120, 160, 3)) * 255).astype(np.uint8), (0, 0), 3)
    jpeg = bytes(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
    n = -(-len(jpeg) // 253)
    msgs: list[mavlink2.MAVLink_message] = [
        mavlink2.MAVLink_camera_image_captured_message(
            1000, 0, 0, 0, 0, 0, 0, [1.0, 0.0, 0.0, 0.0], 7, 1, b""
        ),
        mavlink2.MAVLink_data_transmission_handshake_message(
            mavlink2.MAVLINK_DATA_STREAM_IMG_JPEG, len(jpeg), 160, 120, n, 253, 90
        ),
    ]
    for k in range(n):
        part = jpeg[253 * k : 253 * (k + 1)]
        msgs.append(mavlink2.MAVLink_encapsulated_data_message(k, list(part.ljust(253, b"\0"))))
    return jpeg, msgs


@pytest.fixture
def wires() -> Iterator[list[Wire]]:
    made: list[Wire] = []
    yield made
    for w in made:
        w.close()


def _reassemble(packets: list[mavlink2.MAVLink_message]) -> bytes:
    hs = next(m for m in packets if m.get_type() == "DATA_TRANSMISSION_HANDSHAKE")
    chunks = {m.seqnr: bytes(m.data) for m in packets if m.get_type() == "ENCAPSULATED_DATA"}
    assert sorted(chunks) == list(range(hs.packets))
    return b"".join(chunks[k] for k in range(hs.packets))[: hs.size]


def test_forwards_byte_for_byte_without_faults(
    wires: list[Wire], frame: tuple[bytes, list[mavlink2.MAVLink_message]]
) -> None:
    w = Wire(FaultPlan(), key=None)
    wires.append(w)
    assert w.hello[0] == w.hello[1]  # companion -> SITL untouched
    for k in range(0, len(frame[1]), 4):
        sent = w.send(frame[1][k : k + 4])
        assert w.receive(1) == [sent]
    assert w.proxy.faults == [] and w.proxy.errors == []


def test_corrupt_jpeg_keeps_crc_and_signature_valid(
    wires: list[Wire], frame: tuple[bytes, list[mavlink2.MAVLink_message]]
) -> None:
    w = Wire(FaultPlan(corrupt=Window(0.0, 10.0)), key=KEY)
    wires.append(w)
    jpeg, msgs = frame
    w.send(msgs)
    rx = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    got = rx.parse_buffer(w.receive(1)[0]) or []
    assert [m.get_type() for m in got] == [m.get_type() for m in msgs]  # no BAD_DATA
    assert all(m.get_signed() for m in got)
    bad = _reassemble(got)
    assert len(bad) == len(jpeg) and bad[:2] == b"\xff\xd8" and bad != jpeg
    assert cv2.imdecode(np.frombuffer(bad, np.uint8), cv2.IMREAD_COLOR) is None
    assert w.proxy.images("corrupt_header") == [7]


def test_blank_frame_has_no_corners(
    wires: list[Wire], frame: tuple[bytes, list[mavlink2.MAVLink_message]]
) -> None:
    w = Wire(FaultPlan(blank=Window(0.0, 10.0)), key=None)
    wires.append(w)
    w.send(frame[1])
    rx = mavlink2.MAVLink(None)
    got = rx.parse_buffer(w.receive(1)[0]) or []
    img = cv2.imdecode(np.frombuffer(_reassemble(got), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (120, 160)
    assert cv2.goodFeaturesToTrack(img, 50, 0.01, 5) is None
    assert w.proxy.images("blank") == [7]
