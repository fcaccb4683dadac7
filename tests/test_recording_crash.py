"""Recordings that survive a crash: a recorder SIGKILLed mid-flight (report, recover and
``export --ulog`` read it as far as it goes), unreadable files.

The flight is real (vehicle + offboard in lockstep, recorder on explicit tcp/127.0.0.1
ports); every process is stopped by its pid at the end, also when the test fails.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest
from mcap.reader import make_reader
from pyulog import ULog

from qfsitl import cli
from qfsitl.runtime.ports import free_tcp_ports
from qfsitl.telemetry import codec, recorder, recording_file, topics
from qfsitl.telemetry.publisher import DEFAULT_BUSY_BATCH_PERIOD_S
from qfsitl.telemetry.recorder import read_recording
from tests.fake_zenoh import CaptureSession, Sample
from tests.sitl import INTERRUPTIBLE, NO_PLOTS, ROOT, free_instance, process, qfsitl, stop

#: tier (see pyproject.toml): real recorder, vehicle and offboard processes
pytestmark = pytest.mark.sitl

TEST_MISSIONS = ROOT / "tests" / "missions"
#: The bound asked for: a killed recorder loses at most the last second of samples.
LOSS_BOUND_S = 1.0
#: Where a sample can be when the recorder dies: in its publisher's batch (at most
#: DEFAULT_BUSY_BATCH_PERIOD_S under lockstep load), then journaled/written on arrival and on
#: disk within FLUSH_INTERVAL_S plus one writer poll. The rest of LOSS_BOUND_S is transport.
WORST_CASE_S = (DEFAULT_BUSY_BATCH_PERIOD_S + recording_file.FLUSH_INTERVAL_S
                + recorder._POLL_S)
#: Kill once the recording holds this much of the mission [s of simulated time]: a sixth of
#: the 120 s hold, so that the flight is still on however fast the lockstep runs (a wall-time
#: wait of 1.5 s left 1.3 s of a 40x flight; at 80x it would have come after the end).
KILL_AT_SIM_S = 20.0
#: Wall seconds between looks at the growing recording (each scans the whole file): at most
#: 5 s of the mission at 10x (``INTERRUPTIBLE``) past ``KILL_AT_SIM_S``, far from its end.
LOOK_EVERY_S = 0.5
CONTINUOUS = ("state", "sensors", "reference", "ideal", "control")


def _mission_time_recorded_s(path, vehicle: str) -> float | None:
    """How far into the mission [s, simulated] the recording on disk goes (the newest state
    sample's time after the offboard's mission_start event); None before that event. Only
    the events and the newest state sample are decoded: the whole growing file decoded every
    look cost the test 10-14 CPU s of a 20-40 s flight on a loaded machine (ci78)."""
    try:
        found = recording_file.scan(str(path))
    except (recording_file.RecordingError, ValueError):
        return None
    events, state = topics.key(vehicle, "events"), topics.key(vehicle, "state")
    starts = [e["t_sim_s"] for m in found.messages if m.key == events
              for e in [codec.decode(m.data)] if e.get("kind") == "mission_start"]
    newest = next((m for m in reversed(found.messages) if m.key == state), None)
    if not starts or newest is None:
        return None
    return codec.decode(newest.data)["t_sim_s"] - starts[0]


def test_worst_case_delay_is_within_the_bound():
    assert WORST_CASE_S < LOSS_BOUND_S


@pytest.mark.parametrize("defer_above_mb_s", [None, 0.0], ids=["default", "journal"])
def test_a_recorder_killed_mid_flight_leaves_all_but_the_last_second(tmp_path,
                                                                    defer_above_mb_s):
    """Killed 20 s (simulated) into a real flight; ``journal`` holds every payload back (as a
    lockstep burst on a fast machine does), so the journal path is the one crossed."""
    n = free_instance()
    rec_port, veh_port, off_port = free_tcp_ports(3)
    name = f"k{n}"
    mcap = tmp_path / "killed.mcap"
    mission = str(TEST_MISSIONS / "hold_1m.yaml")
    z = ["--name", name]
    defer = [] if defer_above_mb_s is None else ["--defer-above", str(defer_above_mb_s)]
    record_args = qfsitl("record", "--out", str(mcap), "--vehicle", name, *defer,
                         "--zenoh-listen", str(rec_port), "--zenoh-connect", "")
    vehicle_args = qfsitl("vehicle", "--instance", str(n), "--lockstep", "--mission", mission,
                          *INTERRUPTIBLE,
                          *z, "--zenoh-listen", str(veh_port),
                          "--zenoh-connect", f"{rec_port},{off_port}")
    offboard_args = qfsitl("offboard", "--instance", str(n), "--mission", mission,
                           "--out", str(tmp_path / "out"), "--quiet", *NO_PLOTS, *z,
                           "--zenoh-listen", str(off_port),
                           "--zenoh-connect", f"{rec_port},{veh_port}")
    with process(record_args, tmp_path / "record.log", ready="recording") as rec:
        with process(vehicle_args, tmp_path / "vehicle.log", ready="qfsitl vehicle") as veh:
            with process(offboard_args, tmp_path / "offboard.log") as off:
                deadline = time.monotonic() + 120
                while (_mission_time_recorded_s(mcap, name) or -1.0) < KILL_AT_SIM_S:
                    assert off.poll() is None, "the flight ended before the kill"
                    assert time.monotonic() < deadline, "the mission not recorded that far"
                    time.sleep(LOOK_EVERY_S)
                t_kill = time.time()
                os.kill(rec.pid, signal.SIGKILL)
                assert rec.wait(10) == -signal.SIGKILL
                assert off.poll() is None  # the kill was mid-flight
                time.sleep(LOSS_BOUND_S)  # samples published after the kill: not in the file
                stop(off, signal.SIGKILL)  # its own files are not what is tested
            stop(veh)

    found = recording_file.scan(str(mcap))
    assert not found.complete  # no footer: it really was cut short
    if defer_above_mb_s is not None:
        assert found.from_journal > 0  # the journal path was crossed
    samples = read_recording(str(mcap), name)
    assert samples["reference"]
    # nothing lost before the kill, the samples from before the flight included: every
    # publisher's seq runs from 0 without a gap
    for topic in CONTINUOUS:
        by_source: dict[str, list[int]] = {}
        for s in samples[topic]:
            by_source.setdefault(s["source"], []).append(s["seq"])
        for source, seqs in by_source.items():
            assert sorted(seqs) == list(range(len(seqs))), (topic, source)
    assert any(e["kind"] == "mission_start" for e in samples["events"])
    # and what is lost is at most the last second before the kill
    for topic in CONTINUOUS:
        newest = max(s["t_wall_s"] for s in samples[topic])
        assert newest >= t_kill - LOSS_BOUND_S, (topic, t_kill - newest)

    # report and plot read the file as it is
    report = subprocess.run(qfsitl("report", str(mcap), "--json"), capture_output=True,
                            text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    assert json.loads(report.stdout)["axes"]["z"]["rms_m"] < 0.01  # a hover at 1 m
    # recover writes a complete file any MCAP reader takes, with the same samples
    fixed = tmp_path / "fixed.mcap"
    rc = subprocess.run(qfsitl("recover", str(mcap), str(fixed)), capture_output=True,
                        text=True, timeout=120)
    assert rc.returncode == 0, rc.stderr
    with open(fixed, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(found.messages)
    assert recording_file.scan(str(fixed)).complete
    # export --ulog writes every state the file holds, and says that the file was cut short
    ulg = tmp_path / "killed.ulg"
    exported = subprocess.run(qfsitl("export", str(mcap), "--ulog", str(ulg)),
                              capture_output=True, text=True, timeout=120)
    assert exported.returncode == 0, exported.stderr
    assert "incomplete" in exported.stderr and "exported what it holds" in exported.stderr
    t_us = ULog(str(ulg)).get_dataset("vehicle_local_position").data["timestamp"]
    assert len(t_us) == len(samples["state"])
    assert t_us.max() == round(max(s["t_sim_s"] for s in samples["state"]) * 1e6)


MCAP_HEADER_ONLY = recording_file.MAGIC + b"\x01\x05\x00\x00\x00\x00\x00\x00\x00"


@pytest.mark.parametrize("kind, content", [
    ("empty", b""),
    ("garbage", bytes(range(256)) * 8),
    ("csv", b"t,x,y\n0,1,2\n"),
    ("png", b"\x89PNG\r\n\x1a\n" + b"\x00" * 64),
    ("cut inside the magic", recording_file.MAGIC[:5]),
    ("magic then garbage", recording_file.MAGIC + b"\xff" * 40),
    ("no samples", MCAP_HEADER_ONLY),
    ("missing", None),
    ("directory", "dir"),
])
@pytest.mark.parametrize("command", ["report", "plot", "recover"])
def test_an_unusable_file_gets_one_line_and_exit_2(tmp_path, capsys, kind, content, command):
    path = tmp_path / "x.mcap"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    extra = [str(tmp_path / "out.mcap")] if command == "recover" else []
    if command == "recover" and kind == "no samples":
        pytest.skip("a valid MCAP file without samples is recoverable (into an empty one)")
    rc = cli.main([command, str(path), *extra])  # a traceback would fail the test here
    out, err = capsys.readouterr()
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}"), err


def test_the_process_exits_2_with_one_line_for_an_empty_file(tmp_path):
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    r = subprocess.run(qfsitl("report", str(path)), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"error: {path}: empty file (0 bytes), not a "
                                             "recording"]


def test_the_recorder_yields_the_cpu_to_the_simulation(tmp_path):
    """``qfsitl record`` runs DEFAULT_NICE below its parent (the lockstep pair comes first);
    ``--nice 0`` leaves it as it was."""
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    for extra, lower in (((), recorder.DEFAULT_NICE), (("--nice", "0"), 0)):
        args = qfsitl("record", "--out", str(tmp_path / "r.mcap"), "--duration", "30", *extra)
        with process(args, tmp_path / "record.log", ready="recording") as p:
            assert os.getpriority(os.PRIO_PROCESS, p.pid) == min(mine + lower, 19)


def test_a_recording_that_cannot_be_written_is_one_line_and_exit_2(tmp_path):
    out = tmp_path / "no-such-dir" / "run.mcap"
    r = subprocess.run(qfsitl("record", "--out", str(out), "--duration", "1"),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"error: {out}: cannot write the recording (No such file or directory)"]


# --- every prefix of a recording reads (in process, no flight) ------------------------------


def _sample(seq: int) -> bytes:
    return codec.encode({"schema": "qfsitl.ideal", "version": 1, "seq": seq,
                         "t_sim_s": seq * 0.004, "t_wall_s": 1e9 + seq, "vehicle": "v0",
                         "source": "offboard", "pos_m": [0.0, 0.0, seq * 1e-3]})


def _journaled_recording(path, batches: int, per_batch: int) -> None:
    """A complete recording whose payloads all went through the journal (then committed)."""
    s = CaptureSession()
    rec = recorder.Recorder(s, str(path), defer_above_bytes_s=0.0)
    for b in range(batches):
        batch = [_sample(b * per_batch + i) for i in range(per_batch)]
        s.callback(Sample("qfsitl/v0/ideal", codec.encode_batch(batch)))
    rec.stop(quiet_s=0.0)


def test_every_prefix_of_a_recording_reads_and_loses_only_its_tail(tmp_path):
    full = tmp_path / "full.mcap"
    _journaled_recording(full, batches=8, per_batch=25)
    data = full.read_bytes()
    whole = recording_file.scan(str(full))
    assert whole.complete and len(whole.messages) == 200 and whole.from_journal == 0
    cut = tmp_path / "cut.mcap"
    seen_journal = False
    previous = 0
    for size in range(len(recording_file.MAGIC) + 40, len(data), 53):
        cut.write_bytes(data[:size])
        found = recording_file.scan(str(cut))
        seqs = [codec.decode(m.data)["seq"] for m in found.messages]
        # what is read is a gap-free run from the first sample, never a sample twice
        assert sorted(seqs) == list(range(len(seqs))), size
        assert len(seqs) >= previous  # a longer prefix never holds less
        previous = len(seqs)
        seen_journal |= found.from_journal > 0
    assert seen_journal  # some prefixes end before the journaled payloads were committed
    assert previous == 200


def test_recover_of_a_complete_file_keeps_every_sample(tmp_path):
    full = tmp_path / "full.mcap"
    _journaled_recording(full, batches=2, per_batch=10)
    out = tmp_path / "out.mcap"
    recording_file.recover(str(full), str(out))
    with open(out, "rb") as fh:
        seqs = [codec.decode(m.data)["seq"]
                for _s, _c, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert seqs == list(range(20))
