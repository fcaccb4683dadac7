"""Recorder: every ``qfsitl/**`` sample to an MCAP file (and optionally CSV), and a reader.

The zenoh callback only enqueues ``(key, payload bytes, receive time)``; a writer thread
decodes, writes MCAP (JSON message encoding, JSON Schema from :mod:`topics`, one channel per
key expression, ``log_time`` = receive wall time [ns], ``publish_time`` = simulated time
[ns], ``sequence`` = the payload's ``seq``) and counts samples and ``seq`` gaps per key and
source. :meth:`Recorder.stop` undeclares the subscriber, drains the queue and finalizes the
file, so whatever arrived is written. Killed instead (SIGKILL), the recorder leaves a file
that holds everything that arrived up to :data:`recording_file.FLUSH_INTERVAL_S` before
(chunks flushed that often, held-back payloads journaled as they come; see
:mod:`qfsitl.telemetry.recording_file`, which also reads such a file and recovers it).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import csv
import json
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import zenoh
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from qfsitl.telemetry import lifecycle, session, topics
from qfsitl.telemetry.codec import decode
from qfsitl.telemetry.foxglove_scene import Scenes
from qfsitl.telemetry.recording_file import (
    FLUSH_INTERVAL_S,
    LIBRARY,
    RecordedMessage,
    Scan,
    channel_schema,
    commit_record,
    journal_record,
    payload_messages,
    scan,
)

_STOP = object()
RATE_WINDOW_S = 1.0  # arrival rate measured over the last second (sliding)
DEFER_ABOVE_BYTES_S = 1e6  # above this arrival rate, writing waits (see Recorder._run)
DEFAULT_NICE = 10  # the recorder's scheduling priority below the simulation's (os.nice)
_POLL_S = 0.1  # the writer re-checks the rate (and whether a flush is due) this often
_DRAIN_CHECK_EVERY = 256  # while writing held-back samples, look at new arrivals this often
DEFAULT_MAX_BUFFER_BYTES = 512 * 2**20


@dataclass
class KeyStats:
    """Samples seen on one key expression; ``missing`` counts ``seq`` gaps over all sources."""

    count: int = 0
    missing: int = 0
    restarts: int = 0
    last_seq: dict[str, int] = field(default_factory=dict)

    def add(self, source: str, seq: Any) -> None:
        """Count one sample of ``source`` with sequence number ``seq``."""
        self.count += 1
        if not isinstance(seq, int):
            return
        last = self.last_seq.get(source)
        if last is not None:
            if seq > last + 1:
                self.missing += seq - last - 1
            elif seq <= last:
                self.restarts += 1  # publisher restarted (or reordering)
        self.last_seq[source] = seq


@dataclass
class RecordingSummary:
    """What a recording holds: per key expression stats, undecodable samples, duration."""

    path: str
    keys: dict[str, KeyStats]
    invalid: int
    duration_s: float

    def counts(self) -> dict[str, int]:
        """Samples per key expression."""
        return {k: s.count for k, s in self.keys.items()}

    def format(self) -> str:
        """Human-readable table of samples and gaps per key expression."""
        width = max([len(k) for k in self.keys] + [len("key expression")])
        lines = [f"{'key expression':<{width}}  {'samples':>9}  {'missing':>8}"]
        for k in sorted(self.keys):
            s = self.keys[k]
            lines.append(f"{k:<{width}}  {s.count:>9}  {s.missing:>8}")
        total = sum(s.count for s in self.keys.values())
        missing = sum(s.missing for s in self.keys.values())
        lines.append(f"{'total':<{width}}  {total:>9}  {missing:>8}")
        lines.append(
            f"{self.path}: {total} samples in {self.duration_s:.1f} s, "
            f"{missing} missing (seq gaps), {self.invalid} undecodable"
        )
        return "\n".join(lines)


class _CsvSink:
    """One CSV file per key expression, columns from :func:`topics.csv_columns`."""

    def __init__(self, directory: str) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._files: dict[str, tuple[IO[str], csv.DictWriter[str]]] = {}
        self._stack = contextlib.ExitStack()

    def write(self, key: str, topic: str | None, payload: dict[str, Any]) -> None:
        row = topics.flatten(topic, payload)
        entry = self._files.get(key)
        if entry is None:
            cols = topics.csv_columns(topic) if topic in topics.TOPICS else list(row)
            name = self.dir / (key.replace("/", "_") + ".csv")
            fh = self._stack.enter_context(open(name, "w", newline=""))
            writer = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
            writer.writeheader()
            entry = self._files[key] = (fh, writer)
        entry[1].writerow(
            {k: json.dumps(v) if isinstance(v, dict | list) else v for k, v in row.items()}
        )

    def close(self) -> None:
        self._stack.close()


class Recorder:
    """Records ``qfsitl/**`` (or one vehicle) from a zenoh session to MCAP.

    :param zsession: open zenoh session (not closed by the recorder).
    :param out: MCAP file path.
    :param vehicle: record only this vehicle (None: all).
    :param csv_dir: also write one CSV per key expression into this directory.
    :param max_buffer_bytes: payload bytes held in memory at most while writing is deferred.
    :param defer_above_bytes_s: arrival rate [B/s] above which writing waits (0: always).
    :param arm_length_m: also write the Foxglove scene channels
        (:mod:`qfsitl.telemetry.foxglove_scene`, the live server's conversion) of vehicles of
        this arm length; None: only the telemetry topics.
    """

    def __init__(
        self,
        zsession: zenoh.Session,
        out: str,
        *,
        vehicle: str | None = None,
        csv_dir: str | None = None,
        max_buffer_bytes: int = DEFAULT_MAX_BUFFER_BYTES,
        defer_above_bytes_s: float = DEFER_ABOVE_BYTES_S,
        arm_length_m: float | None = None,
    ) -> None:
        self.path = out
        self.max_buffer_bytes = max_buffer_bytes
        self.defer_above_bytes_s = defer_above_bytes_s
        self._session = zsession
        self._sub_key = topics.subscription(vehicle)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._closing = contextlib.ExitStack()
        self._fh = self._closing.enter_context(open(out, "wb"))
        self._writer = Writer(self._fh)
        self._writer.start(profile="", library=LIBRARY)
        self._writer.add_metadata(
            "qfsitl.recording",
            {"subscription": self._sub_key, "started_wall_s": repr(time.time())},
        )
        self._fh.flush()  # a valid (empty) recording on disk before the first sample
        self._csv = _CsvSink(csv_dir) if csv_dir else None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._scenes = None if arm_length_m is None else Scenes(arm_length_m, incremental=True)
        self._stats: dict[str, KeyStats] = {}
        self._invalid = 0
        self._t0 = time.monotonic()
        self._last_arrival_ns = 0
        # writer thread state: payloads held back (journaled) and the arrival rate
        self._pending: collections.deque[tuple[int, tuple[str, bytes, int]]] = (
            collections.deque())
        self._pending_bytes = 0
        self._journal_id = 0
        self._arrivals: collections.deque[tuple[float, int]] = collections.deque()
        self._window_bytes = 0
        self._last_flush = time.monotonic()
        self._dirty = False
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        put = self._queue.put

        def on_sample(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            self._last_arrival_ns = now
            put((str(sample.key_expr), sample.payload.to_bytes(), now))

        self._subscriber = zsession.declare_subscriber(self._sub_key, on_sample)
        self._summary: RecordingSummary | None = None

    def counts(self) -> dict[str, int]:
        """Samples written so far per key expression."""
        return {k: s.count for k, s in self._stats.items()}

    def stop(self, quiet_s: float = 0.3, grace_s: float = 2.0) -> RecordingSummary:
        """Stop listening, write everything that arrived, finalize the file.

        Samples already sent may still sit in socket buffers when stop is asked for (the
        zenoh callbacks lag under load), so the subscriber stays until no sample came for
        ``quiet_s`` [s], ``grace_s`` [s] at most.
        """
        if self._summary is not None:
            return self._summary
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline:
            if time.time_ns() - self._last_arrival_ns >= quiet_s * 1e9:
                break
            time.sleep(min(0.05, quiet_s))
        self._subscriber.undeclare()
        self._queue.put(_STOP)
        self._thread.join()
        self._writer.add_metadata(
            "qfsitl.summary",
            {
                k: json.dumps({"count": s.count, "missing": s.missing})
                for k, s in self._stats.items()
            },
        )
        self._writer.finish()
        self._closing.close()
        if self._csv is not None:
            self._csv.close()
        self._summary = RecordingSummary(
            self.path, dict(self._stats), self._invalid, time.monotonic() - self._t0
        )
        return self._summary

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            schema_id = 0
            schema = channel_schema(key)
            if schema is not None:
                schema_id = self._schemas.get(schema[0], 0)
                if not schema_id:
                    schema_id = self._writer.register_schema(
                        schema[0], SchemaEncoding.JSONSchema, schema[1])
                    self._schemas[schema[0]] = schema_id
            channel = self._writer.register_channel(key, MessageEncoding.JSON, schema_id)
            self._channels[key] = channel
        return channel

    def _write(self, key: str, data: bytes, recv_ns: int) -> None:
        """One MCAP message per sample (a payload may hold a batch of them)."""
        try:
            messages, skipped = payload_messages(key, data, recv_ns)
        except ValueError:
            self._invalid += 1
            return
        self._invalid += skipped
        try:
            topic: str | None = topics.parse_key(key)[1]
        except ValueError:
            topic = None
        channel = self._channel(key)
        stats = self._stats.setdefault(key, KeyStats())
        for payload, m in messages:
            self._writer.add_message(channel, log_time=m.log_time_ns, data=m.data,
                                     publish_time=m.publish_time_ns, sequence=m.sequence)
            stats.add(str(payload.get("source", "")), payload.get("seq"))
            if self._csv is not None:
                self._csv.write(key, topic, payload)
            if self._scenes is not None and topic is not None:
                self._write_scene(self._scenes, key, topic, payload, m)
        self._dirty = True

    def _write_scene(self, scenes: Scenes, key: str, topic: str, payload: dict[str, Any],
                     m: RecordedMessage) -> None:
        """The Foxglove messages of one sample, at the sample's times."""
        vehicle = topics.parse_key(key)[0]
        for fox_topic, message in scenes.add(vehicle, topic, payload):
            channel = self._channels.get(fox_topic)
            if channel is None:
                schema = type(message).get_schema()
                schema_id = self._schemas.get(schema.name, 0)
                if not schema_id:
                    schema_id = self._schemas[schema.name] = self._writer.register_schema(
                        schema.name, schema.encoding, schema.data)
                channel = self._channels[fox_topic] = self._writer.register_channel(
                    fox_topic, MessageEncoding.Protobuf, schema_id)
            self._writer.add_message(channel, log_time=m.log_time_ns, data=message.encode(),
                                     publish_time=m.publish_time_ns, sequence=m.sequence)

    def _deferring(self, now: float) -> bool:
        """Whether more than ``defer_above_bytes_s`` arrived over the last ``RATE_WINDOW_S``."""
        while self._arrivals and self._arrivals[0][0] < now - RATE_WINDOW_S:
            self._window_bytes -= self._arrivals.popleft()[1]
        return self._window_bytes / RATE_WINDOW_S > self.defer_above_bytes_s

    def _arrive(self, item: tuple[str, bytes, int], now: float) -> None:
        """Write one arrived payload now, or journal it and hold it back (keeping order)."""
        self._arrivals.append((now, len(item[1])))
        self._window_bytes += len(item[1])
        if self._pending or self._deferring(now):
            self._journal_id += 1
            self._fh.write(journal_record(self._journal_id, *item))
            self._pending.append((self._journal_id, item))
            self._pending_bytes += len(item[1])
            self._dirty = True
        else:
            self._write(*item)

    def _poll_arrivals(self) -> None:
        """Take what is queued without waiting (a stop request ends the loop after)."""
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is _STOP:
                self._stopping = True
                return
            self._arrive(item, time.monotonic())

    def _checkpoint(self, committed_through: int | None = None) -> None:
        """Finish the chunk, mark journaled payloads written, flush the file to the OS."""
        self._writer.flush()
        if committed_through is not None:
            self._fh.write(commit_record(committed_through))
            self._fh.flush()
        self._last_flush = time.monotonic()
        self._dirty = False

    def _drain(self, force: bool) -> None:
        """Write held-back payloads as messages, in arrival order, while the rate allows
        (all of them if ``force``); arrivals meanwhile are journaled, the file checkpointed
        every ``FLUSH_INTERVAL_S``."""
        through = None
        n = 0
        while self._pending:
            if not force and self._deferring(time.monotonic()):
                break
            jid, item = self._pending.popleft()
            self._pending_bytes -= len(item[1])
            self._write(*item)
            through = jid
            n += 1
            if n % _DRAIN_CHECK_EVERY == 0:
                self._poll_arrivals()
                if time.monotonic() - self._last_flush >= FLUSH_INTERVAL_S:
                    self._checkpoint(through)
                    through = None
        if through is not None:
            self._checkpoint(through)

    def _run(self) -> None:
        """Write what arrives, unless it arrives fast: then journal it and write it later.

        Writing MCAP costs ~6 µs a sample of Python; at lockstep speed (~40k samples/s) that
        is CPU the simulation needs (measured: it halves a lockstep run on two cores). So
        while more than ``defer_above_bytes_s`` arrived over the last ``RATE_WINDOW_S``,
        payloads are appended to the file as they came (one journal record per zenoh
        payload, ~300 B a sample, no decoding) and held in memory; they are written as
        messages once the rate drops (a lockstep burst ended), when ``max_buffer_bytes`` are
        waiting, or when :meth:`stop` is called. A real-time run (~0.5 MB/s) is written as it
        arrives. The window slides, so a burst of large batched payloads (publishers flush
        every 250 ms under load) does not look like a pause. Either way the file is flushed
        to the OS every ``FLUSH_INTERVAL_S``, so a killed recorder loses no more than that.
        """
        get = self._queue.get
        while not self._stopping:
            try:
                item = get(timeout=_POLL_S)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            now = time.monotonic()
            if item is not None:
                self._arrive(item, now)
            if self._pending and (self._pending_bytes >= self.max_buffer_bytes
                                  or not self._deferring(now)):
                self._drain(force=self._pending_bytes >= self.max_buffer_bytes)
            if self._dirty and time.monotonic() - self._last_flush >= FLUSH_INTERVAL_S:
                self._checkpoint()
        self._poll_arrivals()
        self._drain(force=True)


def samples_by_vehicle(found: Scan) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``{vehicle: {topic: [payload, ...]}}`` of what :func:`recording_file.scan` found, in
    file order; a message that is not a JSON object is skipped."""
    per_vehicle: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for m in found.messages:
        try:
            veh, topic = topics.parse_key(m.key)
            if topic.startswith(topics.FOXGLOVE_PREFIX):
                continue  # the scene channels (protobuf), not telemetry samples
            payload = decode(m.data)
        except ValueError:
            continue
        if isinstance(payload, dict):
            per_vehicle.setdefault(veh, {}).setdefault(topic, []).append(payload)
    return per_vehicle


def read_recording(path: str, vehicle: str | None = None) -> dict[str, list[dict[str, Any]]]:
    """Read an MCAP recording: ``{topic: [payload, ...]}`` in file order, for one vehicle.

    A file cut short (recorder killed) is read as far as it goes, journaled payloads
    included (:func:`recording_file.scan`); a message that is not a JSON object is skipped.
    RecordingError (a ValueError) if the file is not a recording.

    :param vehicle: which vehicle; None means the only one in the file (ValueError if the file
        holds several, naming them).
    """
    per_vehicle = samples_by_vehicle(scan(path))
    if vehicle is None:
        if len(per_vehicle) > 1:
            raise ValueError(f"{path} holds vehicles {sorted(per_vehicle)}: pass vehicle=")
        return next(iter(per_vehicle.values()), {})
    return per_vehicle.get(vehicle, {})


def recording_vehicles(path: str) -> list[str]:
    """Names of the vehicles a recording holds (RecordingError if it is not one)."""
    names = set()
    for key in scan(path).schemas:
        with contextlib.suppress(ValueError):
            names.add(topics.parse_key(key)[0])
    return sorted(names)


def cmd_record(args: argparse.Namespace) -> int:
    """``qfsitl record``: record until SIGINT/SIGTERM (or ``--duration``), print the summary."""
    if args.nice:  # the simulation's processes come first; a recorder can wait (it buffers)
        with contextlib.suppress(OSError):
            os.nice(args.nice)
    zsession = session.session_from_args(args, "tool")
    try:
        with lifecycle.stop_on_signals() as stop:
            rec = Recorder(zsession, args.out, vehicle=args.vehicle, csv_dir=args.csv,
                           defer_above_bytes_s=args.defer_above * 1e6,
                           arm_length_m=getattr(args, "arm_length_m", None))
            try:
                print(
                    f"qfsitl record: recording {topics.subscription(args.vehicle)} to "
                    f"{args.out} (Ctrl-C to stop)",
                    file=sys.stderr,
                    flush=True,
                )
                lifecycle.wait(stop, args.duration)
            finally:
                summary = rec.stop()
        print(summary.format(), flush=True)
    finally:
        zsession.close()
    return 0


def add_record_args(parser: argparse.ArgumentParser) -> None:
    """Options of ``qfsitl record``."""
    parser.add_argument("--out", required=True, metavar="FILE.mcap", help="MCAP file to write")
    parser.add_argument("--vehicle", default=None, help="record only this vehicle")
    parser.add_argument("--csv", default=None, metavar="DIR", help="also write CSV per topic")
    parser.add_argument(
        "--defer-above",
        type=float,
        default=DEFER_ABOVE_BYTES_S / 1e6,
        metavar="MB_S",
        help="while samples arrive faster than this [MB/s], journal them and write them as "
        "messages later (default %(default)g; 0: always)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds of wall time (default: until Ctrl-C/SIGTERM)",
    )
    parser.add_argument(
        "--nice",
        type=int,
        default=DEFAULT_NICE,
        metavar="N",
        help="lower the recorder's scheduling priority by N (default %(default)s: the "
        "simulation's processes get the CPU first, the recorder journals what it cannot "
        "write at once; 0: unchanged)",
    )
    session.add_zenoh_args(parser)
