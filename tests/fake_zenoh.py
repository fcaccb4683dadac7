"""Stand-ins for a zenoh session in recorder tests (no zenoh, no sockets)."""

from __future__ import annotations

from typing import Any


class CaptureSession:
    """Hands the recorder's subscriber callback to the test."""

    def __init__(self) -> None:
        self.callback: Any = None

    def declare_subscriber(self, _key: str, callback: Any) -> Any:
        self.callback = callback

        class _Sub:
            def undeclare(self) -> None:
                pass

        return _Sub()


class Sample:
    """A received zenoh sample: key and payload bytes."""

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key

        class _Payload:
            def to_bytes(self) -> bytes:
                return data

        self.payload = _Payload()
