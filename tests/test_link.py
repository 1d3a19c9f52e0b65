"""The companion's MAVLink link against a real pymavlink autopilot on real UDP sockets.

The test plays the autopilot itself (:class:`Peer`): a pymavlink connection on an
ephemeral loopback port that beats its heartbeat, answers SET_MESSAGE_INTERVAL and
TIMESYNC, and records what the companion sent.
"""

from __future__ import annotations

import math
import os
import pty
import select
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.config import LinkSection
from companion.link import COMPANION_COMPONENT, Link, LinkError
from companion.rates import RateRequest, RateRequester, set_message_interval
from companion.signing import SigningKeyError, load_signing_key
from companion.telemetry import nonfinite_fields
from companion.timebase import TimeBase, TimeBaseError

pytestmark = pytest.mark.timeout(30)

FAST = {
    "watchdog_s": 5.0,
    "heartbeat_timeout_s": 3.0,
    "timesync_interval_s": 0.2,
    "rate_retry_s": 0.2,
    "rate_retries": 5,
    "rates": {"ATTITUDE": 50.0, "SYSTEM_TIME": 2.0},
}


class Peer:
    """A pymavlink autopilot (system ``sysid``, component 1) on a real UDP socket."""

    def __init__(
        self,
        device: str = "udpin:127.0.0.1:0",
        sysid: int = 1,
        clock_offset_ns: int = 0,
        key: bytes | None = None,
        beat: bool = True,
    ) -> None:
        self.conn = mavutil.mavlink_connection(device, source_system=sysid, source_component=1)
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=sysid, srcComponent=1)
        self.conn.mav.robust_parsing = True
        self.conn.first_byte = False
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.sysid = sysid
        self.offset_ns = clock_offset_ns
        self.lock = threading.Lock()
        self.received: list[Any] = []
        self.beating = threading.Event()
        if beat:
            self.beating.set()
        self.ignore_rate_requests = 0  # answer nothing to the first N rate requests
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        sock = getattr(self.conn, "listen", None) or self.conn.port  # tcpin: the listener
        return int(sock.getsockname()[1])

    def send(self, msg: Any) -> None:
        with self.lock:
            self.conn.mav.send(msg)

    def of_type(self, kind: str) -> list[Any]:
        with self.lock:
            return [m for m in self.received if m.get_type() == kind]

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            self.conn.select(0.01)
            with self.lock:
                while (m := self.conn.recv_msg()) is not None:
                    self.received.append(m)
                    self._answer(m)
                if self.beating.is_set() and time.monotonic() >= next_hb:
                    next_hb = time.monotonic() + 0.1
                    self.conn.mav.send(
                        mavlink2.MAVLink_heartbeat_message(
                            mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 4, 3
                        )
                    )

    def _answer(self, m: Any) -> None:
        kind = m.get_type()
        if kind == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            if self.ignore_rate_requests > 0:
                self.ignore_rate_requests -= 1
                return
            self.conn.mav.send(
                mavlink2.MAVLink_command_ack_message(m.command, mavlink2.MAV_RESULT_ACCEPTED)
            )
        elif kind == "TIMESYNC" and m.tc1 == 0 and self.beating.is_set():
            now = time.monotonic_ns() + self.offset_ns
            self.conn.mav.send(mavlink2.MAVLink_timesync_message(now, m.ts1))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


