"""The recording file: MCAP, plus qfsitl's journal records, read even when cut short.

``qfsitl record`` writes standard MCAP (chunks of JSON messages, JSON schemas, a summary at
the end). Two things make a file survive the recorder being killed (SIGKILL, power cut of
the process, OOM):

* chunks are finished and flushed to the OS at least every :data:`FLUSH_INTERVAL_S`, so a
  killed recorder leaves a file whose data section is complete up to the last flush;
* while samples are held back (a lockstep burst, see ``Recorder._run``) each zenoh payload is
  appended as it came, in a private **journal record** (opcode :data:`OP_JOURNAL`, in the
  range the MCAP specification reserves for application extensions, 0x80-0xFF, which every
  MCAP reader skips); once those payloads have been written as messages and flushed, a
  **commit record** (:data:`OP_COMMIT`) says so. Journal records not committed when the file
  ends are the samples that had not been written yet: :func:`scan` returns them as messages.

:func:`scan` reads record by record from the start, like the mcap library's non-seeking
reader, and stops where the file stops (a record cut short, a missing footer/summary);
:func:`recover` rewrites what it finds into a complete MCAP file with a summary. A file that
is not MCAP (empty, garbage, another format) raises :class:`RecordingError`, one line.
"""

from __future__ import annotations

import io
import json
import os
import struct
from dataclasses import dataclass, field
from typing import IO, Any, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from qfsitl.telemetry import topics
from qfsitl.telemetry.codec import decode_samples, encode

MAGIC = b"\x89MCAP0\r\n"
FLUSH_INTERVAL_S = 0.5  # chunks finished and the file flushed at least this often [s]
OP_JOURNAL = 0x80  # u64 id, u64 receive time [ns], u32 key length, key, payload as received
OP_COMMIT = 0x81  # u64 id: every journal record up to this id is written as messages
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length (the MCAP record framing)
_JOURNAL_HEAD = struct.Struct("<QQI")
_COMMIT = struct.Struct("<Q")
LIBRARY = "qfsitl"


class RecordingError(ValueError):
    """The file is not a readable recording; the message is one line."""


class RecordedMessage(NamedTuple):
    """One sample as an MCAP message: key expression, JSON bytes, times [ns], sequence."""

    key: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int


def message_fields(payload: dict[str, Any], recv_ns: int) -> tuple[int, int, int]:
    """(log time, publish time [ns], sequence) of a sample's MCAP message.

    Log time is when the sample was published (its ``t_wall_s``), else when it arrived;
    publish time its simulated time ``t_sim_s`` (0 if none); sequence its ``seq`` if it fits
    in u32, else 0.
    """
    t_sim = payload.get("t_sim_s")
    t_wall = payload.get("t_wall_s")
    seq = payload.get("seq")
    return (
        int(t_wall * 1e9) if isinstance(t_wall, int | float) and 0 < t_wall < 2**63 / 1e9
        else recv_ns,
        int(t_sim * 1e9) if isinstance(t_sim, int | float) and 0 <= t_sim < 2**63 / 1e9 else 0,
        seq if isinstance(seq, int) and 0 <= seq < 2**32 else 0,
    )


def channel_schema(key: str) -> tuple[str, bytes] | None:
    """(schema name, JSON Schema bytes) of the topic of ``key``; None for unknown topics."""
    try:
        topic = topics.parse_key(key)[1]
    except ValueError:
        return None
    if topic not in topics.TOPICS:
        return None
    return topics.TOPICS[topic].schema, json.dumps(topics.viewer_json_schema(topic)).encode()


def payload_messages(key: str, data: bytes, recv_ns: int
                     ) -> tuple[list[tuple[dict[str, Any], RecordedMessage]], int]:
    """The samples of one zenoh payload (one sample, or a JSON array of them) as messages.

    Returns ([(sample, message), ...], elements skipped because they are not objects);
    ValueError if the payload is not JSON.
    """
    samples = decode_samples(data)
    single = len(samples) == 1
    out = []
    for payload in samples:
        if isinstance(payload, dict):
            log_ns, pub_ns, seq = message_fields(payload, recv_ns)
            out.append((payload, RecordedMessage(key, data if single else encode(payload),
                                                 log_ns, pub_ns, seq)))
    return out, len(samples) - len(out)


def journal_record(journal_id: int, key: str, data: bytes, recv_ns: int) -> bytes:
    """The bytes of one journal record (MCAP framing: opcode, u64 length, body)."""
    key_b = key.encode()
    body_len = _JOURNAL_HEAD.size + len(key_b) + len(data)
    return (_RECORD_HEAD.pack(OP_JOURNAL, body_len)
            + _JOURNAL_HEAD.pack(journal_id, recv_ns, len(key_b)) + key_b + data)


def commit_record(journal_id: int) -> bytes:
    """The bytes of a commit record: journal records up to ``journal_id`` are messages now."""
    return _RECORD_HEAD.pack(OP_COMMIT, _COMMIT.size) + _COMMIT.pack(journal_id)


@dataclass
class Scan:
    """What :func:`scan` found: messages in file order (committed journal ones excluded,
    uncommitted ones appended, each at most once), channel schemas, and how the file ends."""

    path: str
    messages: list[RecordedMessage] = field(default_factory=list)
    schemas: dict[str, tuple[str, bytes] | None] = field(default_factory=dict)
    complete: bool = False  # the footer was reached
    stopped_at: int = 0  # byte offset where reading stopped
    problem: str = ""  # why reading stopped before a footer ("" if complete)
    from_journal: int = 0  # messages taken from uncommitted journal records
    undecodable: int = 0  # journal payloads that were not JSON

    def describe(self) -> str:
        """One line: how much was read and how the file ends."""
        if self.complete:
            return f"{self.path}: complete, {len(self.messages)} messages"
        return (f"{self.path}: {self.problem} at byte {self.stopped_at}; read "
                f"{len(self.messages)} messages ({self.from_journal} from the journal)")


