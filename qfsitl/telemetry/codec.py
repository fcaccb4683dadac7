"""JSON encoding of payloads: orjson when installed (about 10x faster), else the stdlib.

Non-finite floats (NaN, inf) are written as ``null`` either way, so every payload is valid
JSON for any reader (MCAP viewers included).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from types import ModuleType
from typing import Any

orjson: ModuleType | None  # the module, or None when it is not installed
try:
    import orjson
except ImportError:  # pragma: no cover - optional speed-up
    orjson = None

_ORJSON_OPTIONS = 0 if orjson is None else orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [_nan_to_none(v) for v in value]
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    return value


def _default(value: Any) -> Any:
    """Stdlib fallback for numpy values nested in lists, tuples and dicts."""
    tolist = getattr(value, "tolist", None)
    if tolist is None:
        raise TypeError(f"{type(value).__name__} is not JSON serializable")
    return tolist()


def encode(payload: Mapping[str, Any]) -> bytes:
    """Serialize a payload to compact JSON bytes; NaN and infinities become ``null``.

    With orjson the bytes are a copy of exactly their length: the object ``orjson.dumps``
    returns keeps the 4 kB block its writer started with (glibc's ``malloc_usable_size`` of a
    226-byte result: 4104), so every sample a publisher's queue held cost 4 kB of heap,
    and the heap kept the peak once freed (a queue's largest backlog ever, seen as a step
    in a soak's RSS, issue 23). The copy (small: Python's own allocator) costs < 1 µs.
    """
    if orjson is not None:
        return bytes(memoryview(orjson.dumps(payload, option=_ORJSON_OPTIONS)))
    try:
        return json.dumps(
            payload, separators=(",", ":"), allow_nan=False, default=_default
        ).encode()
    except ValueError:
        clean = _nan_to_none(json.loads(json.dumps(payload, default=_default)))
        return json.dumps(clean, separators=(",", ":")).encode()


def decode(data: bytes) -> Any:
    """Parse JSON bytes (also accepts the non-standard NaN/Infinity tokens). ValueError if bad."""
    if orjson is not None:
        try:
            return orjson.loads(data)
        except orjson.JSONDecodeError:
            pass
    return json.loads(data)


def encode_batch(encoded_samples: list[bytes]) -> bytes:
    """One zenoh payload for several encoded samples of one topic: a JSON array."""
    return b"[" + b",".join(encoded_samples) + b"]"


def decode_samples(data: bytes) -> list[Any]:
    """The samples of a payload: a JSON array (a batch) or one JSON object. ValueError if bad.

    Each element is a full, self-describing sample (``schema``, ``version``, ``seq`` …).
    """
    value = decode(data)
    return value if isinstance(value, list) else [value]
