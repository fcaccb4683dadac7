"""The vehicle process with a bridge as its partner, run in a thread (the tests' fake PX4 or
SITL on loopback is the other side), and what the process does with one input in-process."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any

from sim_vehicle.bridge.ardupilot_json import ArduPilotJsonClock
from sim_vehicle.bridge.px4_hil import Px4HilClock
from sim_vehicle.links.contract import Partner
from sim_vehicle.process import VehicleOptions, VehicleProcess
from sim_vehicle.vehicle import Vehicle

CONTROL_RATE_HZ = 250.0  # unused by a bridged process (its partner keeps the time)


class Recorder:
    """Telemetry that keeps what it is given: (topic, t, fields) and events."""

    session = True

    def __init__(self) -> None:
        self.samples: list[tuple[str, float, dict[str, Any]]] = []
        self.events: list[tuple[float, str, str]] = []

    def publish(self, topic: str, t_s: float, **fields: Any) -> None:
        self.samples.append((topic, t_s, fields))

    def event(self, t_s: float, kind: str, text: str) -> None:
        self.events.append((t_s, kind, text))

    def publish_status(self, t_s: float, counters: Any = None, link: Any = None) -> None:
        self.samples.append(("status", t_s, {"counters": dict(counters or {}),
                                             "link": dict(link or {})}))

    def close(self) -> None:
        pass


@contextlib.contextmanager
def bridged(vehicle: Vehicle, bridge: Partner, telemetry: Any = None,
            **opts: Any) -> Iterator[VehicleProcess]:
    """``VehicleProcess(..., bridge=bridge).run()`` in a thread; stopped (its stop flag, as
    its signal handler sets it) and joined on exit (it ends with 0)."""
    proc = VehicleProcess(VehicleOptions(**opts), vehicle, None, CONTROL_RATE_HZ,
                          telemetry or Recorder(), bridge=bridge)
    result: dict[str, int] = {}
    th = threading.Thread(target=lambda: result.setdefault("rc", proc.run()), daemon=True)
    th.start()
    try:
        yield proc
    finally:
        proc.set_stop()
        th.join(5.0)
    assert not th.is_alive() and result["rc"] == 0


def px4_turn(clock: Px4HilClock, data: bytes) -> bytes:
    """PX4's bytes as the process takes them (``Px4HilBridge``): fed; the step an answer
    released is advanced, and its sensor data follows the acks."""
    out = clock.feed(data)
    if clock.released:
        clock.vehicle.advance(*clock.step("lockstep_steps"))
        out += clock.state()
    return out


def px4_freewheel(clock: Px4HilClock) -> bytes:
    """A freewheel period as the process takes it: one step, then the sensor data."""
    clock.vehicle.advance(*clock.step("freewheel_steps"))
    return clock.state()


def ap_turn(clock: ArduPilotJsonClock, data: bytes) -> bytes | None:
    """A datagram from SITL as the process takes it (``ArduPilotJsonBridge``): a repeated
    frame's reply again; a new frame's step advanced, then its reply; None: nothing."""
    again = clock.take(data)
    if again is not None:
        return again
    step = clock.step()
    if step is None:
        return None
    clock.vehicle.advance(*step)
    return clock.state()
