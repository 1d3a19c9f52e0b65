"""The companion's TOML config: the example parses, every bad entry names key and value."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

import companion
from companion.config import (
    DEFAULT_RATES_HZ,
    ConfigError,
    FrameUrl,
    LinkUrl,
    load_config,
    parse_config,
    parse_frame_url,
    parse_link_url,
)

EXAMPLE = Path(companion.__file__).parent / "example.toml"


def test_example_config_parses() -> None:
    cfg = load_config(EXAMPLE)
    assert cfg.link.url == "udpin:0.0.0.0:14550"
    assert cfg.link.link_url == LinkUrl("udpin", "0.0.0.0", 14550)
    assert cfg.link.allow_sysids == (2,)
    assert dict(cfg.link.rates) == DEFAULT_RATES_HZ
    assert cfg.frames.url == "mavlink:"
    assert (cfg.refuel.matcher, cfg.refuel.pose) == ("mnp", "lhm")
    assert cfg.camera.focal_px == pytest.approx(320.0 / math.tan(math.radians(35.0)))
    assert cfg.guidance.window_m == (0.5, 0.5, 0.5)


def test_empty_config_gives_defaults() -> None:
    cfg = parse_config("")
    assert cfg.link.sysid == 0 and cfg.link.watchdog_s == 5.0
    assert cfg.camera.mount_euler_deg == (0.0, 25.0, 0.0)


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ('[link]\nurl = "udpx:1"', "link.url = 'udpx:1': unknown scheme 'udpx'"),
        ('[link]\nurl = "udpout:host:0"', "link.url = 'udpout:host:0': port must be in 1..65535"),
        ('[link]\nurl = "tcp:host"', "link.url = 'tcp:host': expected tcp:HOST:PORT"),
        ('[link]\nurl = "serial:/dev/ttyS0:fast"', "link.url = 'serial:/dev/ttyS0:fast': baud"),
        ('[link]\nurl = "serial:ttyS0:57600"', "expected serial:/dev/ttyX:BAUD"),
        ("[link]\nsysid = 255", "link.sysid = 255: must be 1..254"),
        ("[link]\nallow_sysids = [2, 0]", "link.allow_sysids[1] = 0: must be a system id"),
        ('[link]\nwatchdog_s = "5"', "link.watchdog_s = '5': must be a number"),
        ("[link]\nwatchdog_s = -1.0", "link.watchdog_s = -1.0: must be > 0"),
        ("[link]\nwatchdog_s = nan", "link.watchdog_s = nan: must be a number"),
        ("[link]\nrate_retry_s = inf", "link.rate_retry_s = inf: must be finite"),
        ("[link]\nrate_retries = 1.5", "link.rate_retries = 1.5: not an int"),
        ("[link]\nbogus = 1", "link.bogus = 1: unknown key"),
        ("[link.rates]\nATTITUDE = 0.0", "link.rates.ATTITUDE = 0.0: must be > 0"),
        ("[link.rates]\nNOT_A_MESSAGE = 5.0", "link.rates.NOT_A_MESSAGE = 5.0: unknown MAVLink"),
        ('[link]\nsigning_key_file = "/no/such.key"', "link.signing_key_file = '/no/such.key'"),
        ("[nonsense]\nx = 1", "nonsense = {'x': 1}: unknown key"),
        ('[frames]\nurl = "ftp://cam"', "frames.url = 'ftp://cam': unknown scheme 'ftp'"),
        ('[frames]\nurl = "v4l2:video0"', "frames.url = 'v4l2:video0': expected v4l2:/dev/videoN"),
        ('[frames]\nurl = "mavlink:x"', "frames.url = 'mavlink:x': mavlink: takes no argument"),
        ("[frames]\nqueue = 0", "frames.queue = 0: must be 1..100"),
        ('[refuel]\nmatcher = "sift"', 'refuel.matcher = \'sift\': "mnp" | "mcd"'),
        ('[refuel]\npose = "epnp"', 'refuel.pose = \'epnp\': "lhm" | "glsdc"'),
        ("[guidance]\nwindow_m = [0.5, 0.5]", "guidance.window_m = [0.5, 0.5]: must have 3"),
        ("[guidance]\nt_f_s = 0.0", "guidance.t_f_s = 0.0: must be > 0"),
        ("[camera]\nhfov_deg = 200.0", "camera.hfov_deg = 200.0: must be in (0, 180)"),
        ("[camera]\nwidth = 0", "camera.width = 0: must be 1..16384"),
        ("[camera]\nmount_position_u_m = [1, 2, 'x']", "camera.mount_position_u_m[2] = 'x'"),
    ],
)
def test_bad_entries_name_key_and_value(toml: str, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(toml)
    assert message in str(info.value)


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_config("[link\nurl = 1")
    with pytest.raises(ConfigError, match="missing.toml"):
        load_config(tmp_path / "missing.toml")


def test_url_grammars() -> None:
    s = parse_link_url("serial:/dev/ttyUSB0:921600")
    assert s == LinkUrl("serial", "/dev/ttyUSB0", 0, 921600) and s.device == "/dev/ttyUSB0"
    assert parse_link_url("tcp:10.0.0.2:5760").device == "tcp:10.0.0.2:5760"
    assert parse_link_url("udpin:127.0.0.1:0").port == 0  # ephemeral, udpin only
    assert parse_frame_url("rtsp://cam/stream") == FrameUrl("stream", "rtsp://cam/stream")
    assert parse_frame_url("file:/tmp/a.mp4") == FrameUrl("file", "/tmp/a.mp4")
    assert parse_frame_url("v4l2:/dev/video0") == FrameUrl("v4l2", "/dev/video0")
    with pytest.raises(ConfigError, match="frames.url = 'http:/x'"):
        parse_frame_url("http:/x")
