"""Test-only fuzz mutator: randomly damaged copies of MAVLink datagrams."""

from __future__ import annotations

import random


def mutate(datagram: bytes, rng: random.Random) -> bytes:
    """A randomly damaged copy of a datagram (bit flips, truncation, junk, splices).

    Used by the fuzz tests; deterministic for a seeded ``rng``.
    """
    b = bytearray(datagram)
    kind = rng.randrange(6)
    if kind == 0 and b:
        for _ in range(rng.randint(1, 4)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif kind == 1 and b:
        del b[rng.randrange(len(b)) :]
    elif kind == 2:
        b[0:0] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
    elif kind == 3:
        b += bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    elif kind == 4 and len(b) > 3:
        b[1] = rng.randrange(256)  # payload length
    else:
        b = bytearray(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    return bytes(b)
