"""MAVLink 2 message signing: the key, the time stamp, and the check of every received frame.

What the protocol says, and where we took it from:

- **Key**: 32 secret bytes. MAVProxy's ``signing setup|key PASSPHRASE`` uses
  SHA-256(passphrase) (``mavproxy_signing.passphrase_to_key``), so a key file holding a
  passphrase gives MAVProxy's key; a file holding 64 hex digits is the key itself
  (:func:`load_key`).
- **Signature block** (13 bytes after the CRC, incompat flag ``MAVLINK_IFLAG_SIGNED``):
  link id (1 byte), time stamp (6 bytes, little endian, units of 10 µs since
  2015-01-01 00:00 UTC), signature = the first 6 bytes of SHA-256(key ‖ frame up to and
  including the time stamp). Outgoing frames are signed by pymavlink's ``MAVLink.signing``
  state (and :mod:`qfsitl.mavlink.lean`, byte-identical); the time stamp goes up by one per
  frame and starts at the wall clock (:func:`timestamp_now`, as ``mavutil.setup_signing``).
- **Acceptance** (the MAVLink C library's ``mavlink_signature_check``, which PX4 and
  ArduPilot use): the signature must match *first*; then, per stream (link id, system id,
  component id), the time stamp must be later than the stream's last one (an equal or
  earlier one is a replay), and a stream not seen before is accepted only if its time stamp
  is at most one minute behind ours. Our time stamp then becomes at least the received one.
  pymavlink's own check records the stream's time stamp *before* it checks the signature,
  so a forged frame with a far-future stamp would lock a real sender out; here a frame that
  fails its signature changes nothing.
- **Unsigned frames** (and MAVLink 1, which cannot be signed) are refused while signing is
  on, except the few that PX4 accepts unsigned from a radio or a traffic receiver
  (``mavlink_sign_control.cpp``: RADIO_STATUS, ADSB_VEHICLE, COLLISION; none of them
  commands anything here).
- The stream table is shared by all links of one process (PX4's
  ``global_mavlink_signing_streams``, ArduPilot's ``GCS_MAVLINK::signing_streams``), so a
  frame recorded on one link is a replay on every other.

Pure: no sockets; the wall clock is read only by :func:`timestamp_now`.
"""

from __future__ import annotations

import hashlib
import hmac
import string
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13
SIGNED_FLAG = mavlink.MAVLINK_IFLAG_SIGNED
EPOCH_2015_S = 1_420_070_400  # 2015-01-01 00:00 UTC, the signing epoch
TICKS_PER_S = 100_000  # the time stamp counts 10 µs
NEW_STREAM_WINDOW = 60 * TICKS_PER_S  # a new stream may be this far behind our time stamp
MAX_TIMESTAMP = (1 << 48) - 1  # six bytes on the wire
#: The latest time stamp signing may start from: a signer adds one per frame sent (and
#: follows the wall clock), and the six bytes wrap past ``MAX_TIMESTAMP`` (pymavlink packs
#: the low 48 bits: every peer then sees a replay); a year of ticks is left to sign in.
MAX_START_TIMESTAMP = MAX_TIMESTAMP - 365 * 24 * 3600 * TICKS_PER_S
MAX_STREAMS = 16  # the C library's MAVLINK_MAX_SIGNING_STREAMS: more are refused
#: accepted unsigned, as PX4 does (a radio modem's or traffic receiver's own messages)
ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
                             mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
                             mavlink.MAVLINK_MSG_ID_COLLISION})
#: refusal counters of a signing receiver (``MavCodec.counters``)
REFUSAL_COUNTERS = ("unsigned", "bad_signature", "replayed")
COUNTERS = (*REFUSAL_COUNTERS, "signed", "accepted_unsigned")
_V2 = mavlink.PROTOCOL_MARKER_V2
_V1 = mavlink.PROTOCOL_MARKER_V1
_HEX = frozenset(string.hexdigits)


class SigningKeyError(ValueError):
    """A key file that cannot be read or holds no usable key (its message names the file)."""


def passphrase_to_key(passphrase: str) -> bytes:
    """MAVProxy's key of a passphrase: SHA-256 of its ASCII bytes."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def parse_key(text: str) -> bytes:
    """The key in ``text``: 64 hex digits are the key itself; any other single word is a
    passphrase (:func:`passphrase_to_key`). ValueError if it is neither."""
    word = text.strip()
    if not word:
        raise ValueError("empty: expected 64 hex digits or a passphrase")
    if len(word) == 2 * KEY_LEN and set(word) <= _HEX:
        return bytes.fromhex(word)
    if any(c.isspace() for c in word) or not word.isascii() or not word.isprintable():
        raise ValueError("a passphrase must be one word of printable ASCII (as MAVProxy's)")
    return passphrase_to_key(word)


def load_key(path: str | Path) -> bytes:
    """The key of a key file (see :func:`parse_key`); :class:`SigningKeyError` naming the file
    when it cannot be read or holds no key."""
    try:
        text = Path(path).read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"signing key {path}: cannot read it ({exc})") from exc
    try:
        return parse_key(text)
    except ValueError as exc:
        raise SigningKeyError(f"signing key {path}: {exc}") from exc


def timestamp_now(wall_s: float | None = None) -> int:
    """The signing time stamp of wall time ``wall_s`` (default now): 10 µs since 2015."""
    now = time.time() if wall_s is None else wall_s
    return int((max(now, EPOCH_2015_S) - EPOCH_2015_S) * TICKS_PER_S)


@dataclass
class SigningStreams:
    """What a process has accepted, shared by its links: each stream's last time stamp."""

    last: dict[tuple[int, int, int], int] = field(default_factory=dict)


