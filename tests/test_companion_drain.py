"""The stack companion never falls behind: a stack running faster than the companion takes
its estimates piles them up on the link; the companion reads the whole backlog at once,
flies the newest sample and counts the older ones as skipped (a companion that flew every
sample in order would answer ever older states, its lag growing without bound).

- on a scripted link (the fake stack in process): batches of estimates, the attitude target
  answers the newest of each, the skipped ones are counted;
- over loopback UDP: ``StackLink.poll`` hands out every datagram waiting, not one;
- the lean reader (``FrameReader``) decodes only the ids asked for, byte-identical to
  pymavlink, across TCP reads that split frames, through junk and a bad CRC.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.apps.offboard.companion import READ_LAYOUTS
from qfsitl.apps.offboard.stack_link import StackLink
from qfsitl.mavlink import lean
from qfsitl.mavlink.lean_stream import FrameReader
from qfsitl.mavlink.ports import LOOPBACK
from qfsitl.runtime.exit_codes import EXIT_OK
from tests.test_companion_honest import companion, fly, lpn

M = mavlink
PERIOD_MS = 20  # the companion's control period at its default 50 Hz


def test_the_companion_flies_the_newest_of_a_backlog(tmp_path: Path) -> None:
    c, _ = companion("px4", tmp_path)
    sysid = c.systems.sysid
    n = c.side.n_steps
    t0 = 1000  # the first estimate (``fly``): mission period 0
    backlog = [lpn(t0 + k * PERIOD_MS, sysid) for k in range(1, 10)]  # periods 1..9 at once
    later = [lpn(t0 + k * PERIOD_MS, sysid) for k in range(10, 20)]  # then 10..19 at once
    end = lpn(t0 + n * PERIOD_MS, sysid)  # the mission's end
    status, link = fly(c, [backlog, later, end])
    assert status == EXIT_OK
    # period 0, then the newest of each batch: not 1, 2, ... in order
    assert link.targets == [t0, t0 + 9 * PERIOD_MS, t0 + 19 * PERIOD_MS]
    assert c.estimates_skipped_mission == 8 + 9 == c.estimates_skipped
    assert c.periods_flown == 3


def test_in_order_samples_are_all_flown(tmp_path: Path) -> None:
    """The same companion, one estimate at a time: nothing skipped, every period flown."""
    c, _ = companion("px4", tmp_path)
    sysid = c.systems.sysid
    n = c.side.n_steps
    status, link = fly(c, [lpn(1000 + k * PERIOD_MS, sysid) for k in range(1, n + 1)])
    assert status == EXIT_OK
    assert len(link.targets) == n and c.estimates_skipped == 0


def frames(mav: mavlink.MAVLink, msgs: list[mavlink.MAVLink_message]) -> list[bytes]:
    """Each message packed by pymavlink (sequence advanced)."""
    out = []
    for m in msgs:
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    return out


def test_the_link_hands_out_the_whole_backlog() -> None:
    link = StackLink("px4", 0, READ_LAYOUTS)
    link.port = 0  # any free port: the test's own
    link.open()
    assert link.sock is not None
    port = link.sock.getsockname()[1]
    stack = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stack.bind((LOOPBACK, 0))
    try:
        mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        sent = [M.MAVLink_local_position_ned_message(t, 0, 0, -1, 0, 0, 0)
                for t in range(0, 100, 20)]
        for f in frames(mav, [*sent, M.MAVLink_vfr_hud_message(0, 0, 0, 0, 0, 0)]):
            stack.sendto(f, (LOOPBACK, port))
        got = link.poll(2.0)
        assert [m.time_boot_ms for m in got] == [0, 20, 40, 60, 80]  # all, in one poll
        assert link.reader.skipped_ids == {M.MAVLINK_MSG_ID_VFR_HUD: 1}
        assert link.peer == stack.getsockname()  # answers go back to the sender
        assert link.poll(0.05) == []
    finally:
        stack.close()
        link.close()


def test_the_reader_decodes_only_what_it_is_asked_for() -> None:
    mav = M.MAVLink(None, srcSystem=3, srcComponent=1)
    msgs = [M.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3),
            M.MAVLink_sys_status_message(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13),
            M.MAVLink_statustext_message(6, b"Arming motors", 0, 0),
            M.MAVLink_attitude_quaternion_message(40, 0.5, 0.5, 0.5, 0.5, 0.1, 0.2, 0.3,
                                                  [0, 0, 0, 0]),
            M.MAVLink_command_ack_message(511, 0, 0, 0, 255, 190),
            M.MAVLink_local_position_ned_message(60, 1.5, -2.0, -1.0, 0.1, 0.2, 0.3)]
    packed = frames(mav, msgs)
    bad = bytearray(packed[0])
    bad[11] ^= 0x01  # a HEARTBEAT with a bad CRC (a payload bit flipped)
    stream = b"junk" + bytes(bad) + b"".join(packed)
    reader = FrameReader(READ_LAYOUTS)
    rng = random.Random(1)
    got: list[lean.LeanMessage] = []
    i = 0
    while i < len(stream):  # TCP: reads of any size, frames split across them
        j = i + rng.randint(1, 40)
        got += reader.feed(stream[i:j])
        i = j
    decoded = M.MAVLink(None).parse_buffer(b"".join(packed)) or []  # pymavlink's reading
    want = [m for m in decoded if m.get_type() != "SYS_STATUS"]
    assert [g.get_type() for g in got] == [m.get_type() for m in want]
    for g, m in zip(got, want, strict=True):
        assert g.get_srcSystem() == 3 and g.get_seq() == m.get_seq()
        for name in m.get_fieldnames():
            assert getattr(g, name) == getattr(m, name) or (
                name == "text" and g.text.rstrip(b"\0").decode() == m.text), name
    assert reader.skipped_ids == {M.MAVLINK_MSG_ID_SYS_STATUS: 1}
    assert reader.counters["bad_crc"] == 1 and reader.counters["junk_bytes"] >= 4
    assert not reader.buf  # nothing left over