def wait_until(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def make_link(url: str, **kw: Any) -> Link:
    return Link(LinkSection(url=url, **{**FAST, **kw})).start()


@pytest.fixture
def peer() -> Any:
    p = Peer(sysid=7)
    yield p
    p.close()


# -- identity and heartbeat --------------------------------------------------------------------
def test_heartbeat_identity_seen_by_peer(peer: Peer) -> None:
    with make_link(f"udpout:127.0.0.1:{peer.port}") as link:
        assert link.wait_connected(3.0)
        assert link.sysid == 7  # learned from the autopilot's heartbeat
        link.set_health(mavlink2.MAV_STATE_ACTIVE)

        def ours() -> list[Any]:
            return [
                m
                for m in peer.of_type("HEARTBEAT")
                if m.get_srcSystem() == 7 and m.system_status == mavlink2.MAV_STATE_ACTIVE
            ]

        assert wait_until(lambda: bool(ours()), 3.0)
        hb = ours()[-1]
        assert hb.get_srcComponent() == COMPANION_COMPONENT == 191
        assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
        assert hb.get_header().mlen > 0 and hb.get_msgbuf()[0] == 0xFD  # MAVLink 2


def test_heartbeat_reports_critical_when_health_goes_stale(peer: Peer) -> None:
    with make_link(f"udpout:127.0.0.1:{peer.port}", health_timeout_s=0.3) as link:
        link.set_health(mavlink2.MAV_STATE_ACTIVE)
        assert wait_until(
            lambda: any(
                m.system_status == mavlink2.MAV_STATE_CRITICAL for m in peer.of_type("HEARTBEAT")
            ),
            3.5,
        )
        with pytest.raises(LinkError, match="99"):
            link.set_health(99)


# -- rates, watchdog, reconnect ---------------------------------------------------------------
def rate_requests(peer: Peer) -> list[tuple[int, int]]:
    return [
        (int(m.param1), int(m.confirmation))
        for m in peer.of_type("COMMAND_LONG")
        if m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    ]


def test_rate_requests_retried_until_ack(peer: Peer) -> None:
    peer.ignore_rate_requests = 2
    with make_link(f"udpout:127.0.0.1:{peer.port}") as link:
        assert wait_until(lambda: link.stats.rate_requests_acked == 2, 5.0)
        reqs = rate_requests(peer)
        ids = {mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME}
        assert {i for i, _ in reqs} == ids
        assert max(c for _, c in reqs) >= 2  # the unanswered request was retried
        att = [m for m in peer.of_type("COMMAND_LONG") if int(m.param1) == 30][-1]
        assert att.param2 == pytest.approx(1e6 / 50.0)  # interval in microseconds
        assert att.target_system == 7


def test_rate_requests_give_up_after_bounded_retries(peer: Peer) -> None:
    peer.ignore_rate_requests = 10**6
    with make_link(f"udpout:127.0.0.1:{peer.port}", rate_retries=2, rates={"ATTITUDE": 10.0}):
        assert wait_until(lambda: len(rate_requests(peer)) >= 3, 4.0)
        time.sleep(0.8)
        assert len(rate_requests(peer)) == 3  # first try + 2 retries, then it gave up


def test_rate_requester_state_machine() -> None:
    rr = RateRequester({"ATTITUDE": 50.0, "SYSTEM_TIME": 1.0}, retry_ns=100, retries=1)
    assert rr.due(0) is None  # nothing until restart (heartbeat acquired)
    rr.restart()
    assert rr.due(0) == RateRequest(30, 50.0, 0)
    assert rr.due(50) is None  # waiting for the ACK
    assert rr.due(100) == RateRequest(30, 50.0, 1)  # retry, confirmation 1
    assert rr.due(200) == RateRequest(2, 1.0, 0)  # gave up on ATTITUDE, next message
    rr.on_ack(mavlink2.MAV_RESULT_UNSUPPORTED)
    assert (rr.sent, rr.acked, rr.failed, rr.idle) == (3, 0, 2, True)
    rr.restart()
    assert rr.due(300) == RateRequest(30, 50.0, 0)
    rr.on_ack(mavlink2.MAV_RESULT_ACCEPTED)
    msg = set_message_interval(rr.due(301) or RateRequest(0, 1.0, 0), target_system=7)
    assert (msg.param1, msg.param2, msg.target_system) == (2.0, 1e6, 7)
    assert rr.acked == 1


def test_watchdog_reconnects_and_rerequests_rates(peer: Peer) -> None:
    with make_link(
        f"udpout:127.0.0.1:{peer.port}", watchdog_s=0.5, heartbeat_timeout_s=0.3
    ) as link:
        assert wait_until(lambda: link.stats.rate_requests_acked == 2, 4.0)
        first = len(rate_requests(peer))
        peer.beating.clear()  # the autopilot goes silent
        assert wait_until(lambda: link.stats.reconnects >= 1, 3.0)
        assert link.stats.heartbeat_losses >= 1
        assert not link.connected
        peer.beating.set()
        assert link.wait_connected(3.0)
        assert wait_until(lambda: link.stats.rate_requests_acked >= 4, 4.0)
        again = rate_requests(peer)[first:]
        assert {i for i, _ in again} == {30, 2}  # ATTITUDE and SYSTEM_TIME re-requested


# -- time base ---------------------------------------------------------------------------------
def test_timesync_estimates_offset_of_peer_clock() -> None:
    offset = 123_456_789_000  # ns: the autopilot booted ~2 min "before" us
    p = Peer(sysid=3, clock_offset_ns=offset)
    try:
        with make_link(f"udpout:127.0.0.1:{p.port}") as link:
            assert wait_until(lambda: link.stats.timesync_replies >= 5, 5.0)
            est = link.timebase.estimate(time.monotonic_ns())
            assert est.source == "timesync"
            now = link.now_ns()
            assert now is not None
            err_ms = abs(now - time.monotonic_ns() - offset) / 1e6
            assert err_ms < 20.0  # loopback round trips are well under a millisecond
    finally:
        p.close()


def test_timebase_follows_a_faster_than_real_time_clock() -> None:
    tb = TimeBase(min_rate_span_ns=500_000_000)
    rate, a = 10.0, 5e9  # the simulation runs 10x real time
    for k in range(20):  # TIMESYNC every 0.1 s local, 0.2 ms round trip
        ts1 = int(k * 1e8)
        mid = ts1 + 100_000
        assert tb.observe_timesync(int(a + rate * mid), ts1, ts1 + 200_000)
    est = tb.estimate(int(2e9))
    assert est.rate == pytest.approx(rate, rel=1e-6)
    now = tb.now_ns(int(2.0e9))
    assert now is not None and abs(now - (a + rate * 2.0e9)) < 1e6  # within 1 ms of sim time
    # a paused simulator (lockstep waiting for us): "now" stops at newest + max_lead
    late = tb.now_ns(int(60e9))
    assert late == tb.newest_autopilot_ns() + tb.max_lead_ns  # type: ignore[operator]
    assert tb.now_ns(int(3e9)) == late  # and never goes backwards


def test_timebase_estimate_follows_every_new_anchor() -> None:
    """The fit is kept between anchors (asked for at every message): each new anchor,
    and a switch of source, gives the estimate a fresh time base fed the same gives."""
    tb = TimeBase(min_rate_span_ns=500_000_000)
    anchors: list[tuple[str, int, int]] = []
    rng = np.random.default_rng(3)
    for k in range(30):
        local = int(k * 1e8)
        ap = int(7e9 + 2.0 * local + rng.normal(0, 2e5))
        kind = "timesync" if k >= 12 else "system_time"  # TIMESYNC takes over at k = 12
        anchors.append((kind, ap, local))
        if kind == "timesync":
            assert tb.observe_timesync(ap, local - 100_000, local + 100_000)
        else:
            tb.observe_system_time(ap // 1_000_000, local)
        fresh = TimeBase(min_rate_span_ns=500_000_000)
        for kd, a, loc in anchors:
            if kd == "timesync":
                fresh.observe_timesync(a, loc - 100_000, loc + 100_000)
            else:
                fresh.observe_system_time(a // 1_000_000, loc)
        for when in (local, local + 50_000_000):
            assert tb.estimate(when) == fresh.estimate(when)
    assert tb.estimate(int(3e9)).source == "timesync"
    assert tb.estimate(int(3e9)).rate == pytest.approx(2.0, rel=1e-3)


def test_timebase_system_time_fallback_and_refusals() -> None:
    tb = TimeBase()
    assert tb.now_ns(0) is None
    tb.observe_system_time(10_000, local_rx_ns=1_000_000_000)  # 10 s of autopilot time
    assert tb.estimate(1_000_000_000).source == "system_time"
    assert tb.now_ns(1_500_000_000) == 10_500_000_000
    assert not tb.observe_timesync(5, ts1_ns=2_000_000_000, local_rx_ns=1_000_000_000)
    assert not tb.observe_timesync(5, ts1_ns=0, local_rx_ns=10**10)  # 10 s round trip
    assert tb.refused_timesync == 2
    with pytest.raises(TimeBaseError, match="-1"):
        TimeBase(max_rtt_ns=-1)


# -- allow-list, NaN, signing ------------------------------------------------------------------
def test_allow_list_drops_foreign_sysid() -> None:
    link = make_link("udpin:127.0.0.1:0", allow_sysids=(2,))
    addr = link.local_address
    assert addr is not None
    peers = [Peer(f"udpout:127.0.0.1:{addr[1]}", sysid=s, beat=s != 3) for s in (1, 2, 3)]
    try:
        assert link.wait_connected(3.0)
        assert link.sysid == 1  # the tanker (2) beats too, but it is allow-listed: not ours
        for p in peers:
            p.send(mavlink2.MAVLink_attitude_message(1000, 0.1 * p.sysid, 0.0, 0.0, 0, 0, 0))
        assert link.wait_for("ATTITUDE", 2.0, sysid=2) is not None  # the tanker
        assert link.wait_for("ATTITUDE", 2.0, sysid=1) is not None  # the autopilot
        assert wait_until(lambda: link.stats.dropped_foreign >= 1, 2.0)
        assert link.latest("ATTITUDE", sysid=3) is None
        tanker = link.latest("ATTITUDE", sysid=2)
        assert tanker is not None and tanker.msg.roll == pytest.approx(0.2)
    finally:
        for p in peers:
            p.close()
        link.close()


def test_nan_telemetry_is_flagged_not_fatal(peer: Peer) -> None:
    with make_link(f"udpout:127.0.0.1:{peer.port}") as link:
        assert link.wait_connected(3.0)
        peer.send(mavlink2.MAVLink_attitude_message(2000, math.nan, 0.0, math.inf, 0, 0, 0))
        s = link.wait_for("ATTITUDE", 2.0)
        assert s is not None and not s.valid
        assert s.bad_fields == ("roll", "yaw")
        assert s.autopilot_ns == 2_000_000_000  # its own time_boot_ms
        assert link.stats.nonfinite == 1
        peer.send(mavlink2.MAVLink_attitude_message(2100, 0.1, 0.0, 0.0, 0, 0, 0))
        s2 = link.wait_for("ATTITUDE", 2.0, after_ns=s.rx_ns)
        assert s2 is not None and s2.valid and s2.msg.roll == pytest.approx(0.1)
    msg = mavlink2.MAVLink_vfr_hud_message(math.nan, 1.0, 0, 0, 0.0, 0.0)
    assert nonfinite_fields(msg) == ("airspeed",)


def test_garbage_on_the_wire_is_counted_and_survived(peer: Peer) -> None:
    rng = np.random.default_rng(0)
    with make_link(f"udpout:127.0.0.1:{peer.port}") as link:
        assert link.wait_connected(3.0)
        good = bytes(mavlink2.MAVLink_attitude_message(5, 0.3, 0, 0, 0, 0, 0).pack(peer.conn.mav))
        for k in range(300):
            kind = k % 3
            if kind == 0:  # noise
                data = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            elif kind == 1:  # a MAVLink 2 header with random length, id and body
                body = rng.integers(0, 256, int(rng.integers(8, 280)), dtype=np.uint8).tobytes()
                data = b"\xfd" + body
            else:  # a valid packet with one bit flipped or cut short
                buf = bytearray(good)
                i = int(rng.integers(1, len(buf)))
                buf[i] ^= 1 << int(rng.integers(0, 8))
                data = bytes(buf[: int(rng.integers(3, len(buf) + 1))])
            with peer.lock:
                peer.conn.write(data)
        peer.send(mavlink2.MAVLink_attitude_message(6, 0.4, 0.0, 0.0, 0, 0, 0))

        def recovered() -> bool:
            s = link.latest("ATTITUDE")
            return s is not None and s.msg.roll == pytest.approx(0.4)

        assert wait_until(recovered, 3.0)
        assert link.stats.bad_data >= 50
        assert all(t.is_alive() for t in link._threads)  # the reader survived
        assert link.connected


def test_signing_refuses_unsigned_and_accepts_signed(tmp_path: Path) -> None:
    key = bytes(range(32))
    key_file = tmp_path / "mav.key"
    key_file.write_text(key.hex() + "\n")
    assert load_signing_key(key_file) == key
    link = make_link("udpin:127.0.0.1:0", sysid=1, signing_key_file=str(key_file))
    addr = link.local_address
    assert addr is not None
    signed = Peer(f"udpout:127.0.0.1:{addr[1]}", sysid=1, key=key)
    unsigned = Peer(f"udpout:127.0.0.1:{addr[1]}", sysid=1, beat=False)
    try:
        assert link.wait_connected(3.0)
        unsigned.send(mavlink2.MAVLink_attitude_message(1000, 0.5, 0.0, 0.0, 0, 0, 0))
        assert wait_until(lambda: link.stats.refused_unsigned >= 1, 2.0)
        signed.send(mavlink2.MAVLink_attitude_message(1100, 0.25, 0.0, 0.0, 0, 0, 0))
        s = link.wait_for("ATTITUDE", 2.0)
        assert s is not None and s.msg.roll == pytest.approx(0.25)  # the unsigned 0.5 never got in
        # what the companion sends is signed: the signed peer verified it
        assert wait_until(lambda: signed.conn.mav.signing.goodsig_count >= 1, 3.0)
    finally:
        signed.close()
        unsigned.close()
        link.close()


def test_bad_signing_key_file_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "short.key"
    bad.write_bytes(b"\x01" * 7)
    with pytest.raises(SigningKeyError, match="short.key"):
        load_signing_key(bad)
    with pytest.raises(SigningKeyError, match="missing.key"):
        load_signing_key(tmp_path / "missing.key")


def test_timebase_forgets_a_rebooted_autopilot() -> None:
    tb = TimeBase()
    tb.observe_system_time(600_000, local_rx_ns=10**9)  # 10 min after boot
    tb.observe_system_time(2_000, local_rx_ns=2 * 10**9)  # 2 s after boot: it rebooted
    assert tb.reboots == 1
    assert tb.now_ns(2 * 10**9) == 2_000_000_000


# -- other transports: TCP and serial (pyserial on a pseudo-terminal) --------------------------
def test_tcp_link_connects_and_reconnects_to_a_restarted_server() -> None:
    server = Peer("tcpin:127.0.0.1:0", sysid=4)
    port = server.port
    link = make_link(f"tcp:127.0.0.1:{port}")
    try:
        assert link.wait_connected(3.0) and link.sysid == 4
        ours = lambda: any(m.get_srcComponent() == 191 for m in server.of_type("HEARTBEAT"))  # noqa: E731
        assert wait_until(ours, 3.0)
        server.close()  # the autopilot goes away ...
        assert wait_until(lambda: link.stats.reconnects >= 1, 3.0)
        assert wait_until(lambda: link.stats.open_failures >= 1, 3.0)
        server = Peer(f"tcpin:127.0.0.1:{port}", sysid=4)  # ... and comes back
        assert wait_until(lambda: link.connected, 5.0)
    finally:
        link.close()
        server.close()


def test_serial_link_over_a_pty() -> None:
    master, slave = pty.openpty()
    tty.setraw(slave)
    mav = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)
    parser = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)
    got: list[Any] = []
    stop = threading.Event()

    def autopilot() -> None:
        while not stop.is_set():
            hb = mavlink2.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
            os.write(master, bytes(hb.pack(mav)))
            if select.select([master], [], [], 0.1)[0]:
                got.extend(parser.parse_buffer(os.read(master, 4096)) or [])

    t = threading.Thread(target=autopilot, daemon=True)
    t.start()
    link = make_link(f"serial:{os.ttyname(slave)}:57600")
    try:
        assert link.wait_connected(3.0) and link.sysid == 9
        assert wait_until(
            lambda: any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for m in got),
            3.0,
        )
    finally:
        link.close()
        stop.set()
        t.join(timeout=2.0)
        os.close(master)
        os.close(slave)


