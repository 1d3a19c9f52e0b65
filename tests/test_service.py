"""The companion service: a real subprocess (``python -m companion run``) against a real
pymavlink autopilot on loopback UDP, with ``NOTIFY_SOCKET`` on a unix datagram socket the
test binds; and the main loop in-process against a real video file.

The autopilot (:class:`Autopilot`) beats its HEARTBEAT only once told to, answers
SET_MESSAGE_INTERVAL, and sends camera frames with MAVLink image transmission (real JPEG,
built by ``sitl.image_tx``).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.config import (
    CompanionConfig,
    FramesSection,
    LinkSection,
    load_config,
    parse_frame_url,
    parse_link_url,
)
from companion.frames import Frame
from companion.logs import FrameLogWriter, parse_logfmt, read_frame_log
from companion.sdnotify import Notifier
from companion.service import Service, ServiceError
from sitl.image_tx import encode_frame, image_messages

pytestmark = pytest.mark.timeout(30)

ROOT = Path(__file__).resolve().parents[1]
PYTHON = str(ROOT / ".venv" / "bin" / "python")
SYSID = 7


class Autopilot:
    """A pymavlink autopilot (system 7, component 1) on an ephemeral loopback UDP port."""

    def __init__(self) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=SYSID, source_component=1
        )
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=SYSID, srcComponent=1)
        self.conn.mav.robust_parsing = True
        self.lock = threading.Lock()
        self.received: list[Any] = []
        self.beating = threading.Event()
        self.first_beat: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    def heartbeats(self) -> list[Any]:
        with self.lock:
            return [m for m in self.received if m.get_type() == "HEARTBEAT"]

    def send_frame(self, image: np.ndarray, index: int, t_ms: int) -> None:
        h, w = image.shape[:2]
        jpeg = encode_frame(image, quality=90)
        msgs = image_messages(
            jpeg, time_boot_ms=t_ms, image_index=index, width=w, height=h, quality=90
        )
        with self.lock:
            for m in msgs:
                self.conn.mav.send(m)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            self.conn.select(0.01)
            with self.lock:
                while (m := self.conn.recv_msg()) is not None:
                    self.received.append(m)
                    if m.get_type() == "COMMAND_LONG":
                        self.conn.mav.send(
                            mavlink2.MAVLink_command_ack_message(
                                m.command, mavlink2.MAV_RESULT_ACCEPTED
                            )
                        )
                known = bool(self.conn.clients)
                if self.beating.is_set() and known and time.monotonic() >= next_hb:
                    next_hb = time.monotonic() + 0.1
                    if self.first_beat is None:
                        self.first_beat = time.monotonic()
                    self.conn.mav.send(
                        mavlink2.MAVLink_heartbeat_message(
                            mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0, 4, 3
                        )
                    )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


class NotifyServer:
    """The service manager's side of ``NOTIFY_SOCKET``: records (time, fields) datagrams."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.lock = threading.Lock()
        self.got: list[tuple[float, dict[str, str]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            fields = dict(line.split("=", 1) for line in data.decode().split("\n"))
            with self.lock:
                self.got.append((time.monotonic(), fields))

    def times(self, key: str) -> list[float]:
        with self.lock:
            return [t for t, f in self.got if key in f]

    def statuses(self) -> list[str]:
        with self.lock:
            return [f["STATUS"] for _, f in self.got if "STATUS" in f]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


def wait_until(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def image(seed: int, h: int = 120, w: int = 160) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, size=(h // 8, w // 8, 3), dtype=np.uint8)
    return np.asarray(cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST), np.uint8)


LINK_TOML = """
[link]
url = "udpout:127.0.0.1:{port}"
sysid = {sysid}
heartbeat_timeout_s = 3.0
timesync_interval_s = 0.5
rate_retry_s = 0.2
[link.rates]
ATTITUDE = 10.0
[frames]
url = "{frames}"
"""


@pytest.fixture
def autopilot() -> Iterator[Autopilot]:
    ap = Autopilot()
    yield ap
    ap.close()


@pytest.fixture
def notify(tmp_path: Path) -> Iterator[NotifyServer]:
    srv = NotifyServer(tmp_path / "notify.sock")
    yield srv
    srv.close()


class Proc:
    """``python -m companion ...`` with its stdout lines collected by a thread."""

    def __init__(self, args: list[str], env: Mapping[str, str]) -> None:
        self.p = subprocess.Popen(
            [PYTHON, "-m", "companion", *args],
            cwd=ROOT,
            env={**os.environ, **env},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line)

    def events(self) -> list[dict[str, str]]:
        return [parse_logfmt(line) for line in list(self.lines)]

    def finish(self, timeout_s: float) -> tuple[int, str]:
        rc = self.p.wait(timeout=timeout_s)
        self._t.join(timeout=2.0)
        assert self.p.stderr is not None
        return rc, self.p.stderr.read()

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait()


# -- the real process ----------------------------------------------------------------------
def test_service_process_ready_watchdog_frames_and_sigterm(
    tmp_path: Path, autopilot: Autopilot, notify: NotifyServer
) -> None:
    cfg = tmp_path / "companion.toml"
    cfg.write_text(LINK_TOML.format(port=autopilot.port, sysid=SYSID, frames="mavlink:"))
    frames_log = tmp_path / "frames.jsonl"
    env = {
        "NOTIFY_SOCKET": notify.path,
        "WATCHDOG_USEC": "400000",  # ping every 0.2 s
        "JOURNAL_STREAM": "",  # not under journald: plain lines with ts=
    }
    proc = Proc(
        ["run", "--config", str(cfg), "--log-level", "debug", "--frame-log", str(frames_log)], env
    )
    try:
        # alive and waiting for the autopilot: STATUS says so, no READY without a heartbeat
        assert wait_until(lambda: any("waiting" in s for s in notify.statuses()), 20.0)
        assert wait_until(lambda: bool(autopilot.conn.clients), 5.0)
        time.sleep(0.5)
        assert notify.times("READY") == []
        autopilot.beating.set()
        assert wait_until(lambda: notify.times("READY") != [], 10.0)
        ready_t = notify.times("READY")[0]
        assert autopilot.first_beat is not None and ready_t > autopilot.first_beat
        # frames over MAVLink image transmission go through process_frame
        sent = [(3, 1000), (4, 1100), (5, 1200)]
        for index, t_ms in sent:
            autopilot.send_frame(image(index), index, t_ms)
            time.sleep(0.15)
        assert wait_until(lambda: frames_log.exists() and len(read_frame_log(frames_log)) >= 3, 5)
        assert wait_until(lambda: len([t for t in notify.times("WATCHDOG") if t > ready_t]) >= 3, 5)
        # our heartbeat reports MAV_STATE_ACTIVE from the healthy loop, as component 191
        assert wait_until(
            lambda: any(
                h.system_status == mavlink2.MAV_STATE_ACTIVE
                and h.get_srcComponent() == mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER
                for h in autopilot.heartbeats()
            ),
            5.0,
        )
        sigterm_t = time.monotonic()
        proc.p.send_signal(signal.SIGTERM)
        rc, err = proc.finish(timeout_s=8.0)
    finally:
        proc.kill()
    assert rc == 0, err
    assert [t for t in notify.times("STOPPING") if t >= sigterm_t], notify.got
    assert not [t for t in notify.times("WATCHDOG") if t < ready_t]  # pings only once running

    events = proc.events()  # every stdout line is one logfmt event
    assert events and all({"level", "logger", "msg", "ts"} <= e.keys() for e in events)
    by_event = {e.get("event"): e for e in events}
    assert by_event["ready"]["sysid"] == str(SYSID)
    assert by_event["stopping"]["reason"] == "SIGTERM"
    frame_lines = [e for e in events if e.get("event") == "frame"]
    got = [(int(e["index"]), int(e["stamp_ns"])) for e in frame_lines]
    assert got == [(i, t * 1_000_000) for i, t in sent]
    assert {(e["width"], e["height"]) for e in frame_lines} == {("160", "120")}

    records = read_frame_log(frames_log)
    assert [(r["index"], r["stamp_ns"]) for r in records] == got
    assert all(r["width"] == 160 and r["height"] == 120 for r in records)
    assert all(r["latency_ms"] >= 0 and r["timings_ms"]["hook"] >= 0 for r in records)


def test_service_process_without_camera_exits_1(tmp_path: Path, notify: NotifyServer) -> None:
    cfg = tmp_path / "companion.toml"
    missing = tmp_path / "no-such-video.avi"
    cfg.write_text(LINK_TOML.format(port=9, sysid=SYSID, frames=f"file:{missing}"))
    proc = Proc(["run", "--config", str(cfg)], {"NOTIFY_SOCKET": notify.path})
    try:
        rc, _ = proc.finish(timeout_s=20.0)
    finally:
        proc.kill()
    assert rc == 1
    failed = [e for e in proc.events() if e.get("event") == "source_failed"]
    assert failed and failed[0]["level"] == "error" and str(missing) in failed[0]["msg"]
    assert notify.times("STOPPING") and not notify.times("READY")


# -- the loop in-process -------------------------------------------------------------------
def write_video(path: Path, n: int) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (160, 120))
    assert w.isOpened()
    for k in range(n):
        w.write(image(k))
    w.release()


def test_watchdog_withheld_while_unhealthy_and_resumed(
    tmp_path: Path, autopilot: Autopilot, notify: NotifyServer
) -> None:
    video = tmp_path / "replay.avi"
    write_video(video, 12)
    failing = set(range(3, 10))  # 7 frames in a row fail; 2 in a row make us unhealthy
    seen: list[tuple[int, bool, int]] = []  # (index, healthy before the hook, pings so far)

    def hook(service: Service, frame: Frame) -> Mapping[str, Any] | None:
        seen.append((frame.index, service.healthy, service.stats.watchdog_pings))
        time.sleep(0.06)  # > watchdog period: a healthy loop pings between frames
        if frame.index in failing:
            raise RuntimeError(f"bad frame {frame.index}")
        corners = np.array([[1.5, 2.0], [np.nan, 3.0]])
        return {"corners": corners, "phase": "test", "timings_ms": {"corners": np.float32(0.5)}}

    cfg = CompanionConfig(
        link=LinkSection(url=f"udpout:127.0.0.1:{autopilot.port}", sysid=SYSID),
        frames=FramesSection(url=f"file:{video}"),
    )
    autopilot.beating.set()
    log = FrameLogWriter(tmp_path / "frames.jsonl")
    svc = Service(
        cfg,
        hook,
        notifier=Notifier(notify.path),
        frame_log=log,
        watchdog_s=0.03,
        max_consecutive_failures=2,
    )
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(svc.run()), daemon=True)
    t.start()
    t.join(timeout=20.0)
    assert result == [0]  # the replay ended: a clean stop

    pings = {i: p for i, _, p in seen}
    healthy = {i: h for i, h, _ in seen}
    assert [i for i, _, _ in seen] == list(range(12))
    assert healthy[4] and not healthy[5] and not healthy[9] and not healthy[10]
    assert pings[3] > pings[0]  # pinging while healthy
    assert pings[10] == pings[5]  # none from the 2nd failure in a row to the next success
    assert pings[11] > pings[10]  # resumed after the recovery
    assert svc.stats.hook_failures == 7 and svc.stats.frames == 12
    assert len(notify.times("WATCHDOG")) == svc.stats.watchdog_pings
    assert notify.times("READY") and notify.times("STOPPING")

    records = read_frame_log(log.path)
    assert [r["index"] for r in records] == list(range(12))
    assert all(r["error"] == f"RuntimeError: bad frame {r['index']}" for r in records[3:10])
    ok = records[10]
    assert "error" not in ok and ok["corners"] == [[1.5, 2.0], [None, 3.0]]
    assert ok["timings_ms"]["corners"] == 0.5 and ok["timings_ms"]["hook"] > 0


def test_request_stop_before_the_link_comes_up(
    tmp_path: Path, autopilot: Autopilot, notify: NotifyServer
) -> None:
    video = tmp_path / "replay.avi"
    write_video(video, 2)
    cfg = CompanionConfig(
        link=LinkSection(url=f"udpout:127.0.0.1:{autopilot.port}", sysid=SYSID),
        frames=FramesSection(url=f"file:{video}"),
    )
    svc = Service(cfg, notifier=Notifier(notify.path), watchdog_s=0.05)
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(svc.run()), daemon=True)
    t.start()
    assert wait_until(lambda: any("waiting" in s for s in notify.statuses()), 5.0)
    svc.request_stop("test")
    t.join(timeout=10.0)
    assert result == [0]
    assert not notify.times("READY") and not notify.times("WATCHDOG")
    assert notify.times("STOPPING") and svc.stats.frames == 0


