"""Faults through the whole loop: a real SITL process, a real companion process, real UDP,
and a fault-injecting man in the middle between them (:mod:`mavlink_proxy`).

One closed-loop run (module fixture, signing on in the companion, the proxy re-signing the
SITL's traffic) carries a schedule of faults in simulated time::

    4-6 s   corrupt JPEGs (valid CRC and signature)   7-9 s   truncated frames
    10-12 s NaN/inf telemetry (UAV and tanker)         13-14 s foreign-sysid commands
    15-16 s unsigned / forged packets                  17-25 s blank frames (no corners)
    27 s    link loss: nothing either way for at least 10 s wall; it ends on a frame
            announcement between two of the companion's reconnects (every 5 s), so the
            first thing the companion hears again is a frame, sent to its live socket

then one probe of each injected kind (its rate-limited log line carries the exact count of
the ones before), and flies on until the companion has broken away and retried. Each test
below asserts one part of "none of them crashes the companion or produces a setpoint
outside the envelope" from the run's records: the proxy's (every setpoint on the wire),
the frame log, the companion's log lines, the SITL's truth log.

After the loss the companion's EKF has coasted 4 s without telemetry. Two bugs this run
found (fixed; the last test guards them): the breakaway started its path at the stale
estimate that caused it (setpoints 5-8 m ahead of and above the UAV), and the coasted
filter diverged on its first fixes (P_BR 20-50 m off vertically with a small sigma); in
about half the runs the SITL's guided law then departed controlled flight. The companion
now restarts its EKF after a telemetry gap and starts a breakaway for a distrusted
estimate at the first trusted one. The last test asserts that no setpoint is sent from an
estimate the companion itself distrusts (sigma above ``max_sigma_m``) and that no trusted
estimate is more than 2 m off.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import re
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from loop_harness import LoopRun, run_through_proxy
from mavlink_proxy import FOREIGN_CMD_SYSID, FOREIGN_TLM_SYSID, NAN_TYPES, FaultPlan, Window

from companion.config import DEFAULT_RATES_HZ, GuidanceSection
from companion.envelope import kc135_keep_out
from vision.geometry import rotation_from_euler

pytestmark = pytest.mark.timeout(240)

KEY = bytes(range(7, 39))
PLAN = FaultPlan(
    corrupt=Window(4.0, 6.0),
    truncate=Window(7.0, 9.0),
    nan=Window(10.0, 12.0),
    foreign=Window(13.0, 14.0),
    unsigned=Window(15.0, 16.0),
    blank=Window(17.0, 25.0),
    silence_at_s=27.0,
    silence_s=10.0,
    probe_after_s=1.0,
)
LIMITS = GuidanceSection()  # the demo config leaves the envelope at its defaults
RETRY_FRAMES = 10  # frames of the retried pre-contact to fly before stopping
SIM_AFTER_LOSS_S = 20.0  # ... or this long after the link came back, whichever first
SUPPRESSED = re.compile(r"\(\+(\d+) similar suppressed\)")


def _after_loss(run: LoopRun) -> list[dict[str, Any]]:
    end = run.proxy.silence_end
    if end is None:
        return []
    return [r for r in run.frames if (r.get("stamp_ns") or 0) >= end[1] * 1_000_000]


def _done(run: LoopRun) -> bool:
    after = _after_loss(run)
    if not after or not run.proxy.probed:
        return False
    phases = [r.get("phase") for r in after]
    if "breakaway" in phases:
        retried = phases[phases.index("breakaway") :].count("pre_contact")
        if retried >= RETRY_FRAMES:
            return True
    span_s = (int(after[-1]["stamp_ns"]) - int(after[0]["stamp_ns"])) * 1e-9
    return span_s >= SIM_AFTER_LOSS_S


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> LoopRun:
    """The run; its folder is kept where ``$LOOP_FAULTS_OUT`` says, if set."""
    keep = os.environ.get("LOOP_FAULTS_OUT")
    out = Path(keep) if keep else tmp_path_factory.mktemp("loop_faults")
    out.mkdir(parents=True, exist_ok=True)
    return run_through_proxy(out, PLAN, _done, key=KEY, time_limit_s=150.0)


# -- helpers -----------------------------------------------------------------------------------
def _wall(line: dict[str, str]) -> float:
    ts = datetime.datetime.strptime(line["ts"], "%Y-%m-%dT%H:%M:%S.%fZ")
    return ts.replace(tzinfo=datetime.UTC).timestamp()


def _lines(run: LoopRun, text: str) -> list[dict[str, str]]:
    return [ln for ln in run.log_lines() if text in ln.get("msg", "")]


def _logged_count(run: LoopRun, text: str) -> int:
    """Events behind the rate-limited lines containing ``text``: each line is one, plus
    the ``(+N similar suppressed)`` it reports."""
    total = 0
    for ln in _lines(run, text):
        m = SUPPRESSED.search(ln["msg"])
        total += 1 + (int(m.group(1)) if m else 0)
    return total


def _in_window(r: dict[str, Any], w: Window) -> bool:
    return (r.get("stamp_ns") or -1) * 1e-9 in w


def _rx_to_wall(run: LoopRun, rx_ns: int) -> float:
    """A frame's local receive time (monotonic ns) as wall time, through the frame log's
    first record and the companion's ``first frame received`` line."""
    first = next(r for r in run.frames if "rx_ns" in r)
    line = _lines(run, "first frame received")[0]
    return _wall(line) + (rx_ns - int(first["rx_ns"])) * 1e-9


