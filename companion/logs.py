"""Structured logs: one logfmt line per event on stdout, and the per-frame JSON-lines log.

Event lines (for journald, or a terminal)::

    ts=2026-12-12T17:11:47.123Z level=info logger=companion.service event=ready \
msg="autopilot link up; ready" sysid=1 url=serial:/dev/ttyTHS1:921600

One event is one line: newlines (tracebacks too) are escaped. Values with spaces, ``=``
or quotes are double-quoted with ``\\"``, ``\\\\``, ``\\n`` escapes; :func:`parse_logfmt`
reads a line back. Under journald (``$JOURNAL_STREAM`` set) each line starts with the
syslog priority ``<N>`` so that ``journalctl -p warning`` works, and ``ts=`` is left to
the journal. Fields are attached with :func:`log_event` (or ``extra=fields(...)``).

The frame log (:class:`FrameLogWriter`) writes one JSON object per processed frame
(timings, corners, matches, pose, EKF state and covariance, shadow estimate, P_BR,
setpoint, phase): numpy arrays become nested lists, numpy scalars plain numbers,
dataclasses (e.g. :class:`vision.pose_result.PoseResult`) objects, and NaN or infinity
``null`` (JSON has no NaN). Anything else is a :class:`FrameLogError` naming the key.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import re
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "FRAME_LOG_KEYS",
    "FrameLogError",
    "FrameLogWriter",
    "LogfmtFormatter",
    "configure_logging",
    "fields",
    "format_logfmt",
    "jsonable",
    "log_event",
    "parse_logfmt",
    "read_frame_log",
]

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR, "critical": logging.CRITICAL}  # fmt: skip
# syslog priorities for the journald "<N>" prefix (sd-daemon(3))
_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
             logging.CRITICAL: 2}  # fmt: skip
_BARE = re.compile(r'[^\s="\\]+')
_FIELDS_ATTR = "logfmt_fields"
_RESERVED = ("ts", "level", "logger", "event", "msg", "exc")


# -- logfmt ----------------------------------------------------------------------------------
def _value_text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float | np.floating):
        return repr(float(value))
    if isinstance(value, np.ndarray | Mapping | list | tuple):
        try:
            return json.dumps(jsonable(value, "value"), separators=(",", ":"))
        except FrameLogError:
            return str(value)
    return str(value)


def _quote(text: str) -> str:
    if text and _BARE.fullmatch(text):
        return text
    esc = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\r", "\\r")
    return f'"{esc}"'


def format_logfmt(items: Iterable[tuple[str, object]]) -> str:
    """``key=value key="quoted value"`` from ``(key, value)`` pairs (one line, no newline).

    Keys must be non-empty words (letters, digits, ``_ . -``); a bad key raises
    ``ValueError`` naming it.
    """
    out = []
    for key, value in items:
        if not key or not re.fullmatch(r"[A-Za-z0-9_.\-]+", key):
            raise ValueError(f"logfmt key {key!r}: expected letters, digits, '_', '.', '-'")
        out.append(f"{key}={_quote(_value_text(value))}")
    return " ".join(out)


_TOKEN = re.compile(r'\s*([A-Za-z0-9_.\-]+)=("(?:[^"\\]|\\.)*"|[^\s"]*)')
_UNESCAPE = {"n": "\n", "r": "\r", '"': '"', "\\": "\\"}


def parse_logfmt(line: str) -> dict[str, str]:
    """Read a :func:`format_logfmt` line back into ``{key: text}``.

    A leading journald ``<N>`` priority is skipped. A line that is not logfmt raises
    ``ValueError`` quoting it.
    """
    text = line.rstrip("\n")
    if m := re.match(r"<[0-7]>", text):
        text = text[m.end() :]
    out: dict[str, str] = {}
    pos = 0
    while pos < len(text) and text[pos:].strip():
        m = _TOKEN.match(text, pos)
        if m is None:
            raise ValueError(f"not a logfmt line at column {pos}: {line!r}")
        key, raw = m.group(1), m.group(2)
        if raw.startswith('"'):
            raw = re.sub(r"\\(.)", lambda g: _UNESCAPE.get(g.group(1), g.group(1)), raw[1:-1])
        out[key] = raw
        pos = m.end()
    if not out:
        raise ValueError(f"not a logfmt line: {line!r}")
    return out


def fields(event: str | None = None, **values: object) -> dict[str, Any]:
    """``extra=`` for a logging call: ``log.info("...", extra=fields("ready", sysid=1))``."""
    for k in values:
        if k in _RESERVED:
            raise ValueError(f"log field {k!r} is reserved ({', '.join(_RESERVED)})")
    payload: dict[str, object] = {} if event is None else {"event": event}
    payload.update(values)
    return {_FIELDS_ATTR: payload}


def log_event(logger: logging.Logger, level: int, event: str, msg: str, **values: object) -> None:
    """Log ``msg`` as event ``event`` with ``key=value`` fields ``values``."""
    if logger.isEnabledFor(level):  # the per-frame debug line costs nothing when off
        logger.log(level, "%s", msg, extra=fields(event, **values))


class LogfmtFormatter(logging.Formatter):
    """A logging formatter writing one logfmt line per record.

    Parameters
    ----------
    journald : bool
        Prefix the syslog priority ``<N>`` and leave out ``ts=`` (the journal stamps).
    """

    def __init__(self, journald: bool = False) -> None:
        super().__init__()
        self.journald = journald

    def format(self, record: logging.LogRecord) -> str:
        """The record as one logfmt line."""
        items: list[tuple[str, object]] = []
        if not self.journald:
            t = time.gmtime(record.created)
            ms = int(record.msecs)
            items.append(("ts", time.strftime("%Y-%m-%dT%H:%M:%S", t) + f".{ms:03d}Z"))
        items += [("level", record.levelname.lower()), ("logger", record.name)]
        extra: Mapping[str, object] = getattr(record, _FIELDS_ATTR, {})
        if "event" in extra:
            items.append(("event", extra["event"]))
        items.append(("msg", record.getMessage()))
        items += [(k, v) for k, v in extra.items() if k != "event"]
        if record.exc_info:
            items.append(("exc", self.formatException(record.exc_info)))
        line = format_logfmt(items)
        if self.journald:
            line = f"<{_PRIORITY.get(record.levelno, 6)}>{line}"
        return line


def configure_logging(
    level: str = "info", stream: IO[str] | None = None, journald: bool | None = None
) -> logging.Handler:
    """Send every ``companion`` (and other) log record to ``stream`` (stdout) as logfmt.

    ``journald`` defaults to whether ``$JOURNAL_STREAM`` is set (systemd connected our
    output to the journal). Replaces the root logger's handlers; returns the handler.
    """
    if level not in LEVELS:
        raise ValueError(f"log level {level!r}: expected one of {', '.join(LEVELS)}")
    if journald is None:
        journald = bool(os.environ.get("JOURNAL_STREAM"))
    handler = logging.StreamHandler(sys.stdout if stream is None else stream)
    handler.setFormatter(LogfmtFormatter(journald=journald))
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(LEVELS[level])
    logging.captureWarnings(True)
    return handler


# -- per-frame JSON lines --------------------------------------------------------------------
#: Top-level keys of a frame-log record. ``index`` and ``stamp_ns`` are required.
FRAME_LOG_KEYS = (
    "index",  # frame index (int)
    "stamp_ns",  # capture time, autopilot time, ns (int or null)
    "rx_ns",  # local monotonic receive time, ns
    "width",  # image size, pixels
    "height",
    "latency_ms",  # frame received -> processing done, ms
    "timings_ms",  # {stage: ms}
    "planned",  # the frame's prediction was made while its JPEG decoded (bool)
    "corners",  # detected corners, (N, 2+) pixels
    "matches",  # matching result
    "pose",  # camera-to-tanker pose (C_T_T)
    "ekf",  # EKF state and covariance
    "shadow",  # interpolation-fusion estimate run in shadow (thesis eq 23-26)
    "P_BR",  # fused key vector, eq 1, metres, PRF
    "setpoint",  # the SET_POSITION_TARGET_LOCAL_NED sent
    "phase",  # guidance state-machine phase
    "error",  # why processing this frame failed
)


class FrameLogError(ValueError):
    """A frame-log record that cannot be written (the message names the key and value)."""


def jsonable(value: Any, key: str) -> Any:
    """``value`` as JSON-ready Python (see the module docstring); ``key`` names it in
    errors (e.g. ``pose.R_c_t``)."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "iub":
            return value.tolist()
        if value.dtype.kind != "f":
            raise FrameLogError(f"{key}: array of dtype {value.dtype} cannot be logged")
        a = value.astype(np.float64)
        finite = np.isfinite(a)
        if finite.all():
            return a.tolist()
        obj = a.astype(object)
        obj[~finite] = None
        return obj.tolist()
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise FrameLogError(f"{key}: key {k!r} is not a string")
            out[k] = jsonable(v, f"{key}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [jsonable(v, f"{key}[{i}]") for i, v in enumerate(value)]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: jsonable(getattr(value, f.name), f"{key}.{f.name}")
            for f in dataclasses.fields(value)
        }
    raise FrameLogError(f"{key} = {value!r}: a {type(value).__name__} cannot be logged")


