"""``python -m companion.bench latency``: a recording replayed to a real ``companion run``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.bench import BenchError, companion_config, latency_figures
from companion.demo import write_inputs

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s SITL run of the refuel scenario (no companion), with the demo's config."""
    run = tmp_path_factory.mktemp("recording")
    subprocess.run(
        [sys.executable, "-m", "sitl.cli", "run", "--scenario", "refuel", "--speed", "0",
         "--duration", "3", "--out", str(run), "--port", "0", "--quiet"],
        cwd=ROOT, check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    write_inputs(run, 0, "light", 3.0, 14550)
    return run


def _bench(run: Path, out: Path, *extra: str) -> tuple[int, dict[str, object]]:
    r = subprocess.run(
        [sys.executable, "-m", "companion.bench", "latency", str(run), "--out", str(out),
         "--frames", "24", "--wait", "0.3", "--json", str(out / "r.json"), *extra],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert "latency p50" in r.stdout, (r.stdout, r.stderr)
    return r.returncode, json.loads((out / "r.json").read_text())


@pytest.mark.timeout(240)
def test_replay_measures_latency_and_repeats_the_same_setpoints(
    recording: Path, tmp_path: Path
) -> None:
    rc, a = _bench(recording, tmp_path / "a")
    assert rc == 0
    rep = a["replay"]
    assert isinstance(rep, dict) and rep["frames"] == 24 and rep["packets"] > 24 * 100
    assert 0 < rep["setpoints"] <= 24
    lat = a["latency_ms"]
    assert isinstance(lat, dict) and 0 < lat["p50"] <= lat["p99"] < 1000
    stages = a["stages_ms"]
    assert isinstance(stages, dict) and 0 < stages["decode"] < stages["rx_sent"]
    assert a["latency_over_decode"] == pytest.approx(lat["p50"] / stages["decode"])
    # the same recording gives the same commands; another LQR weight other ones
    rc, b = _bench(recording, tmp_path / "b")
    assert rc == 0 and b["replay"]["setpoints_sha256"] == rep["setpoints_sha256"]  # type: ignore[index]
    other = tmp_path / "other.toml"
    text = (recording / "companion.toml").read_text()
    other.write_text(text.replace("[guidance]\n", "[guidance]\nlqr_r = 30.0\n"))
    rc, c = _bench(recording, tmp_path / "c", "--config", str(other))
    assert rc == 0 and c["replay"]["setpoints_sha256"] != rep["setpoints_sha256"]  # type: ignore[index]


def test_bad_inputs_are_named(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "companion.bench", "latency", str(tmp_path / "none")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "none/run.tlog: not found" in r.stderr
    cfg = tmp_path / "c.toml"
    cfg.write_text('[frames]\nurl = "mavlink:"\n')
    with pytest.raises(BenchError, match="expected one \\[link\\] url line"):
        companion_config(cfg, 1234)
    cfg.write_text('[link]\nurl = "udpin:0.0.0.0:14550"\n')
    assert 'url = "udpout:127.0.0.1:1234"' in companion_config(cfg, 1234)


def test_latency_figures_from_frame_records() -> None:
    rows: list[dict[str, object]] = [
        {"timings_ms": {"decode": 1.0, "rx_sent": 6.0}},
        {"timings_ms": {"decode": 3.0, "rx_sent": 10.0}},
        {"timings_ms": {"decode": 9.0, "rx_hook_end": 50.0}},  # no setpoint: not counted
    ]
    f = latency_figures(rows)
    assert f["frames_logged"] == 3 and f["frames_with_setpoint"] == 2
    assert f["latency_ms"]["p50"] == 8.0 and f["stages_ms"]["decode"] == 2.0
    assert f["latency_over_decode"] == 4.0
    empty = latency_figures([])
    assert empty["latency_ms"]["p50"] is None and empty["latency_over_decode"] is None
