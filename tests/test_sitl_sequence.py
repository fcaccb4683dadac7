"""The vehicle's MAVLink sequence numbers run on frame by frame on the offboard link, as a
receiver that counts lost frames reads them (pymavlink's ``mavutil``: each source's next
frame is the last one's ``seq`` + 1, modulo 256; anything else counts ``mav_loss``).

A lockstep flight mixes two senders on that link: the Python path (heartbeats, the
preflight's answers, acknowledgements: the codec's ``MAVLink.seq`` + 1 per frame) and the
compiled period (``sim_vehicle.lockstep_period.CompiledAnswer``: one datagram of
``FRAMES_A_PERIOD`` frames packed with the codec's sequence, then the codec's ``seq``
stepped by that many at once). A relay between the two processes reads every frame the
vehicle sends: with the step wrong (two for three frames, say) every compiled period
would repeat or skip numbers.
"""

from __future__ import annotations

import select
import socket
import threading
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.ports import LOOPBACK, offboard_port, vehicle_offboard_port
from sim_vehicle.lockstep_period import FRAMES_A_PERIOD
from tests.gcs import vehicle_counters
from tests.sitl import free_instance, run_offboard, vehicle

#: tier (see pyproject.toml): real processes on loopback
pytestmark = pytest.mark.sitl
#: the flight held to this × real time: the vehicle's heartbeat is on the wall clock (1 Hz),
#: and unheld steps_short's 20 s flew in 0.2-0.3 wall s on a fast machine (ci56: one heartbeat
#: in the middle half of the frames); held, the lockstep lasts >= 5 wall s, its middle half
#: (the frames before it, in real time, are ~5 % of them) >= 2.5 s: two heartbeats or more
LOCKSTEP_SPEED = 4.0


class SequenceTap:
    """A UDP relay on loopback: the vehicle's peer on one socket, the offboard's vehicle on
    the other; every frame the vehicle sends parsed, its sequence checked per source."""

    def __init__(self, instance: int) -> None:
        self.to_vehicle = (LOOPBACK, vehicle_offboard_port(instance))
        self.to_offboard = (LOOPBACK, offboard_port(instance))
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.offboard_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (self.vehicle_side, self.offboard_side):
            s.bind((LOOPBACK, 0))
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.last: dict[tuple[int, int], int] = {}
        self.frames: Counter[str] = Counter()
        self.breaks: list[tuple[str, int, int]] = []  # (message, expected seq, seq seen)
        self.order: list[str] = []  # every frame's message, as it came
        self.error: BaseException | None = None  # what ended the relay, if anything did
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, daemon=True)

    def port(self, side: socket.socket) -> int:
        return int(side.getsockname()[1])

    def _read(self, datagram: bytes) -> None:
        for msg in self.parser.parse_buffer(datagram) or ():
            if msg.get_type() == "BAD_DATA":
                self.frames["BAD_DATA"] += 1
                continue
            src, seq = (msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq()
            expected = (self.last[src] + 1) % 256 if src in self.last else seq
            if seq != expected:
                self.breaks.append((msg.get_type(), expected, seq))
            self.last[src] = seq
            self.frames[msg.get_type()] += 1
            self.order.append(msg.get_type())

    def _relay(self) -> None:
        try:
            self._forward()
        except BaseException as exc:  # raised again in the test's thread (``running``)
            self.error = exc

    def _forward(self) -> None:
        socks = [self.vehicle_side, self.offboard_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.1)
            for s in ready:
                data = s.recv(65535)
                if s is self.vehicle_side:  # the vehicle's: read, then on to the offboard
                    self._read(data)
                    self.offboard_side.sendto(data, self.to_offboard)
                else:
                    self.vehicle_side.sendto(data, self.to_vehicle)

    @contextmanager
    def running(self) -> Iterator[SequenceTap]:
        self._thread.start()
        try:
            yield self
        finally:
            self._stop.set()
            self._thread.join(5.0)
            for s in (self.vehicle_side, self.offboard_side):
                s.close()
        if self.error is not None:
            raise AssertionError("the relay stopped") from self.error


def test_the_vehicles_sequence_runs_on_through_compiled_and_python_periods(tmp_path):
    n = free_instance()
    tap = SequenceTap(n)
    with tap.running():
        # both apps' port options are bases, + the instance
        with vehicle(tmp_path, n, "--offboard-peer-port", str(tap.port(tap.vehicle_side) - n),
                     "--lockstep-speed", f"{LOCKSTEP_SPEED:g}", mission="steps_short.yaml"):
            rc, output, _ = run_offboard(tmp_path, n, "steps_short.yaml", "--vehicle-port",
                                         str(tap.port(tap.offboard_side) - n))
    assert rc == 0, output
    counters = vehicle_counters(tmp_path / "vehicle.log")
    # the flight's periods were flown compiled, each a datagram of FRAMES_A_PERIOD frames
    assert counters["compiled_answers"] >= counters["periods"] // 2, counters
    assert sum(tap.frames.values()) >= FRAMES_A_PERIOD * counters["compiled_answers"]
    assert tap.frames["ODOMETRY"] >= 2 * counters["compiled_answers"], tap.frames
    assert tap.frames["HEARTBEAT"] > 0 and tap.frames["BAD_DATA"] == 0, tap.frames
    # one source (the vehicle's system and component), its numbers wrapped many times
    assert len(tap.last) == 1, tap.last
    assert sum(tap.frames.values()) > 3 * 256
    assert tap.breaks == [], tap.breaks[:10]
    # the Python path's frames (heartbeats, on the wall clock) come between the
    # compiled periods, in the middle of the flight, not only before and after them
    count = len(tap.order)
    mid = [i for i, m in enumerate(tap.order)
           if m == "HEARTBEAT" and count // 4 < i < 3 * count // 4]
    assert len(mid) >= 2, (count, mid)
