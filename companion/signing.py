"""MAVLink 2 signing: the 32-byte secret key file and its use on a pymavlink connection.

A key file holds exactly the 32-byte secret, either raw (32 bytes) or as 64 hexadecimal
characters (whitespace around them ignored). With signing on, outgoing packets are signed
and incoming unsigned or badly signed packets are refused by pymavlink's parser (they
come back as BAD_DATA "Invalid signature"; the link counts and drops them).

Incoming signatures are checked by :func:`check_signature`, installed on the connection's
parser in place of pymavlink's own: pymavlink (2.4.x) records a packet's timestamp as the
stream's newest *before* it compares the signature, so one forged packet (any key) with a
timestamp ahead of the genuine sender's makes the parser refuse every genuine packet of
that (link id, system, component) stream as "old" from then on. Here the signature is
checked first and only a genuine packet moves the stream's timestamp.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
from pathlib import Path
from typing import Any

__all__ = [
    "KEY_BYTES",
    "NEW_STREAM_SLACK",
    "SigningKeyError",
    "check_signature",
    "enable_signing",
    "key_file_is_private",
    "load_signing_key",
]

#: Length of a MAVLink 2 signing secret, bytes.
KEY_BYTES = 32
#: A new stream's first timestamp may be this far behind ours (MAVLink 2 spec), 10 us.
NEW_STREAM_SLACK = 6000 * 1000
_SIGNATURE_BLOCK = 13  # link id (1), timestamp (6), signature (6)


class SigningKeyError(ValueError):
    """A signing key file that cannot be used (the message names the file and why)."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte secret from ``path`` (raw bytes or 64 hex characters).

    Raises
    ------
    SigningKeyError
        If the file cannot be read or does not hold exactly 32 bytes.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key file {str(p)!r}: {exc.strerror}") from exc
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != KEY_BYTES:
        raise SigningKeyError(
            f"signing key file {str(p)!r} holds {len(data)} bytes; expected {KEY_BYTES} raw "
            f"bytes or {2 * KEY_BYTES} hexadecimal characters"
        )
    return key


def key_file_is_private(path: str | Path) -> bool:
    """True if no one but the owner may read ``path`` (a warning, not an error, if not)."""
    mode = os.stat(path).st_mode
    return not mode & (stat.S_IRWXG | stat.S_IRWXO)


def enable_signing(conn: Any, key: bytes, link_id: int = 0) -> None:
    """Sign everything sent on the pymavlink connection ``conn`` and refuse unsigned input.

    Parameters
    ----------
    conn : pymavlink.mavutil.mavfile
        The connection (its MAVLink 2 parser).
    key : bytes, length 32
        The secret.
    link_id : int
        MAVLink 2 link id 0..255 stamped into our signatures.
    """
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"signing key must be {KEY_BYTES} bytes; got {len(key)}")
    if not 0 <= link_id <= 255:
        raise SigningKeyError(f"signing link_id must be 0..255; got {link_id}")
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None, link_id=link_id)
    mav = conn.mav

    def checker(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        return check_signature(mav.signing, msgbuf, src_system, src_component)

    mav.check_signature = checker  # the parser calls self.check_signature(...)


def check_signature(
    signing: Any, msgbuf: bytes | bytearray, src_system: int, src_component: int
) -> bool:
    """True if the signed MAVLink 2 packet ``msgbuf`` is genuine and new; then (only then)
    its timestamp becomes its stream's newest (and ours, if ahead).

    Parameters
    ----------
    signing : pymavlink MAVLinkSigning
        The parser's signing state (``secret_key``, ``timestamp``, ``stream_timestamps``).
    msgbuf : bytes
        The whole packet, signature block included.
    src_system, src_component : int
        From its header.

    A packet is refused when its signature does not match the key, when its timestamp is
    not after the newest one of its stream (a replay), or, for a stream not seen yet, when
    its timestamp is more than a minute behind ours.
    """
    key = signing.secret_key
    if key is None or len(msgbuf) < _SIGNATURE_BLOCK:
        return False
    digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    link_id = msgbuf[-_SIGNATURE_BLOCK]
    low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = low + (high << 32)
    stream = (link_id, src_system, src_component)
    newest = signing.stream_timestamps.get(stream)
    if newest is not None:
        if timestamp <= newest:
            return False
    elif timestamp + NEW_STREAM_SLACK < signing.timestamp:
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True