def _estimate_breakaways(run: LoopRun, t0: float, t1: float) -> list[str]:
    """Breakaways logged between wall times ``t0`` and ``t1`` for an estimate cause."""
    causes = ("estimate_loss", "covariance_divergence", "innovation_divergence")
    return [
        ln["msg"]
        for ln in _lines(run, "-> breakaway [")
        if t0 - 0.5 <= _wall(ln) <= t1 + 0.5 and any(c in ln["msg"] for c in causes)
    ]


def _last_stats(run: LoopRun) -> dict[str, str]:
    stats = [ln for ln in run.log_lines() if ln.get("event") == "stats"]
    assert stats, "no stats line in the companion log"
    return stats[-1]


def _truth(out: Path, source: str) -> tuple[np.ndarray, list[dict[str, Any]]]:
    times, states = [], []
    with (out / "truth.jsonl").open(encoding="utf-8") as f:
        for line in f:
            if f'"source": "{source}"' not in line[:60]:
                continue
            r = json.loads(line)
            times.append(r["t_s"])
            states.append(r["state"])
    return np.array(times), states


# -- the process -------------------------------------------------------------------------------
def test_companion_survives_every_fault_and_stops_cleanly(run: LoopRun) -> None:
    log = run.companion_log()
    assert run.stop_reason == "done", (run.stop_reason, log[-3000:])
    assert run.companion_alive_at_end
    assert run.companion_rc == 0 and run.companion_stop_s is not None
    assert run.companion_stop_s < 10.0  # SIGTERM honoured, not killed
    assert "Traceback" not in log and "crashed" not in log
    assert _lines(run, "stopping; closing the frame source and the link")
    # every planned fault happened on the wire
    kinds = Counter(f.kind for f in run.proxy.faults)
    for kind in ("corrupt_header", "corrupt_scan", "drop_chunk", "drop_tail", "cut_packet",
                 "nan", "foreign", "unsigned", "blank", "silence", "probe_foreign",
                 "probe_unsigned", "probe_nan"):  # fmt: skip
        assert kinds[kind] >= 1, (kind, kinds)
    assert run.proxy.errors == []
    # no frame's processing raised; no frame failed but the ones before the estimate
    stats = _last_stats(run)
    assert stats["hook_failures"] == "0", stats
    errors = [r["error"] for r in run.frames if "error" in r]
    assert all(e.startswith("waiting for") for e in errors), Counter(errors)
    assert len(run.frames) >= 250


