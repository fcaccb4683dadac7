"""Hot-path MAVLink 2 codec around ``pymavlink.dialects.v20.common.MAVLink`` (no mavutil).

- ``MavCodec.pack(msg)`` serialises one message object with a preconstructed ``MAVLink``
  instance (our system/component id, running sequence number);
- ``MavCodec.decode(datagram)`` parses one whole UDP datagram, which may carry several frames,
  with pymavlink's ``parse_buffer`` in robust mode. It never raises: bad-CRC, malformed,
  truncated and unknown frames are counted in ``MavCodec.counters`` and dropped. Parser state
  is reset after every datagram, so a truncated frame never swallows the next datagram.

Counters (all ints): ``received`` datagrams, ``bytes``, ``decoded`` messages (returned),
``mavlink1`` (decoded MAVLink 1 frames, also in ``decoded``), ``bad_crc``, ``malformed``
(bad prefix/junk, bad length or flags, undecodable payload), ``unknown`` (message id not in
the ``common`` dialect), ``truncated`` (datagram ended inside a frame), ``empty`` datagrams.
Every datagram increments ``received`` and at least one outcome counter.

Run ``python -m qfsitl.mavlink.codec`` for the pack/parse cost per frame.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink import DEFAULT_COMPID, DEFAULT_SYSID

MAVLinkMessage = mavlink.MAVLink_message

COUNTER_NAMES: tuple[str, ...] = (
    "received",
    "bytes",
    "decoded",
    "mavlink1",
    "bad_crc",
    "malformed",
    "unknown",
    "truncated",
    "empty",
)

_BAD_DATA = mavlink.MAVLink_bad_data
_UNKNOWN = mavlink.MAVLink_unknown
_V1_MARKER = mavlink.PROTOCOL_MARKER_V1
_INITIAL_EXPECTED_LENGTH = mavlink.HEADER_LEN_V1 + 2


class MavCodec:
    """Pack and decode MAVLink 2 frames for one local system/component id."""

    def __init__(self, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)

    @property
    def sysid(self) -> int:
        """Our MAVLink system id."""
        return int(self.mav.srcSystem)

    @property
    def compid(self) -> int:
        """Our MAVLink component id."""
        return int(self.mav.srcComponent)

    # --- packing -------------------------------------------------------------------------

    def pack(self, msg: MAVLinkMessage) -> bytes:
        """Serialise one message to a MAVLink 2 frame and advance the sequence number."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        mav.total_packets_sent += 1
        return buf

    def pack_many(self, msgs: Iterable[MAVLinkMessage]) -> bytes:
        """Serialise several messages into one datagram payload (frames back to back)."""
        return b"".join(self.pack(m) for m in msgs)

    # --- decoding ------------------------------------------------------------------------

    def decode(self, datagram: bytes) -> list[MAVLinkMessage]:
        """Parse one datagram into its valid messages; never raises, counts every outcome."""
        c = self.counters
        c["received"] += 1
        c["bytes"] += len(datagram)
        if not datagram:
            c["empty"] += 1
            return []
        rx = self._rx
        out: list[MAVLinkMessage] = []
        try:
            msgs = rx.parse_buffer(datagram)
        except Exception:
            c["malformed"] += 1
            self._reset_rx()
            return out
        if msgs:
            for m in msgs:
                if isinstance(m, _BAD_DATA):
                    if "CRC" in m.reason:
                        c["bad_crc"] += 1
                    else:
                        c["malformed"] += 1
                elif isinstance(m, _UNKNOWN):
                    c["unknown"] += 1
                else:
                    out.append(m)
                    if m._msgbuf[0] == _V1_MARKER:
                        c["mavlink1"] += 1
        if rx.buf_len() > 0:
            c["truncated"] += 1
            self._reset_rx()
        c["decoded"] += len(out)
        return out

    def _reset_rx(self) -> None:
        """Drop partial-frame state (datagrams never continue each other)."""
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = _INITIAL_EXPECTED_LENGTH
        rx.have_prefix_error = False

    def error_count(self) -> int:
        """Sum of all dropped-frame counters."""
        c = self.counters
        return c["bad_crc"] + c["malformed"] + c["unknown"] + c["truncated"] + c["empty"]


# --- bench -------------------------------------------------------------------------------


def _sample_messages() -> list[MAVLinkMessage]:
    """The two hot-path messages of the vehicle <-> offboard link."""
    hil_state = mavlink.MAVLink_hil_state_quaternion_message(
        1_234_567, [0.99, 0.01, -0.02, 0.1], 0.1, -0.2, 0.3,
        473977420, 85455940, 498000, 120, -35, -10, 0, 125, 12, -3, -1000,
    )  # fmt: skip
    actuators = mavlink.MAVLink_hil_actuator_controls_message(
        1_234_567, [0.51, 0.52, 0.49, 0.5] + [0.0] * 12, 0, 0
    )
    return [hil_state, actuators]


def bench_codec(n: int = 5000, out: Callable[[str], None] | None = print) -> dict[str, float]:
    """Measure pack and parse cost per frame [us] for the hot-path messages.

    Returns ``{"pack_us": ..., "parse_us": ..., "parse2_us": ...}`` where ``parse2_us`` is the
    cost per frame when two frames share a datagram. Prints a line unless ``out`` is None.
    """
    codec = MavCodec()
    msgs = _sample_messages()
    t0 = time.perf_counter()
    frames: list[bytes] = []
    for i in range(n):
        frames.append(codec.pack(msgs[i & 1]))
    pack_us = (time.perf_counter() - t0) / n * 1e6
    rx = MavCodec()
    t0 = time.perf_counter()
    for f in frames:
        rx.decode(f)
    parse_us = (time.perf_counter() - t0) / n * 1e6
    pairs = [frames[i] + frames[i + 1] for i in range(0, n - 1, 2)]
    t0 = time.perf_counter()
    for p in pairs:
        rx.decode(p)
    parse2_us = (time.perf_counter() - t0) / (2 * len(pairs)) * 1e6
    if rx.counters["decoded"] != n + 2 * len(pairs):
        raise RuntimeError(f"bench decode lost frames: {rx.counters}")
    result = {"pack_us": pack_us, "parse_us": parse_us, "parse2_us": parse2_us}
    if out is not None:
        out(
            f"pymavlink codec, {n} frames: pack {pack_us:.1f} us/frame, "
            f"parse {parse_us:.1f} us/frame (1 per datagram), "
            f"{parse2_us:.1f} us/frame (2 per datagram)"
        )
    return result


def mutate(datagram: bytes, rng: random.Random) -> bytes:
    """A randomly damaged copy of a datagram (bit flips, truncation, junk, splices).

    Used by the fuzz tests; deterministic for a seeded ``rng``.
    """
    b = bytearray(datagram)
    kind = rng.randrange(6)
    if kind == 0 and b:
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif kind == 1 and b:
        del b[rng.randrange(len(b)) :]
    elif kind == 2:
        b[0:0] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
    elif kind == 3:
        b += bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    elif kind == 4 and len(b) > 3:
        b[1] = rng.randrange(256)  # payload length
    else:
        b = bytearray(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    return bytes(b)


if __name__ == "__main__":
    bench_codec()
