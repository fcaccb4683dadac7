"""One sample from one zenoh session to another: does the path between them work?"""

from __future__ import annotations

import time

import zenoh


def relay_once(pub_session: zenoh.Session, sub_session: zenoh.Session, key: str, data: bytes,
               timeout_s: float = 10.0) -> list[bytes]:
    """Subscribe on ``sub_session``, wait for the match, put ``data`` from ``pub_session``;
    returns what arrived within ``timeout_s``."""
    got: list[bytes] = []
    sub = sub_session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    try:
        pub = pub_session.declare_publisher(key)
        deadline = time.monotonic() + timeout_s
        while not pub.matching_status.matching and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.02)
        pub.put(data)
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        sub.undeclare()
    return got