class SignedFrame(NamedTuple):
    """The signing facts of one frame (the bytes it is checked on are the caller's)."""

    msgid: int
    signed: bool
    stream: tuple[int, int, int]  # (link id, system id, component id); link id 0 unsigned
    timestamp: int


def frame_facts(frame: bytes) -> SignedFrame | None:
    """The id, stream and time stamp of one whole MAVLink frame; None if it is not one."""
    n = len(frame)
    if n >= 8 and frame[0] == _V1:
        return SignedFrame(frame[5], False, (0, frame[3], frame[4]), 0)
    if n < 12 or frame[0] != _V2:
        return None
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if not frame[2] & SIGNED_FLAG or n != 12 + frame[1] + SIGNATURE_BLOCK_LEN:
        return SignedFrame(msgid, False, (0, frame[5], frame[6]), 0)
    ts = int.from_bytes(frame[-12:-6], "little")
    return SignedFrame(msgid, True, (frame[-13], frame[5], frame[6]), ts)


class SignatureCheck:
    """Accepts or refuses each received frame of one link, counting why (``counters``).

    ``signing`` is the link's pymavlink ``MAVLinkSigning`` (its key signs what the link sends,
    its time stamp is what it sends next); ``streams`` the process's shared table;
    ``counters`` the dict to count in (``REFUSAL_COUNTERS``, ``signed``,
    ``accepted_unsigned``; a new one if not given).
    """

    def __init__(self, signing: mavlink.MAVLinkSigning, streams: SigningStreams,
                 counters: dict[str, int] | None = None) -> None:
        self.signing = signing
        self.streams = streams
        self.counters = {} if counters is None else counters
        for name in COUNTERS:
            self.counters.setdefault(name, 0)

    def accept(self, frame: bytes) -> bool:
        """True if ``frame`` (one whole frame, CRC already good) may be handled."""
        facts = frame_facts(frame)
        c = self.counters
        if facts is None or not facts.signed:
            if facts is not None and facts.msgid in ACCEPT_UNSIGNED:
                c["accepted_unsigned"] += 1
                return True
            c["unsigned"] += 1
            return False
        key = self.signing.secret_key
        if key is None or not hmac.compare_digest(
                hashlib.sha256(key + frame[:-6]).digest()[:6], bytes(frame[-6:])):
            c["bad_signature"] += 1
            return False
        last = self.streams.last
        ts = facts.timestamp
        seen = last.get(facts.stream)
        if seen is None:
            if ts + NEW_STREAM_WINDOW < self.signing.timestamp or len(last) >= MAX_STREAMS:
                c["replayed"] += 1  # too old to be new: a recording played back
                return False
        elif ts <= seen:
            c["replayed"] += 1
            return False
        last[facts.stream] = ts
        if ts > self.signing.timestamp:
            self.signing.timestamp = ts
        c["signed"] += 1
        return True


def enable(signing: mavlink.MAVLinkSigning, key: bytes, link_id: int,
           timestamp: int | None = None) -> None:
    """Sign every frame sent with ``signing`` (a pymavlink ``MAVLink.signing``) from now on,
    as ``mavutil.setup_signing`` does: key, link id, time stamp (default: now)."""
    if len(key) != KEY_LEN:
        raise ValueError(f"a signing key has {KEY_LEN} bytes, not {len(key)}")
    if timestamp is not None and not 0 <= timestamp <= MAX_START_TIMESTAMP:
        raise ValueError(f"signing time stamp {timestamp} outside 0..{MAX_START_TIMESTAMP}")
    signing.secret_key = bytes(key)
    signing.link_id = link_id
    signing.sign_outgoing = True
    signing.allow_unsigned_callback = None
    signing.timestamp = max(signing.timestamp, timestamp_now() if timestamp is None
                            else timestamp)


def disable(signing: mavlink.MAVLinkSigning) -> None:
    """Send unsigned again (``mavutil``'s ``disable_signing``)."""
    signing.secret_key = None
    signing.sign_outgoing = False
    signing.allow_unsigned_callback = None
