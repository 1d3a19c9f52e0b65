"""The ``sitl run`` command (``python -m sitl.cli``) as a real subprocess."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink import mavutil

from sitl.cli import main
from sitl.tlog import read_truth

pytestmark = pytest.mark.timeout(60)

PROGRESS = re.compile(
    r"t +(\d+\.\d\d) s \| x +\d+\.\d\d real time \| range +(-|\d+\.\d) +m \| "
    r"frames +(\d+) \| setpoints +(\d+) \| timeouts (\d+)"
)


def _sitl(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run ``python -m sitl.cli``; output decoded without newline translation (the
    progress display's carriage returns are kept)."""
    p = subprocess.run(
        [sys.executable, "-m", "sitl.cli", *args], cwd=cwd, capture_output=True, timeout=50
    )
    return subprocess.CompletedProcess(
        p.args, p.returncode, p.stdout.decode("utf-8"), p.stderr.decode("utf-8")
    )


def test_run_shows_a_progress_line_and_records(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    p = _sitl(
        "run", "--scenario", "refuel", "--duration", "1", "--speed", "0", "--port", "0",
        "--out", str(out), cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    # The progress display is one line rewritten in place with carriage returns.
    display = [s for s in p.stderr.split("\r")[1:] if PROGRESS.match(s)]
    assert display, p.stderr
    assert "sitl: done:" in p.stderr and "scenario 'refuel'" in p.stderr
    done = PROGRESS.search(p.stderr.split("sitl: done:")[1])
    assert done is not None, p.stderr
    t, rng, frames, setpoints, timeouts = done.groups()
    assert (float(t), int(frames), int(setpoints), int(timeouts)) == (1.0, 10, 0, 0)
    assert 50.0 < float(rng) < 52.0
    log = mavutil.mavlink_connection(str(out / "run.tlog"), dialect="common")
    n = 0
    while log.recv_match(type="CAMERA_IMAGE_CAPTURED") is not None:
        n += 1
    assert n == 10
    assert sum(r["source"] == "frame" for r in read_truth(out / "truth.jsonl")) == 10


def test_collision_run_has_no_range_and_quiet_has_no_display(tmp_path: Path) -> None:
    p = _sitl(
        "run", "--scenario", "collision", "--duration", "0.5", "--speed", "0", "--port", "0",
        "--out", str(tmp_path / "c"), "--quiet", "--video", cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr
    done = PROGRESS.search(p.stderr.split("sitl: done:")[1])
    assert done is not None and done.group(2) == "-" and done.group(3) == "5"
    assert (tmp_path / "c" / "video.avi").stat().st_size > 0


def test_bad_scenario_file_names_key_and_value_and_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[camera]\nrate_hz = -1.0\n', encoding="utf-8")
    p = _sitl("run", "--scenario", str(bad), "--port", "0", cwd=tmp_path)
    assert p.returncode == 2
    assert "camera.rate_hz" in p.stderr and "-1.0" in p.stderr
    assert not (tmp_path / "sitl-out").exists()


def test_bad_inputs_exit_2_in_process(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "typo.toml"
    bad.write_text('name = "typo"\n[atmosphere]\nturbulance = "light"\n', encoding="utf-8")
    assert main(["run", "--scenario", str(bad)]) == 2
    assert "atmosphere.turbulance" in capsys.readouterr().err
    assert main(["run", "--scenario", "no_such_scenario"]) == 2
    assert "no_such_scenario" in capsys.readouterr().err
    assert main(["run", "--scenario", "refuel", "--speed", "-2", "--port", "0"]) == 2
    assert "speed = -2.0" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("not a directory", encoding="utf-8")
    out = blocker / "rec"
    assert main(["run", "--scenario", "collision", "--port", "0", "--out", str(out)]) == 2
    assert str(blocker) in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # argparse: a malformed --remote
        main(["run", "--scenario", "refuel", "--remote", "nowhere"])
    assert e.value.code == 2
    assert "--remote = 'nowhere'" in capsys.readouterr().err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_run_stops_on_sigint_and_sigterm_even_with_sigint_ignored(
    tmp_path: Path, sig: signal.Signals
) -> None:
    """A shell's background job starts with SIGINT ignored (and Python then leaves it so):
    the run still stops on SIGINT or SIGTERM, closing its recorders (exit 130)."""
    out = tmp_path / "rec"

    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    cmd = [sys.executable, "-m", "sitl.cli", "run", "--scenario", "refuel", "--duration",
           "600", "--port", "0", "--out", str(out), "--quiet"]  # fmt: skip
    p = subprocess.Popen(
        cmd, cwd=tmp_path, stderr=subprocess.PIPE, text=True, preexec_fn=ignore_sigint
    )
    try:
        deadline = time.monotonic() + 30.0
        while not (out / "truth.jsonl").exists() or (out / "truth.jsonl").stat().st_size == 0:
            assert time.monotonic() < deadline and p.poll() is None, "the run did not start"
            time.sleep(0.1)
        time.sleep(0.5)
        p.send_signal(sig)
        _, err = p.communicate(timeout=15)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "sitl: interrupted" in err
    truth = read_truth(out / "truth.jsonl")  # complete lines: the recorder was closed
    assert truth and truth[0]["source"] == "run"
