"""Seeded link impairment: loss, delay, jitter, duplication and reordering of datagrams.

What ``netem`` does to a network interface, done to the datagrams one process sends (egress),
so that giving both processes the options impairs both directions. Pure: no sockets, no
clocks (the caller passes the time, seconds of any monotonic clock); the sender at the edge
is :mod:`qfsitl.mavlink.egress`.

Per datagram handed to ``submit`` (five uniform draws each, always, so the loss pattern of a
seed does not depend on the other settings):

- **loss**: dropped with probability ``loss``;
- **delay**: due ``delay_ms`` + a jitter uniform in ±``jitter_ms`` later, clipped at 0 (with
  jitter, datagrams sent less than 2·``jitter_ms`` apart may swap, as with netem);
- **duplication**: with probability ``duplicate`` a copy follows, with a delay of its own;
- **reordering**: with probability ``reorder`` it is held back and released right after the
  next datagram to the same destination (at that one's due time), or ``REORDER_HOLD_S``
  after its own due time if none comes. One datagram per destination is held at a time:
  while one is, the next is never held (it is the one that overtakes).

The decisions are a function of the seed, the stream name and the sequence of datagrams
submitted (not of their times): ``LinkImpairment(config, stream)`` draws from
``random.Random(f"{seed}:{stream}")``, so each link of each process has a stream of its own
from one ``--link-seed``.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, fields

Address = tuple[str, int]

#: how long a datagram picked for reordering waits for one to overtake it, after its own due
#: time [s] (a few control periods at 250 Hz; then it goes out, late but not reordered)
REORDER_HOLD_S = 0.010
PROBABILITIES = ("loss", "duplicate", "reorder")
DURATIONS_MS = ("delay_ms", "jitter_ms")


class ImpairmentError(ValueError):
    """A setting out of range: ``field`` names it, ``reason`` says what it must be."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        super().__init__(f"{field} {value!r}: {reason}")
        self.field = field
        self.value = value
        self.reason = reason


@dataclass(frozen=True)
class ImpairmentConfig:
    """What is done to every datagram sent; all zero (the default): nothing."""

    loss: float = 0.0  # probability a datagram is dropped, 0..1
    delay_ms: float = 0.0  # one-way delay added to every datagram [ms], >= 0
    jitter_ms: float = 0.0  # the delay varies uniformly within ±jitter_ms [ms], >= 0
    duplicate: float = 0.0  # probability a datagram is sent twice, 0..1
    reorder: float = 0.0  # probability a datagram is held back behind the next one, 0..1
    seed: int = 0  # with the stream name, fixes every decision

    def __post_init__(self) -> None:
        for name in PROBABILITIES:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):  # NaN fails too
                raise ImpairmentError(name, v, "a probability must be within 0..1")
        for name in DURATIONS_MS:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ImpairmentError(name, v, "a duration must be finite and >= 0 ms")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ImpairmentError("seed", self.seed, "a seed must be an integer")

    @property
    def active(self) -> bool:
        """True if anything at all is done to the datagrams."""
        return any(getattr(self, f.name) for f in fields(self) if f.name != "seed")


class LinkImpairment:
    """The impairment of one stream of datagrams: ``submit`` them, send what is ``due``."""

    def __init__(self, config: ImpairmentConfig, stream: str = "") -> None:
        self.config = config
        self._rng = random.Random(f"{config.seed}:{stream}")
        self._delay_s = config.delay_ms * 1e-3
        self._jitter_s = config.jitter_ms * 1e-3
        self._queue: list[tuple[float, int, Address, bytes]] = []  # (due s, order, addr, data)
        self._held: dict[Address, tuple[float, bytes]] = {}  # addr -> (own due s, data)
        self._order = 0
        self.counters = {"submitted": 0, "dropped": 0, "duplicated": 0, "delayed": 0,
                         "reordered": 0, "reorder_expired": 0}

    def _due_after(self, now_s: float, u: float) -> float:
        """The due time of a datagram submitted at ``now_s`` for the uniform draw ``u``."""
        delay = self._delay_s + self._jitter_s * (2.0 * u - 1.0)
        if delay > 0.0:
            self.counters["delayed"] += 1
            return now_s + delay
        return now_s

    def _push(self, due_s: float, addr: Address, data: bytes) -> None:
        self._order += 1
        heapq.heappush(self._queue, (due_s, self._order, addr, data))

    def submit(self, data: bytes, addr: Address, now_s: float) -> None:
        """One datagram for ``addr``, sent at ``now_s`` [s]: dropped, queued, held back."""
        c = self.config
        r = self._rng.random
        u_loss, u_dup, u_reorder, u_delay, u_copy = r(), r(), r(), r(), r()
        self.counters["submitted"] += 1
        due = self._due_after(now_s, u_delay) if u_loss >= c.loss else now_s
        if u_loss < c.loss:
            self.counters["dropped"] += 1
        else:
            held = addr not in self._held and u_reorder < c.reorder
            if held:
                self._held[addr] = (due, data)
            else:
                self._push(due, addr, data)
            if u_dup < c.duplicate:
                self.counters["duplicated"] += 1
                self._push(self._due_after(now_s, u_copy), addr, data)
            if held:
                return
        waiting = self._held.pop(addr, None)
        if waiting is not None:  # the one held back goes right after this one
            self.counters["reordered"] += 1
            self._push(max(waiting[0], due), addr, waiting[1])

    def _expire(self, now_s: float) -> None:
        """Release the held datagrams nothing overtook within ``REORDER_HOLD_S``."""
        for addr, (due, data) in list(self._held.items()):
            if due + REORDER_HOLD_S <= now_s:
                del self._held[addr]
                self.counters["reorder_expired"] += 1
                self._push(due + REORDER_HOLD_S, addr, data)

    def due(self, now_s: float) -> list[tuple[Address, bytes]]:
        """The datagrams due by ``now_s``, in the order they go out."""
        if self._held:
            self._expire(now_s)
        q = self._queue
        out = []
        while q and q[0][0] <= now_s:
            _, _, addr, data = heapq.heappop(q)
            out.append((addr, data))
        return out

    def next_due_s(self) -> float:
        """When the next datagram is due [s] (``math.inf`` if none is waiting)."""
        nxt = self._queue[0][0] if self._queue else math.inf
        for due, _ in self._held.values():
            nxt = min(nxt, due + REORDER_HOLD_S)
        return nxt

    def pending(self) -> int:
        """Datagrams waiting (queued or held back)."""
        return len(self._queue) + len(self._held)