# -- sending and receive stamps -----------------------------------------------------------------
def test_send_writes_at_once_and_stamps_the_write(peer: Peer) -> None:
    kind = "SET_POSITION_TARGET_LOCAL_NED"
    with make_link(f"udpout:127.0.0.1:{peer.port}") as link:
        assert link.wait_connected(3.0)
        assert link.tx_ns(kind) is None and link.tx_submitted(kind) == 0
        for k in range(5):
            sp = mavlink2.MAVLink_set_position_target_local_ned_message(
                100 * k, 7, 1, mavlink2.MAV_FRAME_LOCAL_NED, 3072, float(k), 0, 0, 0, 0, 0, 0, 0,
                0, 0, 0
            )  # fmt: skip
            before = time.monotonic_ns()
            assert link.send(sp)
            after = time.monotonic_ns()
            # written on this thread before send() returned, not left to the writer thread
            stamp = link.tx_ns(kind)
            assert stamp is not None and before <= stamp <= after
            assert link.tx_submitted(kind) == k + 1
            assert link.wait_sent(kind, k + 1, 0.0) == stamp
        assert link.wait_sent(kind, 6, 0.05) is None  # a sixth was never given
        assert wait_until(lambda: len(peer.of_type(kind)) == 5, 2.0)
        assert [m.x for m in peer.of_type(kind)] == [0.0, 1.0, 2.0, 3.0, 4.0]  # in order


