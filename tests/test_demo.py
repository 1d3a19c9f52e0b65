"""``companion demo``: a short closed-loop docking in lockstep through two real processes
on loopback UDP (SITL and companion), then the run folder it writes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from companion.demo import DemoError, analyse, write_inputs
from companion.plots import PlotError, Series, line_chart

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.timeout(150)
def test_short_docking_through_two_processes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--out", str(out), "--t-f", "15",
         "--hold", "3", "--time-limit", "100", "--quiet"],
        cwd=ROOT, capture_output=True, text=True, timeout=140,
    )  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    # through the phases, in order, to the hold
    phases = ["link_wait", "pre_contact", "docking", "contact", "hold"]
    assert summary["phases"][:5] == phases, (summary["phases"], r.stderr)
    assert summary["docked"] is True
    assert summary["envelope_violations"] == 0
    # the exit status follows the true window hold, scored from the truth log
    assert (r.returncode == 0) == (summary["hold_s"] >= 3.0), (r.returncode, summary)
    assert summary["latency_ms"]["p50"] is not None and summary["frames"] > 100
    decode = summary["latency_stages_ms"]["decode"]
    assert summary["latency_over_decode"] == summary["latency_ms"]["p50"] / decode
    for name in ("run.tlog", "truth.jsonl", "frames.jsonl", "companion.toml", "scenario.toml"):
        assert (out / name).stat().st_size > 0, name
    for name in summary["plots"]:
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[1] == 900 and img.std() > 5, name
    # scoring the same folder again gives the same figures
    again = analyse(out, hold_target_s=3.0)
    assert again["hold_s"] == summary["hold_s"]
    assert again["ekf_over_baseline"] == summary["ekf_over_baseline"]


def test_write_inputs_bad_values_name_them(tmp_path: Path) -> None:
    with pytest.raises(DemoError, match="turbulence = 'severe'"):
        write_inputs(tmp_path, 0, "severe", 60.0, 14550)
    with pytest.raises(DemoError, match="port = 0"):
        write_inputs(tmp_path, 0, "light", 60.0, 0)
    with pytest.raises(DemoError, match="duration_s = -1"):
        write_inputs(tmp_path, 0, "light", -1.0, 14550)
    scenario, config = write_inputs(tmp_path, 7, "moderate", 60.0, 14551)
    text = scenario.read_text()
    assert "seed = 7" in text and 'turbulence = "moderate"' in text and "duration_s = 60.0" in text
    assert 'url = "udpout:127.0.0.1:14551"' in config.read_text()


def test_demo_bad_arguments_exit_2(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--out", str(tmp_path), "--hold", "-1"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "--hold -1" in r.stderr


def test_line_chart_draws_and_rejects_bad_input() -> None:
    img = line_chart([("a", [Series("s", [0, 1, 2, 3], [0.0, 1.0, float("nan"), 3.0])])])
    assert img.shape == (260, 900, 3) and (img < 250).any()
    with pytest.raises(PlotError, match="x has 2 values, y 3"):
        line_chart([("a", [Series("s", [0, 1], [0, 1, 2])])])
    with pytest.raises(PlotError, match="at least one panel"):
        line_chart([])