class FrameLogWriter:
    """Appends one JSON line per frame to ``path`` (flushed per line).

    Parameters
    ----------
    path : str or Path
        The file (appended to; its directory must exist). An existing directory (or a path
        ending in ``/``) gets a new file ``frames-<UTC time>-<pid>.jsonl`` inside.
    extra_keys : iterable of str
        Top-level keys accepted beyond :data:`FRAME_LOG_KEYS`.
    """

    def __init__(self, path: str | Path, extra_keys: Iterable[str] = ()) -> None:
        p = Path(path)
        if p.is_dir() or str(path).endswith("/"):
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
            p = p / f"frames-{stamp}-{os.getpid()}.jsonl"
        self.keys = frozenset(FRAME_LOG_KEYS) | frozenset(extra_keys)
        try:
            self._fh: IO[str] | None = p.open("a", encoding="utf-8")
        except OSError as exc:
            raise FrameLogError(f"frame log {str(p)!r}: {exc.strerror}") from exc
        self.path = p
        self.written = 0

    def write(self, record: Mapping[str, Any]) -> None:
        """Validate and append one frame's record (see :data:`FRAME_LOG_KEYS`)."""
        if self._fh is None:
            raise FrameLogError(f"frame log {str(self.path)!r} is closed")
        for k in record:
            if k not in self.keys:
                raise FrameLogError(
                    f"frame log key {k!r} = {record[k]!r}: unknown (known: {', '.join(self.keys)})"
                )
        index = record.get("index")
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise FrameLogError(f"frame log index = {index!r}: must be an int")
        if "stamp_ns" not in record:
            raise FrameLogError("frame log stamp_ns missing (use None if unknown)")
        line = json.dumps(jsonable(record, "frame"), separators=(",", ":"), allow_nan=False)
        self._fh.write(line + "\n")
        self._fh.flush()
        self.written += 1

    def close(self) -> None:
        """Close the file."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> FrameLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_frame_log(path: str | Path) -> list[dict[str, Any]]:
    """All records of a frame log (a ``ValueError`` names the first bad line)."""
    out = []
    with Path(path).open(encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{n}: not JSON ({exc.msg}): {line[:80]!r}") from None
    return out