def test_send_before_start_is_queued_for_the_writer(peer: Peer) -> None:
    link = Link(LinkSection(url=f"udpout:127.0.0.1:{peer.port}", **FAST))
    msg = mavlink2.MAVLink_named_value_float_message(0, b"early", 1.5)
    assert link.send(msg) and link.tx_ns("NAMED_VALUE_FLOAT") is None  # no connection yet
    with link:
        assert link.wait_sent("NAMED_VALUE_FLOAT", 1, 2.0) is not None
        assert wait_until(lambda: bool(peer.of_type("NAMED_VALUE_FLOAT")), 2.0)
    assert peer.of_type("NAMED_VALUE_FLOAT")[0].value == pytest.approx(1.5)


def test_each_datagram_is_handled_before_the_next_is_read(peer: Peer) -> None:
    """A listener sees a message stamped when its datagram was read, and before any later
    datagram was parsed (the cache holds nothing newer yet)."""
    seen: list[tuple[int, int, int | None]] = []  # (roll index, rx_ns, newest cached index)

    def on_attitude(sample: Any) -> None:
        newest = link.latest("ATTITUDE")
        seen.append(
            (round(sample.msg.roll * 100), sample.rx_ns, round(newest.msg.roll * 100))
            if newest is not None
            else (round(sample.msg.roll * 100), sample.rx_ns, None)
        )
        time.sleep(0.002)  # the later datagrams are all waiting in the socket by now

    with make_link(f"udpout:127.0.0.1:{peer.port}", rates={}) as link:
        link.add_listener(["ATTITUDE"], on_attitude)
        assert link.wait_connected(3.0)
        t0 = time.monotonic_ns()
        with peer.lock:  # a burst: 40 datagrams back to back
            for k in range(40):
                peer.conn.mav.send(mavlink2.MAVLink_attitude_message(k, k / 100, 0, 0, 0, 0, 0))
        assert wait_until(lambda: len(seen) == 40, 3.0)
    assert [s[0] for s in seen] == list(range(40))
    assert all(s[2] == s[0] for s in seen)  # the cache has this one, not a later one
    stamps = [s[1] for s in seen]
    assert stamps[0] >= t0 and stamps == sorted(stamps)
    # stamped one by one as read (each after the previous one's 2 ms listener), not as a batch
    assert len(set(stamps)) == 40