# -- the envelope ------------------------------------------------------------------------------
def test_every_setpoint_on_the_wire_is_inside_the_envelope(run: LoopRun) -> None:
    sps = run.proxy.setpoints
    assert len(sps) >= 250
    t_truth, tanker = _truth(run.out, "tanker")
    keep_out = kc135_keep_out()
    worst = {"speed": 0.0, "accel": 0.0, "range": 0.0}
    for sp in sps:
        p, v, a = (np.array(x, dtype=np.float64) for x in (sp.position, sp.velocity,
                                                            sp.acceleration))  # fmt: skip
        assert sp.type_mask == 3072, sp
        assert np.all(np.isfinite(np.concatenate([p, v, a]))), sp
        k = int(np.clip(np.searchsorted(t_truth, sp.time_boot_ms / 1000.0), 0, len(tanker) - 1))
        tk = tanker[k]
        R_e_t = rotation_from_euler(tk["psi_rad"], tk["theta_rad"], tk["phi_rad"])
        offset_t = R_e_t.T @ (p - np.array(tk["position_ned_m"]))
        rel_v = np.linalg.norm(v - np.array(tk["velocity_ned_mps"]))
        assert not keep_out.contains(offset_t)[0], (sp, offset_t)
        worst["speed"] = max(worst["speed"], float(rel_v))
        worst["accel"] = max(worst["accel"], float(np.linalg.norm(a)))
        worst["range"] = max(worst["range"], float(np.linalg.norm(offset_t)))
    # limits of companion.envelope; speed and range against the *true* tanker, whose
    # broadcast the companion smooths: 0.5 m/s and 2 m of estimation slack
    assert worst["accel"] <= LIMITS.max_accel_mps2 + 1e-4, worst
    assert worst["speed"] <= LIMITS.max_rel_speed_mps + 0.5, worst
    assert worst["range"] <= LIMITS.max_range_m + 2.0, worst
    # the frame log says the same setpoints were sent, and counts its corrections
    logged = [r["setpoint"] for r in run.frames if r.get("setpoint")]
    wire_ms = Counter(sp.time_boot_ms for sp in sps)
    missing = [s["time_boot_ms"] for s in logged if wire_ms[s["time_boot_ms"]] == 0]
    assert len(missing) <= 1, missing  # the last one may be in flight at the stop
    limit_kinds = {"acceleration", "speed", "range", "step", "keep_out"}
    corrected = sum(1 for s in logged if limit_kinds & set(s["corrections"]))
    assert logged[-1]["violations"] == corrected


# -- link loss ---------------------------------------------------------------------------------
def test_link_loss_breaks_away_reconnects_and_resumes(run: LoopRun) -> None:
    p = run.proxy
    assert p.silence_start is not None and p.silence_end is not None
    t0, t1 = p.silence_start[0], p.silence_end[0]
    assert t1 - t0 >= 10.0
    # the companion saw the loss, reopened its socket (a new source port at the proxy)
    # and, when the autopilot came back, asked for its telemetry rates again
    lost = _lines(run, "no heartbeat from autopilot 1")
    assert any(t0 < _wall(ln) < t1 for ln in lost), lost
    reconnects = [ln for ln in _lines(run, "reconnecting (reconnect #") if t0 < _wall(ln) < t1]
    assert len(reconnects) >= 2, reconnects  # every 5 s while silent
    assert any(t0 < t < t1 for t, _ in p.companion_addrs)
    back = [ln for ln in _lines(run, "heartbeat acquired; requesting") if _wall(ln) > t1]
    assert back, "no heartbeat re-acquired after the loss"
    # SET_MESSAGE_INTERVAL (511) for each default rate, after the link came back
    assert p.to_sitl_after_silence["COMMAND_LONG/511"] >= len(DEFAULT_RATES_HZ)
    # nothing of the silent stretch reached the companion
    s0, s1 = p.silence_start[1], p.silence_end[1]
    assert not [r for r in run.frames if s0 < (r.get("stamp_ns") or 0) / 1e6 < s1]
    # the first frame after it: link down -> breakaway, as designed
    after = _after_loss(run)
    assert after[0]["phase"] == "breakaway", after[0]
    breakaways = [ln for ln in _lines(run, "-> breakaway [") if _wall(ln) > t1]
    assert breakaways and "link_loss" in breakaways[0]["msg"], breakaways
    # setpoints resumed at once (the retry into pre-contact: the expected failure below)
    with_sp = [r for r in after if r.get("setpoint")]
    assert any(r.get("setpoint") for r in after[:3]), after[:3]
    assert len(with_sp) >= 0.8 * len(after) and len(with_sp) >= 50
    assert p.to_sitl_after_silence["SET_POSITION_TARGET_LOCAL_NED"] >= len(with_sp) - 1


