"""Recorder: every ``qfsitl/**`` sample to an MCAP file (and optionally CSV), and a reader.

The zenoh callback only enqueues ``(key, payload bytes, receive time)``; a writer thread
decodes, writes MCAP (JSON message encoding, JSON Schema from :mod:`topics`, one channel per
key expression, ``log_time`` = receive wall time [ns], ``publish_time`` = simulated time
[ns], ``sequence`` = the payload's ``seq``) and counts samples and ``seq`` gaps per key and
source. :meth:`Recorder.stop` undeclares the subscriber, drains the queue and finalizes the
file, so whatever arrived is written.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import csv
import json
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import zenoh
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from qfsitl.telemetry import lifecycle, session, topics
from qfsitl.telemetry.codec import decode, decode_samples, encode

_STOP = object()
RATE_WINDOW_S = 1.0  # arrival rate measured over the last second (sliding)
DEFER_ABOVE_BYTES_S = 1e6  # above this arrival rate, writing waits (see Recorder._run)
_POLL_S = 0.1  # the writer re-checks the rate at least this often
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
    """

    def __init__(
        self,
        zsession: zenoh.Session,
        out: str,
        *,
        vehicle: str | None = None,
        csv_dir: str | None = None,
        max_buffer_bytes: int = DEFAULT_MAX_BUFFER_BYTES,
    ) -> None:
        self.path = out
        self.max_buffer_bytes = max_buffer_bytes
        self._session = zsession
        self._sub_key = topics.subscription(vehicle)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._closing = contextlib.ExitStack()
        self._fh = self._closing.enter_context(open(out, "wb"))
        self._writer = Writer(self._fh)
        self._writer.start(profile="", library="qfsitl")
        self._writer.add_metadata(
            "qfsitl.recording",
            {"subscription": self._sub_key, "started_wall_s": repr(time.time())},
        )
        self._csv = _CsvSink(csv_dir) if csv_dir else None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._stats: dict[str, KeyStats] = {}
        self._invalid = 0
        self._t0 = time.monotonic()
        self._last_arrival_ns = 0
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

    def _channel(self, key: str, topic: str | None) -> int:
        channel = self._channels.get(key)
        if channel is None:
            schema_id = 0
            if topic in topics.TOPICS:
                schema_id = self._schemas.get(topic, 0)
                if not schema_id:
                    t = topics.TOPICS[topic]
                    schema_id = self._writer.register_schema(
                        t.schema,
                        SchemaEncoding.JSONSchema,
                        json.dumps(topics.json_schema(topic)).encode(),
                    )
                    self._schemas[topic] = schema_id
            channel = self._writer.register_channel(key, MessageEncoding.JSON, schema_id)
            self._channels[key] = channel
        return channel

    def _write(self, key: str, data: bytes, recv_ns: int) -> None:
        """One MCAP message per sample (a payload may hold a batch of them)."""
        try:
            samples = decode_samples(data)
        except ValueError:
            self._invalid += 1
            return
        try:
            topic: str | None = topics.parse_key(key)[1]
        except ValueError:
            topic = None
        channel = self._channel(key, topic)
        stats = self._stats.setdefault(key, KeyStats())
        single = len(samples) == 1
        for payload in samples:
            if not isinstance(payload, dict):
                self._invalid += 1
                continue
            t_sim = payload.get("t_sim_s")
            t_wall = payload.get("t_wall_s")
            seq = payload.get("seq")
            publish_ns = int(t_sim * 1e9) if isinstance(t_sim, int | float) and t_sim >= 0 else 0
            # log time: when the sample was published (wall clock), else when it arrived
            wall_ok = isinstance(t_wall, int | float) and t_wall > 0
            log_ns = int(t_wall * 1e9) if wall_ok else recv_ns
            self._writer.add_message(
                channel,
                log_time=log_ns,
                data=data if single else encode(payload),
                publish_time=publish_ns,
                sequence=seq if isinstance(seq, int) and 0 <= seq < 2**32 else 0,
            )
            stats.add(str(payload.get("source", "")), seq)
            if self._csv is not None:
                self._csv.write(key, topic, payload)

    def _run(self) -> None:
        """Write what arrives, unless it arrives fast: then keep it in memory for later.

        Writing MCAP costs ~6 µs a sample of Python; at lockstep speed (~40k samples/s) that
        is CPU the simulation needs (measured: it halves a lockstep run on two cores). So
        while more than ``DEFER_ABOVE_BYTES_S`` arrived over the last ``RATE_WINDOW_S``,
        payloads wait in memory (as they came: ~300 B a sample) and are written once the rate
        drops (a lockstep burst ended), when ``max_buffer_bytes`` are waiting, or when
        :meth:`stop` is called. A real-time run (~0.5 MB/s) is written as it arrives. The
        window slides, so a burst of large batched payloads (publishers flush every 250 ms
        under load) does not look like a pause.
        """
        get = self._queue.get
        backlog: list[tuple[str, bytes, int]] = []
        backlog_bytes = 0
        arrivals: collections.deque[tuple[float, int]] = collections.deque()
        window_bytes = 0
        while True:
            try:
                item = get(timeout=_POLL_S)
            except queue.Empty:
                item = None
            if item is _STOP:
                for waiting in backlog:
                    self._write(*waiting)
                return
            now = time.monotonic()
            if item is not None:
                backlog.append(item)
                backlog_bytes += len(item[1])
                arrivals.append((now, len(item[1])))
                window_bytes += len(item[1])
            while arrivals and arrivals[0][0] < now - RATE_WINDOW_S:
                window_bytes -= arrivals.popleft()[1]
            rate = window_bytes / RATE_WINDOW_S
            if rate <= DEFER_ABOVE_BYTES_S or backlog_bytes >= self.max_buffer_bytes:
                for waiting in backlog:
                    self._write(*waiting)
                backlog.clear()
                backlog_bytes = 0


def read_recording(path: str, vehicle: str | None = None) -> dict[str, list[dict[str, Any]]]:
    """Read an MCAP recording: ``{topic: [payload, ...]}`` in arrival order, for one vehicle.

    :param vehicle: which vehicle; None means the only one in the file (ValueError if the file
        holds several, naming them).
    """
    per_vehicle: dict[str, dict[str, list[dict[str, Any]]]] = {}
    with open(path, "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            try:
                veh, topic = topics.parse_key(channel.topic)
            except ValueError:
                continue
            per_vehicle.setdefault(veh, {}).setdefault(topic, []).append(decode(message.data))
    if vehicle is None:
        if len(per_vehicle) > 1:
            raise ValueError(f"{path} holds vehicles {sorted(per_vehicle)}: pass vehicle=")
        return next(iter(per_vehicle.values()), {})
    return per_vehicle.get(vehicle, {})


def recording_vehicles(path: str) -> list[str]:
    """Names of the vehicles a recording holds."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    names = set()
    for channel in summary.channels.values() if summary else []:
        with contextlib.suppress(ValueError):
            names.add(topics.parse_key(channel.topic)[0])
    return sorted(names)


def cmd_record(args: argparse.Namespace) -> int:
    """``qfsitl record``: record until SIGINT/SIGTERM (or ``--duration``), print the summary."""
    zsession = session.session_from_args(args, "tool")
    try:
        with lifecycle.stop_on_signals() as stop:
            rec = Recorder(zsession, args.out, vehicle=args.vehicle, csv_dir=args.csv)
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
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds of wall time (default: until Ctrl-C/SIGTERM)",
    )
    session.add_zenoh_args(parser)