def _read_exact(fh: IO[bytes], n: int) -> bytes | None:
    data = fh.read(n)
    return data if len(data) == n else None


class _Reader:
    """State of one scan: channels by id, messages, journal records not committed."""

    def __init__(self, result: Scan) -> None:
        self.result = result
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.journal: dict[int, tuple[str, bytes, int]] = {}

    def record(self, opcode: int, body: bytes) -> None:
        """Take one top-level record (ValueError/struct.error/McapError if malformed)."""
        if opcode == OP_JOURNAL:
            jid, recv_ns, key_len = _JOURNAL_HEAD.unpack_from(body)
            start = _JOURNAL_HEAD.size
            key = body[start:start + key_len].decode()
            self.journal[jid] = (key, body[start + key_len:], recv_ns)
        elif opcode == OP_COMMIT:
            (through,) = _COMMIT.unpack(body)
            for jid in [j for j in self.journal if j <= through]:
                del self.journal[jid]
        elif opcode == Opcode.CHUNK:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
            for rec in breakup_chunk(chunk, validate_crc=True):
                self.inner(rec)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            stream = ReadDataStream(io.BytesIO(body))
            if opcode == Opcode.SCHEMA:
                self.inner(Schema.read(stream))
            elif opcode == Opcode.CHANNEL:
                self.inner(Channel.read(stream))
            else:
                self.inner(Message.read(stream, len(body)))

    def inner(self, rec: Schema | Channel | Message | Any) -> None:
        """A schema, channel or message record (top level or from a chunk)."""
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
            schema = self.schemas.get(rec.schema_id)
            self.result.schemas.setdefault(
                rec.topic, (schema.name, schema.data) if schema else None)
        elif isinstance(rec, Message):
            channel = self.channels.get(rec.channel_id)
            if channel is not None:
                self.result.messages.append(RecordedMessage(
                    channel.topic, rec.data, rec.log_time, rec.publish_time, rec.sequence))

    def finish_journal(self) -> None:
        """Append the samples of journal records never committed (not yet messages)."""
        if not self.journal:
            return
        res = self.result
        # a crash between writing messages and committing them leaves both: keep one
        seen = {(m.key, m.publish_time_ns, m.sequence, m.data) for m in res.messages}
        for jid in sorted(self.journal):
            key, data, recv_ns = self.journal[jid]
            try:
                messages = [m for _, m in payload_messages(key, data, recv_ns)[0]]
            except ValueError:
                res.undecodable += 1
                continue
            res.schemas.setdefault(key, channel_schema(key))
            for m in messages:
                if (m.key, m.publish_time_ns, m.sequence, m.data) not in seen:
                    res.messages.append(m)
                    res.from_journal += 1


def scan(path: str) -> Scan:
    """Read a recording as far as it goes. RecordingError if it is not one (one line)."""
    result = Scan(str(path))
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open ({exc.strerror or exc})") from exc
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            raise RecordingError(f"{path}: empty file (0 bytes), not a recording")
        magic = fh.read(len(MAGIC))
        if magic != MAGIC:
            if MAGIC.startswith(magic):
                raise RecordingError(f"{path}: cut short inside the MCAP magic ({size} bytes)")
            raise RecordingError(f"{path}: not an MCAP file (no MCAP magic at the start)")
        reader = _Reader(result)
        offset = len(MAGIC)
        while True:
            head = _read_exact(fh, _RECORD_HEAD.size)
            if head is None:
                result.problem = "the file ends without a footer (recorder stopped early)"
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            if offset == len(MAGIC) and opcode != Opcode.HEADER:
                raise RecordingError(f"{path}: not an MCAP file (no header record)")
            if opcode == Opcode.FOOTER:
                result.complete = True
                break
            if length > size - offset - _RECORD_HEAD.size:
                result.problem = "the last record is cut short (recorder stopped early)"
                break
            body = fh.read(length)
            try:
                reader.record(opcode, body)
            except Exception as exc:  # any malformed record ends the readable data
                result.problem = f"damaged record (opcode {opcode:#04x}: {exc})"
                break
            offset += _RECORD_HEAD.size + length
        result.stopped_at = offset
    reader.finish_journal()
    return result


def recover(src: str, dst: str) -> Scan:
    """Rewrite what :func:`scan` reads from ``src`` as a complete MCAP file ``dst``."""
    found = scan(src)
    with open(dst, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library=LIBRARY)
        schema_ids: dict[str, int] = {}
        channels: dict[str, int] = {}
        for m in found.messages:
            channel = channels.get(m.key)
            if channel is None:
                schema = found.schemas.get(m.key) or channel_schema(m.key)
                # the Foxglove scene channels are protobuf, the telemetry topics JSON
                proto = f"/{topics.FOXGLOVE_PREFIX}" in m.key
                schema_id = 0
                if schema is not None:
                    schema_id = schema_ids.get(schema[0], 0)
                    if not schema_id:
                        schema_id = schema_ids[schema[0]] = writer.register_schema(
                            schema[0], "protobuf" if proto else SchemaEncoding.JSONSchema,
                            schema[1])
                channel = channels[m.key] = writer.register_channel(
                    m.key, MessageEncoding.Protobuf if proto else MessageEncoding.JSON,
                    schema_id)
            writer.add_message(channel, log_time=m.log_time_ns, data=m.data,
                               publish_time=m.publish_time_ns, sequence=m.sequence)
        writer.add_metadata("qfsitl.recovered", {"from": str(src), "note": found.describe()})
        writer.finish()
    return found
