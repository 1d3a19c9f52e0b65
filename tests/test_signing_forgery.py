"""MAVLink 2 signing on the companion's connection against forged, replayed and stale
packets (the parser of a real ``udpin`` connection opened by :mod:`companion.link`).

pymavlink 2.4's own check records a packet's timestamp as its stream's newest before it
compares the signature, so one forged packet with a timestamp ahead of the genuine
sender's locks the genuine stream out ("old timestamp") for good;
:func:`companion.signing.check_signature` (installed by ``enable_signing``) checks the
signature first.
"""

from __future__ import annotations

import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.config import parse_link_url
from companion.link import open_connection
from companion.signing import NEW_STREAM_SLACK, check_signature, enable_signing

KEY = bytes(range(32))
WRONG = bytes(range(1, 33))
DAY_10US = 24 * 3600 * 100_000


def _now_10us() -> int:
    return int((time.time() - 1420070400) * 100_000)


def _signer(key: bytes, timestamp: int, sysid: int = 1) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = timestamp
    return mav


def _heartbeat(mav: mavlink2.MAVLink) -> bytes:
    msg = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 4, 3
    )
    return bytes(msg.pack(mav))


@pytest.fixture
def conn() -> Any:
    c = open_connection(parse_link_url("udpin:127.0.0.1:0"), 1)
    enable_signing(c, KEY)
    yield c
    c.close()


def _kinds(conn: Any, packet: bytes) -> list[str]:
    return [m.get_type() for m in conn.mav.parse_buffer(packet) or []]


def test_forged_future_timestamp_does_not_lock_the_genuine_stream_out(conn: Any) -> None:
    genuine = _signer(KEY, _now_10us())
    forger = _signer(WRONG, _now_10us() + DAY_10US)
    assert _kinds(conn, _heartbeat(genuine)) == ["HEARTBEAT"]
    assert _kinds(conn, _heartbeat(forger)) == ["BAD_DATA"]
    for _ in range(3):  # the genuine sender goes on being heard
        assert _kinds(conn, _heartbeat(genuine)) == ["HEARTBEAT"]
    assert conn.mav.signing.timestamp < _now_10us() + DAY_10US // 2  # ours not dragged ahead


def test_replays_wrong_keys_and_stale_new_streams_are_refused(conn: Any) -> None:
    genuine = _signer(KEY, _now_10us())
    packet = _heartbeat(genuine)
    assert _kinds(conn, packet) == ["HEARTBEAT"]
    assert _kinds(conn, packet) == ["BAD_DATA"]  # the same packet again: a replay
    assert _kinds(conn, _heartbeat(_signer(WRONG, _now_10us() + 10))) == ["BAD_DATA"]
    # a stream not seen yet (system 5) more than a minute behind our time: refused
    behind = _now_10us() - 2 * NEW_STREAM_SLACK
    assert _kinds(conn, _heartbeat(_signer(KEY, behind, sysid=5))) == ["BAD_DATA"]
    assert _kinds(conn, _heartbeat(_signer(KEY, _now_10us(), sysid=5))) == ["HEARTBEAT"]
    # an unsigned packet: refused
    plain = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    refused = conn.mav.parse_buffer(_heartbeat(plain))
    assert [m.get_type() for m in refused] == ["BAD_DATA"]
    assert "signature" in refused[0].reason.lower()


def test_check_signature_moves_the_stream_only_on_a_genuine_packet() -> None:
    state = mavlink2.MAVLinkSigning()
    state.secret_key = KEY
    state.timestamp = 1000
    good = bytearray(_heartbeat(_signer(KEY, 5000)))
    forged = bytearray(_heartbeat(_signer(WRONG, 9000)))
    assert check_signature(state, good, 1, 1)
    assert state.stream_timestamps[(0, 1, 1)] == 5000 and state.timestamp == 5000
    assert not check_signature(state, forged, 1, 1)
    assert state.stream_timestamps[(0, 1, 1)] == 5000 and state.timestamp == 5000
    assert not check_signature(state, good[:10], 1, 1)  # too short for a signature
    state.secret_key = None
    assert not check_signature(state, good, 1, 1)
