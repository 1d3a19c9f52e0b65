"""The short closed-loop docking of ``tests/test_demo.py``, with MAVProxy as the router
between the SITL and the companion (as mavlink-router or MAVProxy sit on a real companion
computer).

Three processes on loopback UDP: the SITL (lockstep, bound to its port), MAVProxy
(``--master=udpout:`` the SITL, ``--out=udpin:`` a second port) and the companion, whose
config (``companion.demo.write_inputs``) points its link at MAVProxy's port; it is never
told the SITL's. Every packet either way therefore crosses MAVProxy: the SITL's telemetry,
its images (CAMERA_IMAGE_CAPTURED + DATA_TRANSMISSION_HANDSHAKE + ENCAPSULATED_DATA), the
tanker datalink (system 2) one way; the companion's HEARTBEAT, rate requests and the
SET_POSITION_TARGET_LOCAL_NED stream that releases each lockstep frame the other way.

The test checks the docking (phases to hold, docked, no envelope violation, the hold scored
against the truth log by ``companion.demo.analyse``) and the route: MAVProxy's own log
against the SITL's (every image chunk and every setpoint crossed it, it added nothing but
its start-up HEARTBEAT, no stream request), the companion's frame log (every image from
its first one reassembled, the tanker datalink in each estimate, each of its setpoints
forwarded), the kernel's socket table (one socket each for SITL and companion, two for
MAVProxy, no datagram dropped on arrival) and lockstep (the setpoints that release the
SITL's frames came back through the router, none lost).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import sys
from pathlib import Path

import pytest
from e2e_support import (
    MAVPROXY,
    FrameLogTail,
    ProcessGroup,
    companion_command,
    free_udp_port,
    mavproxy_router_command,
    read_tlog,
    sitl_command,
    udp_sockets,
    wait_until,
)
from pymavlink.dialects.v20 import common as mavlink2

from companion.demo import analyse, write_inputs

T_F_S = 15.0  # docking path duration, s (as tests/test_demo.py)
HOLD_S = 3.0  # hold the truth log must show, simulated s
RUN_HOLD_S = HOLD_S + 1.0  # hold (as the companion sees it) after which the run is stopped
#: pre-contact settle + docking path + margin + contact confirm + hold + slack (as the demo)
DURATION_S = 2.0 + T_F_S + 30.0 + 1.0 + RUN_HOLD_S + 10.0
TIME_LIMIT_S = 110.0  # wall bound on the run (a bound, not a speed requirement)
MAVPROXY_SYSID = 254


@pytest.mark.timeout(160)
def test_short_docking_through_mavproxy(tmp_path: Path) -> None:
    if not MAVPROXY.exists():
        pytest.fail(
            f"MAVProxy is not installed ({MAVPROXY} missing): .venv/bin/python -m pip install "
            "--no-deps 'MAVProxy>=1.8.75' (scripts/test does this)"
        )
    out = tmp_path / "run"
    sitl_port, router_port = free_udp_port(), free_udp_port()
    scenario, config = write_inputs(out, 0, "light", DURATION_S, router_port, T_F_S)
    assert f'url = "udpout:127.0.0.1:{router_port}"' in config.read_text()
    mp_dir = tmp_path / "mavproxy"
    mp_dir.mkdir()
    mp_log = mp_dir / "router.tlog"
    frames = FrameLogTail(out / "frames.jsonl")

    def held() -> bool:
        frames.read()
        return frames.hold_s() >= RUN_HOLD_S

    with ProcessGroup(tmp_path) as group:
        group.start("sitl", sitl_command(scenario, out, sitl_port), stop_signal=signal.SIGINT)
        group.start(
            "mavproxy",
            mavproxy_router_command(sitl_port, router_port, mp_log, MAVPROXY_SYSID),
            env={"HOME": str(mp_dir)},  # no ~/.mavinit.scr of the user's
        )
        group.start("companion", companion_command(config, out / "frames.jsonl"))
        reason = wait_until(held, group, TIME_LIMIT_S)
        # the kernel's view of the three processes' sockets, while they run
        sockets = {n: udp_sockets(group.pid(n)) for n in ("sitl", "mavproxy", "companion")}
    logs = {n: (tmp_path / f"{n}.log").read_text(errors="replace") for n in group.return_codes}
    assert reason == "done", (reason, frames.phase, logs)

    # -- the docking, scored against the truth log ------------------------------------------
    summary = analyse(out, hold_target_s=HOLD_S)
    phases = ["link_wait", "pre_contact", "docking", "contact", "hold"]
    assert summary["phases"][:5] == phases, (summary["phases"], logs["companion"])
    assert summary["docked"] is True
    assert summary["envelope_violations"] == 0
    assert summary["hold_phase_s"] >= RUN_HOLD_S
    assert summary["hold_s"] >= HOLD_S, summary  # the true receptacle stayed in the window
    assert summary["frames"] > 100

    # -- the route ------------------------------------------------------------------------
    sitl, router = read_tlog(out / "run.tlog"), read_tlog(mp_log)
    mp_log_text = logs["mavproxy"]
    assert "Detected vehicle 1:1" in mp_log_text and "Detected vehicle 2:1" in mp_log_text
    # one socket each for the SITL and the companion, two for MAVProxy (its master link and
    # the port the companion was given); no datagram dropped on arrival at any of them
    assert [s.port for s in sockets["sitl"]] == [sitl_port], sockets
    assert router_port in [s.port for s in sockets["mavproxy"]], sockets
    assert len(sockets["mavproxy"]) == 2 and len(sockets["companion"]) == 1, sockets
    assert all(s.drops == 0 for ss in sockets.values() for s in ss), sockets
    # a transparent router: the SITL received only the companion's packets and, at most,
    # MAVProxy's start-up HEARTBEAT (sent whatever --heartbeat-rate says); no stream request
    sitl_sources = {k[:2] for k in sitl.counts}
    assert sitl_sources <= {(1, 1), (2, 1), (1, 191), (MAVPROXY_SYSID, 230)}, sitl_sources
    assert not [k for k in sitl.counts | router.counts if k[2] == "REQUEST_DATA_STREAM"]
    for kind in ("HEARTBEAT", "TIMESYNC", "COMMAND_LONG"):  # the companion's, forwarded
        assert sitl.counts[(1, 191, kind)] >= 1, (kind, sitl.counts)
    for key, n in sitl.counts.items():  # ... every one of them logged by MAVProxy
        assert key[:2] != (1, 191) or router.counts[key] >= n, (key, n, router.counts[key])
    # the tanker datalink (system 2) crossed the router and fed every estimate
    for kind in ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED"):
        assert router.counts[(2, 1, kind)] >= 10, (kind, router.counts)
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    # the first frame starts the EKF; P_BR of every later one needs the tanker's state
    no_pbr = [r["index"] for r in records[1:] if r.get("P_BR") is None]
    assert not no_pbr, no_pbr
    # images: every chunk of every frame crossed the router. The SITL is stopped by SIGINT
    # while it runs, so its last frame may be cut short on the wire (it logs a packet before
    # sending it): that one is left out.
    sent = [i.image_index for i in sitl.images]
    assert [i.image_index for i in router.images] in (sent, sent[:-1]), sent[-3:]
    for rx, tx in zip(router.images, sitl.images[:-1], strict=False):
        assert rx.chunks == tx.chunks == tx.packets, (rx, tx)
    # ... and the companion reassembled every one of them from the first on
    indices = [int(r["index"]) for r in records]
    assert indices == list(range(indices[0], indices[0] + len(indices))), indices
    # (the first frames go by before the companion has the autopilot's HEARTBEAT: up to
    # 1 s of simulated time, see the report on the SITL's start-up)
    assert indices[0] <= 20 and indices[-1] >= sitl.images[-2].image_index, indices[-3:]
    # lockstep: the setpoints that release the SITL's frames came back through the router,
    # none lost. Every setpoint the companion logged reached MAVProxy, and every one stamped
    # before the SITL's second-to-last frame (the SITL was still running when it was sent)
    # reached the SITL. (A setpoint is stamped with the frame's time unless the companion
    # got the frame late, after the SITL's lockstep wait had timed out and moved on: a
    # matter of CPU time on a loaded machine, not of routing, so not asserted.)
    sent_sp = {r["setpoint"]["time_boot_ms"] for r in records[:-1] if r.get("setpoint")}
    assert len(sent_sp) > 100
    assert sent_sp <= router.setpoint_stamps, sorted(sent_sp - router.setpoint_stamps)[:10]
    before_stop = {t for t in sent_sp if t <= sitl.images[-2].time_boot_ms}
    assert before_stop <= sitl.setpoint_stamps, sorted(before_stop - sitl.setpoint_stamps)[:10]
    assert sitl.setpoint_stamps <= router.setpoint_stamps  # it had no other way in
    frame_times = {i.time_boot_ms for i in sitl.images}
    assert len(sitl.setpoint_stamps & frame_times) > 100  # releases of lockstep frames


# -- the support module's own checks (fast) -------------------------------------------------
def test_router_command_rejects_bad_values_by_name(tmp_path: Path) -> None:
    cmd = mavproxy_router_command(14550, 14560, tmp_path / "r.tlog")
    assert "--master=udpout:127.0.0.1:14550" in cmd and "--out=udpin:127.0.0.1:14560" in cmd
    assert "--streamrate=-1" in cmd and "--source-system=254" in cmd
    with pytest.raises(ValueError, match="master_port = 0"):
        mavproxy_router_command(0, 14560, tmp_path / "r.tlog")
    with pytest.raises(ValueError, match="out_port = 70000"):
        mavproxy_router_command(14550, 70000, tmp_path / "r.tlog")
    with pytest.raises(ValueError, match="source_system = 255"):
        mavproxy_router_command(14550, 14560, tmp_path / "r.tlog", source_system=255)


def test_read_tlog_counts_images_and_setpoints(tmp_path: Path) -> None:
    uav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    comp = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    msgs = [
        (uav, mavlink2.MAVLink_camera_image_captured_message(
            100, 0, 0, 0, 0, 0, 0, [1.0, 0, 0, 0], 7, 1, b"")),
        (uav, mavlink2.MAVLink_data_transmission_handshake_message(0, 500, 64, 48, 2, 253, 90)),
        (uav, mavlink2.MAVLink_encapsulated_data_message(0, bytes(253))),
        (uav, mavlink2.MAVLink_encapsulated_data_message(1, bytes(253))),
        (comp, mavlink2.MAVLink_set_position_target_local_ned_message(
            100, 1, 1, 1, 3072, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
    ]  # fmt: skip
    data = b"".join(struct.pack(">Q", 10 * i) + m.pack(mav) for i, (mav, m) in enumerate(msgs))
    path = tmp_path / "t.tlog"
    path.write_bytes(data + data[:20])  # and a record cut short at the end
    content = read_tlog(path)
    assert content.counts[(1, 1, "ENCAPSULATED_DATA")] == 2
    assert len(content.images) == 1
    image = content.images[0]
    assert (image.image_index, image.time_boot_ms, image.packets, image.chunks) == (7, 100, 2, 2)
    assert content.setpoint_stamps == {100}
    path.write_bytes(data[:8] + b"\x00" + data[9:])
    with pytest.raises(ValueError, match="0x00 is no MAVLink start marker"):
        read_tlog(path)


def test_process_group_stops_everything_and_names_bad_names(tmp_path: Path) -> None:
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    with ProcessGroup(tmp_path, stop_timeout_s=5.0) as group:
        proc = group.start("a", sleeper)
        with pytest.raises(ValueError, match="name = 'a': already started"):
            group.start("a", sleeper)
        with pytest.raises(ValueError, match="name = 'b': no such process"):
            group.pid("b")
        assert group.pid("a") == proc.pid and group.exited() is None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # ours, not the child's
            s.bind(("127.0.0.1", 0))
            s.sendto(b"x" * 100, s.getsockname())
            mine = [u for u in udp_sockets(os.getpid()) if u.port == s.getsockname()[1]]
            assert len(mine) == 1 and mine[0].rx_queue_bytes > 0 and mine[0].drops == 0
        assert udp_sockets(proc.pid) == []
        assert wait_until(lambda: False, group, 0.3, period_s=0.05) == "time limit"
    assert proc.poll() is not None and group.return_codes["a"] == -signal.SIGTERM