def test_latency_stages_end_at_the_setpoint_write(
    tmp_path: Path, autopilot: Autopilot, notify: NotifyServer
) -> None:
    """Over MAVLink image transmission: each record's ``timings_ms`` has the stages in order
    and ``latency_ms`` ends when the hook's setpoint was written (hook end without one)."""

    def hook(service: Service, frame: Frame) -> Mapping[str, Any] | None:
        link = service.link
        assert link is not None
        if frame.index % 2 == 0:  # a setpoint for even frames, then more work
            link.send(
                mavlink2.MAVLink_set_position_target_local_ned_message(
                    frame.index,
                    SYSID,
                    1,
                    mavlink2.MAV_FRAME_LOCAL_NED,
                    3072,
                    float(frame.index),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )  # fmt: skip
            )
        time.sleep(0.02)
        return None

    cfg = CompanionConfig(
        link=LinkSection(url=f"udpout:127.0.0.1:{autopilot.port}", sysid=SYSID),
        frames=FramesSection(url="mavlink:"),
    )
    log = FrameLogWriter(tmp_path / "frames.jsonl")
    svc = Service(cfg, hook, notifier=Notifier(notify.path), frame_log=log, watchdog_s=0.05)
    t = threading.Thread(target=svc.run, daemon=True)
    t.start()
    assert wait_until(lambda: bool(autopilot.conn.clients), 5.0)
    autopilot.beating.set()
    assert wait_until(lambda: notify.times("READY") != [], 5.0)
    for index in range(4):
        autopilot.send_frame(image(index), index, 1000 + 100 * index)
        assert wait_until(lambda n=index + 1: svc.stats.frames >= n, 5.0)
    svc.request_stop("test")
    t.join(timeout=10.0)
    assert not t.is_alive()

    records = read_frame_log(log.path)
    assert [r["index"] for r in records] == [0, 1, 2, 3]
    for r in records:
        tm = r["timings_ms"]
        stages = [tm["rx_decoded"], tm["rx_dequeued"], tm["rx_hook"]]
        assert 0.0 <= stages[0] <= stages[1] <= stages[2] <= tm["rx_hook_end"]
        assert tm["rx_hook_end"] - tm["rx_hook"] == pytest.approx(tm["hook"], abs=1e-3)
        if r["index"] % 2 == 0:
            assert tm["rx_hook"] <= tm["rx_sent"] <= tm["rx_hook_end"] - 15.0  # before the sleep
            assert r["latency_ms"] == tm["rx_sent"]
        else:
            assert "rx_sent" not in tm and r["latency_ms"] == tm["rx_hook_end"]
    with autopilot.lock:
        got = [m for m in autopilot.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [m.x for m in got] == [0.0, 2.0]


@pytest.mark.parametrize(
    ("kw", "bad"),
    [
        ({"max_consecutive_failures": 0}, "0"),
        ({"stats_period_s": -1.0}, "-1.0"),
        ({"watchdog_s": 0.0}, "0.0"),
    ],
)
def test_bad_service_arguments(kw: dict[str, Any], bad: str) -> None:
    with pytest.raises(ServiceError, match=f"= {bad}"):
        Service(CompanionConfig(), notifier=Notifier(""), **kw)


def test_systemd_unit_matches_the_example_config() -> None:
    """The unit has the hardening the deployment needs and allows the configured devices."""
    unit: dict[str, list[str]] = {}
    for raw in (ROOT / "systemd" / "companion.service").read_text().splitlines():
        line = raw.strip()
        if line and not line.startswith(("#", "[")):
            k, _, v = line.partition("=")
            unit.setdefault(k, []).append(v)
    one = {k: v[-1] for k, v in unit.items()}
    assert one["Type"] == "notify" and one["Restart"] == "on-failure"
    assert one["WatchdogSec"] and one["User"] == one["Group"] == "companion"
    for key, want in [
        ("NoNewPrivileges", "yes"),
        ("ProtectSystem", "strict"),
        ("PrivateTmp", "yes"),
        ("ProtectHome", "yes"),
        ("DevicePolicy", "closed"),
    ]:
        assert one[key] == want, key
    assert "2" in one["RestartPreventExitStatus"].split()
    assert int(one["Nice"]) < 0  # ahead of the rest of user space (the latency budget)
    exec_start = one["ExecStart"].split()
    assert exec_start[0].endswith("/companion") and exec_start[1] == "run"
    cfg_path = exec_start[exec_start.index("--config") + 1]
    frame_log = exec_start[exec_start.index("--frame-log") + 1]
    assert any(frame_log.startswith(p) for p in unit["ReadWritePaths"])
    # numba's kernel cache in the service's own cache directory (the install is read-only)
    assert one["CacheDirectory"] == "companion"
    assert "NUMBA_CACHE_DIR=/var/cache/companion" in unit["Environment"]
    allowed = {v.split()[0]: v.split()[1] for v in unit["DeviceAllow"]}
    example = load_config(ROOT / "systemd" / "companion.toml")
    serial = parse_link_url(example.link.url)
    camera = parse_frame_url(example.frames.url)
    assert serial.scheme == "serial" and allowed[serial.host] == "rw"
    assert camera.scheme == "v4l2" and allowed[camera.target] == "rw"
    assert cfg_path == "/etc/companion/companion.toml"