# -- frames ------------------------------------------------------------------------------------
def test_corrupt_frames_are_dropped_logged_and_counted(run: LoopRun) -> None:
    p = run.proxy
    header = p.images("corrupt_header")
    scan = sorted(set(p.images("corrupt_scan")))
    assert len(header) >= 5 and len(scan) >= 5
    seen = {r["index"]: r for r in run.frames}
    # a JPEG with a destroyed header never becomes a frame ...
    assert not set(header) & set(seen), sorted(set(header) & set(seen))
    lines = _lines(run, "does not decode")
    named = {int(m.group(1)) for ln in lines if (m := re.search(r"image (\d+) ", ln["msg"]))}
    assert named and named <= set(header) | set(scan), (named, header)
    # ... and is counted (frames_dropped of the stats line: decode failures and stale)
    assert int(_last_stats(run)["frames_dropped"]) >= len(header)
    # scrambled scan data decodes to a garbage image: processed, flagged, never raised
    for k in scan:
        if k in seen:
            assert "error" not in seen[k] and "phase" in seen[k], seen[k]


def test_truncated_frames_are_dropped_and_logged(run: LoopRun) -> None:
    p = run.proxy
    cut = p.images("drop_chunk") + p.images("drop_tail") + p.images("cut_packet")
    assert len(cut) >= 10
    seen = {r["index"] for r in run.frames}
    assert not set(cut) & seen, sorted(set(cut) & seen)
    incomplete = _lines(run, "image_rx: frame dropped (incomplete)")
    assert incomplete and re.search(r"chunks missing \[\d+", incomplete[0]["msg"])
    first = min(p.images("drop_chunk"))
    assert f"image {first}:" in incomplete[0]["msg"], (first, incomplete[0])
    assert _lines(run, "link: truncated packet (")
    assert int(_last_stats(run)["bad_data"]) >= len(p.images("cut_packet"))


def test_blank_frames_give_no_corners_and_the_loop_flies_on(run: LoopRun) -> None:
    w = PLAN.blank
    assert w is not None
    blank = set(run.proxy.images("blank"))
    assert len(blank) >= 60
    recs = [r for r in run.frames if r["index"] in blank]
    assert len(recs) >= 0.9 * len(blank)
    for r in recs:
        assert r["corners"]["n"] < 6 and r["matches"]["valid"] is False, r["corners"]
    assert _lines(run, "no corners in the frame")
    # no MV for many frames: the EKF carries on with GPS/INS, setpoints go on, no breakaway
    assert sum(1 for r in recs if r.get("setpoint")) >= 0.9 * len(recs)
    assert max(r["ekf"]["sigma_m"] for r in recs) <= LIMITS.max_sigma_m
    t0, t1 = min(r["rx_ns"] for r in recs), max(r["rx_ns"] for r in recs)
    assert not _estimate_breakaways(run, _rx_to_wall(run, t0), _rx_to_wall(run, t1))


# -- telemetry ---------------------------------------------------------------------------------
def test_nan_telemetry_is_rejected_logged_and_counted(run: LoopRun) -> None:
    w = PLAN.nan
    assert w is not None
    applied = Counter(f.detail.split(" ")[0] for f in run.proxy.faults if "nan" in f.kind)
    for kind in NAN_TYPES:
        assert applied[kind] >= 10, applied
        # one line per type at most every 5 s, counting the rest: all of them counted
        assert _logged_count(run, f"link: {kind} from system") == applied[kind], kind
    assert int(_last_stats(run)["nonfinite"]) >= sum(applied[k] for k in NAN_TYPES)
    tanker = [f for f in run.proxy.faults if f.kind == "nan" and f.detail.endswith(" 2")]
    assert len(tanker) >= 10  # the tanker's datalink too
    recs = [r for r in run.frames if _in_window(r, w)]
    assert len(recs) >= 15
    for r in recs:  # nothing non-finite reached the filter, the tanker track or guidance
        e = r["ekf"]
        for v in [*e["x"], *e["p_tanker_e"], *r["P_BR"]]:
            assert v is not None and math.isfinite(v), r
    assert sum(1 for r in recs if r.get("setpoint")) >= 0.9 * len(recs)


