"""One short recorded lockstep flight (steps_short.yaml), optionally watched by a Foxglove
server and a viewer: vehicle, offboard, recorder (and ``qfsitl foxglove``) as processes on
explicit tcp/127.0.0.1 ports, each stopped by its pid at the end."""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from qfsitl.runtime.ports import free_tcp_ports
from qfsitl.telemetry.foxglove_server import SCENE_WALL_PERIOD_S
from tests.sitl import MISSIONS, NO_PLOTS, free_instance, process, qfsitl, stop

MISSION = MISSIONS / "steps_short.yaml"
#: Wall seconds the vehicle stays up after the offboard's end, publishing on: the live scene
#: goes out at most every ``SCENE_WALL_PERIOD_S``, so a lockstep flight's last seconds (6 s of
#: it at 60x) may fall between two scenes and be drawn only in the next. Before ``--no-plots``
#: the offboard's own plots gave it that time (ci80: the last scene 0.5 m short of the 2 m
#: step).
LAST_SCENE_S = 5 * SCENE_WALL_PERIOD_S


@dataclass
class Flight:
    """What a flight left: the recording, its CSVs, the offboard's output, the vehicle."""

    mcap: Path
    csv_dir: Path
    out: Path
    name: str
    tmp: Path


def fly(tmp_path: Path, *, foxglove_port: int | None = None,
        viewer: Callable[[], contextlib.AbstractContextManager] | None = None,
        after: Callable[[], None] | None = None) -> Flight:
    """Recorder (and Foxglove server, then ``viewer()``) first, then vehicle and offboard;
    ``after()`` once the flight is over, while the server and the viewer still run."""
    n = free_instance()
    rec_port, veh_port, off_port, fox_port = free_tcp_ports(4)
    name = f"f{n}"
    flight = Flight(tmp_path / "run.mcap", tmp_path / "csv", tmp_path / "out", name, tmp_path)
    z = ["--name", name]
    peers = f"{rec_port},{fox_port}"
    vehicle_args = qfsitl("vehicle", "--instance", str(n), "--lockstep", "--mission",
                          str(MISSION), *z, "--zenoh-listen", str(veh_port),
                          "--zenoh-connect", f"{peers},{off_port}")
    offboard_args = qfsitl("offboard", "--instance", str(n), "--mission", str(MISSION),
                           "--out", str(flight.out), "--quiet", *NO_PLOTS, *z, "--zenoh-listen",
                           str(off_port), "--zenoh-connect", f"{peers},{veh_port}")
    record_args = qfsitl("record", "--out", str(flight.mcap), "--vehicle", name, "--csv",
                         str(flight.csv_dir), "--zenoh-listen", str(rec_port),
                         "--zenoh-connect", "")
    with contextlib.ExitStack() as stack:
        rec = stack.enter_context(process(record_args, tmp_path / "record.log",
                                          ready="recording"))
        if foxglove_port is not None:
            stack.enter_context(process(
                qfsitl("foxglove", "--port", str(foxglove_port), "--zenoh-listen",
                       str(fox_port), "--zenoh-connect", ""),
                tmp_path / "foxglove.log", ready="foxglove server"))
        if viewer is not None:
            stack.enter_context(viewer())
        with process(vehicle_args, tmp_path / "vehicle.log", ready="qfsitl vehicle") as veh:
            with process(offboard_args, tmp_path / "offboard.log") as off:
                assert off.wait(120) == 0, (tmp_path / "offboard.log").read_text()
            time.sleep(LAST_SCENE_S)
            stop(veh)
        if after is not None:
            after()
        stop(rec, signal.SIGINT, 30)
        assert rec.returncode == 0, (tmp_path / "record.log").read_text()
    return flight


@contextlib.contextmanager
def nothing() -> Iterator[None]:
    """No viewer."""
    yield
