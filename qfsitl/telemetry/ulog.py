"""A ULog writer: PX4's log file format, as its specification (PX4 docs, "ULog File Format",
dev_log/ulog_file_format) describes it.

Layout: a 16-byte header (magic ``ULog`` 0x01 0x12 0x35, version 1, start timestamp [µs]),
then messages, each ``uint16 msg_size, uint8 msg_type`` and its body, little-endian:

- definitions: ``B`` flag bits (first, right after the header), ``F`` formats, ``I`` info,
  ``P`` parameters;
- data: ``A`` subscription (multi id, msg id, topic name), ``D`` data (msg id, the fields
  packed without padding, in the format's order), ``L`` logged strings (level as the ASCII
  digit '0'..'7', timestamp [µs], text).

Timestamps are microseconds; qfsitl writes the simulated time.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any, BinaryIO

from qfsitl.telemetry.px4_msgs import MsgField, ulog_fields

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
_MSG_HEAD = struct.Struct("<HB")

#: ULog type -> struct code
_CODES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i",
    "uint32_t": "I", "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d",
    "bool": "?", "char": "c",
}
_INT_LIMITS = {"b": 2**7, "B": 2**8, "h": 2**15, "H": 2**16, "i": 2**31, "I": 2**32,
               "q": 2**63, "Q": 2**64}

#: log levels of ``L`` messages (syslog's, as PX4 writes them)
LEVEL_ERR = 3
LEVEL_WARNING = 4
LEVEL_INFO = 6

Value = float | int | bool | Sequence[float | int | bool]


def _cell(code: str, value: Any) -> object:
    """A value that packs with ``code``: ints clamped to the type, bad numbers to NaN/0
    (``value`` is anything a payload holds: ``float()``/``int()`` decide)."""
    if code == "f" or code == "d":
        try:
            return float(value)
        except (TypeError, ValueError):
            return math.nan
    if code == "?":
        return bool(value)
    if code == "c":
        return bytes([int(value) & 0xFF]) if isinstance(value, int) else b"\0"
    try:
        number = int(value)
    except (TypeError, ValueError, OverflowError):
        number = 0
    limit = _INT_LIMITS[code]
    low, high = (0, limit - 1) if code.isupper() else (-limit, limit - 1)
    return min(max(number, low), high)


class TopicFormat:
    """One message format: its ULog fields and how to pack a sample of it."""

    def __init__(self, name: str, fields: Sequence[MsgField]) -> None:
        self.name = name
        self.fields = tuple(fields)
        self._codes = [(f.name, _CODES[f.ulog_type.split("[")[0]], f.length) for f in fields]
        self._struct = struct.Struct("<" + "".join(
            c * (n or 1) for _, c, n in self._codes))
        self._defaults = {f.name: (0 if f.length is None else [0] * f.length) for f in fields}

    @property
    def format_text(self) -> str:
        """The ``F`` message body: ``name:type field;type field;...``."""
        return self.name + ":" + "".join(f"{f.ulog_type} {f.name};" for f in self.fields)

    @property
    def size(self) -> int:
        """Bytes of one packed sample."""
        return self._struct.size

    def pack(self, values: dict[str, Value]) -> bytes:
        """Pack a sample; fields missing from ``values`` are 0 (arrays: zeros). A name the
        topic does not have is an error of the exporter (its topic definitions drifted from
        the values it fills in), never silently dropped."""
        unknown = values.keys() - self._defaults.keys()
        if unknown:
            raise ValueError(f"{self.name} has no field {', '.join(sorted(unknown))}")
        cells: list[object] = []
        for name, code, length in self._codes:
            value = values.get(name, self._defaults[name])
            if length is None:
                cells.append(_cell(code, value))
            else:
                items = list(value) if isinstance(value, list | tuple) else []
                items = (items + [0] * length)[:length]
                cells.extend(_cell(code, v) for v in items)
        return self._struct.pack(*cells)


class ULogWriter:
    """Writes a ULog file: definitions first (:meth:`info`, :meth:`parameter`,
    :meth:`add_format`), then :meth:`subscribe`, :meth:`data` and :meth:`log` in time order."""

    def __init__(self, fh: BinaryIO, start_timestamp_us: int = 0) -> None:
        self._fh = fh
        self._formats: dict[str, TopicFormat] = {}
        self._msg_ids: dict[tuple[str, int], int] = {}
        self._in_data = False
        fh.write(MAGIC + bytes([VERSION]) + struct.pack("<Q", max(0, int(start_timestamp_us))))
        # flag bits: no compat/incompat flags, no appended data
        self._message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))

    def _message(self, kind: str, body: bytes) -> None:
        if len(body) > 0xFFFF:
            raise ValueError(f"ULog message {kind!r} of {len(body)} bytes exceeds 65535")
        self._fh.write(_MSG_HEAD.pack(len(body), ord(kind)) + body)

    def _definition(self) -> None:
        if self._in_data:
            raise RuntimeError("ULog definitions must precede the data section")

    def info(self, key: str, value: str | int) -> None:
        """An ``I`` message: ``char[N] key`` for strings, ``int32_t key`` for ints."""
        self._definition()
        if isinstance(value, str):
            raw = value.encode()
            self._key_value("I", f"char[{len(raw)}] {key}", raw)
        else:
            self._key_value("I", f"int32_t {key}", struct.pack("<i", int(value)))

    def parameter(self, name: str, value: float | int) -> None:
        """A ``P`` message: ``int32_t NAME`` for ints, ``float NAME`` otherwise."""
        self._definition()
        if isinstance(value, int) and not isinstance(value, bool):
            self._key_value("P", f"int32_t {name}", struct.pack("<i", value))
        else:
            self._key_value("P", f"float {name}", struct.pack("<f", float(value)))

    def _key_value(self, kind: str, key: str, value: bytes) -> None:
        raw = key.encode()
        self._message(kind, bytes([len(raw)]) + raw + value)

    def add_format(self, topic: str, message: str) -> TopicFormat:
        """An ``F`` message for ``topic`` with the fields of PX4's ``message`` definition."""
        self._definition()
        fmt = self._formats.get(topic)
        if fmt is None:
            fmt = self._formats[topic] = TopicFormat(topic, ulog_fields(message))
            self._message("F", fmt.format_text.encode())
        return fmt

    def subscribe(self, topic: str, multi_id: int = 0) -> int:
        """An ``A`` message; returns the msg id the topic's data is written with."""
        self._in_data = True
        key = (topic, multi_id)
        msg_id = self._msg_ids.get(key)
        if msg_id is None:
            msg_id = self._msg_ids[key] = len(self._msg_ids)
            self._message("A", struct.pack("<BH", multi_id, msg_id) + topic.encode())
        return msg_id

    def data(self, topic: str, values: dict[str, Value], multi_id: int = 0) -> None:
        """A ``D`` message of ``topic`` (subscribed on first use)."""
        msg_id = self.subscribe(topic, multi_id)
        self._message("D", struct.pack("<H", msg_id) + self._formats[topic].pack(values))

    def log(self, level: int, timestamp_us: int, text: str) -> None:
        """An ``L`` message (logged string), ``level`` 0..7 written as its ASCII digit."""
        self._in_data = True
        raw = text.encode()[:60000]
        self._message("L", struct.pack("<BQ", ord(str(min(max(level, 0), 7))),
                                       max(0, int(timestamp_us))) + raw)