def test_commands_from_a_foreign_system_are_ignored(run: LoopRun) -> None:
    w = PLAN.foreign
    assert w is not None
    sent = Counter(f.detail.split(" from ")[1] for f in run.proxy.faults
                   if f.kind in ("foreign", "probe_foreign"))  # fmt: skip
    for sysid in (FOREIGN_CMD_SYSID, FOREIGN_TLM_SYSID):
        assert sent[str(sysid)] >= 30
        assert _logged_count(run, f"from system {sysid} (listening to [1, 2])") == sent[str(sysid)]
    assert int(_last_stats(run)["dropped_foreign"]) >= sum(sent.values())
    assert _lines(run, f"dropped COMMAND_LONG from system {FOREIGN_CMD_SYSID}")
    # the autopilot stays system 1; the spoofed attitude (roll 1.2 rad) never got in
    learned = _lines(run, "link: autopilot is system")
    assert [ln["msg"].split("system ")[1][:2] for ln in learned] == ["1;"], learned
    recs = [r for r in run.frames if _in_window(r, w)]
    assert len(recs) >= 8
    assert max(abs(r["ekf"]["x"][8]) for r in recs) < 0.3  # phi, rad
    # and nothing of theirs changed the phase (a heartbeat late by a CPU stall may)
    t0 = min(f.wall_s for f in run.proxy.faults if f.kind == "foreign")
    t1 = max(f.wall_s for f in run.proxy.faults if f.kind == "foreign")
    changes = [ln["msg"] for ln in _lines(run, "refuel: phase ") if t0 <= _wall(ln) <= t1 + 0.5]
    assert all("-> breakaway [link_loss]:" in m for m in changes), changes


def test_unsigned_and_forged_packets_are_refused_and_counted(run: LoopRun) -> None:
    w = PLAN.unsigned
    assert w is not None
    p = run.proxy
    sent = p.count("unsigned") + p.count("probe_unsigned")
    assert sent >= 30
    assert _logged_count(run, "refused an unsigned or badly signed packet") == sent
    assert int(_last_stats(run)["refused_unsigned"]) == sent  # the totals at shutdown
    # the companion signs everything it sends, with the key
    assert p.companion_unsigned == 0 and p.companion_bad == 0
    assert p.companion_signed_ok >= 300
    # the spoofed attitude (roll 1.0 rad) never got in, and the forged heartbeat (wrong
    # key, timestamps a day ahead) did not lock the autopilot's genuine stream out: no
    # link trouble outside the planned silence
    recs = [r for r in run.frames if _in_window(r, w)]
    assert len(recs) >= 8
    assert max(abs(r["ekf"]["x"][8]) for r in recs) < 0.3
    # (a locked-out stream is refused whole: the counts above would not match, and the
    # link would reconnect after 5 s without a genuine packet)
    assert p.silence_start is not None
    t_loss = p.silence_start[0]
    ready = _wall(_lines(run, "autopilot link up; ready")[0])
    early = [ln for ln in _lines(run, "reconnecting") if ready < _wall(ln) < t_loss]
    assert not early, early


def test_no_setpoint_from_a_distrusted_estimate_after_the_loss(run: LoopRun) -> None:
    after = _after_loss(run)
    assert len(after) >= 50
    # the companion's own threshold: a P_BR sigma above max_sigma_m is a breakaway cause
    distrusted = [r["index"] for r in after
                  if r.get("setpoint") and r["ekf"]["sigma_m"] > LIMITS.max_sigma_m]  # fmt: skip
    assert not distrusted, f"setpoints sent from a distrusted estimate: frames {distrusted}"
    truth = {}
    with (run.out / "truth.jsonl").open(encoding="utf-8") as f:
        for line in f:
            if '"source": "frame"' in line[:60]:
                r = json.loads(line)
                truth[int(r["time_boot_ms"])] = r["P_BR_m"]
    trusted = [r for r in after if r.get("P_BR") and r["ekf"]["sigma_m"] <= LIMITS.max_sigma_m]
    errors = [
        float(np.max(np.abs(np.subtract(r["P_BR"], truth[round(r["stamp_ns"] / 1e6)]))))
        for r in trusted
        if round(r["stamp_ns"] / 1e6) in truth
    ]
    assert len(errors) >= 0.9 * len(after)
    assert max(errors) < 2.0, f"trusted P_BR off by up to {max(errors):.1f} m after the loss"
