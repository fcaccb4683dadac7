"""Non-blocking telemetry publisher: the caller encodes and appends, a thread sends.

``publish()`` builds the self-describing payload, encodes it to JSON bytes (orjson, ~1 µs)
and appends them to its topic's pending list, on the caller's thread; a background thread
periodically takes the pending lists and sends each topic's samples (at most ``max_batch`` at
a time) as one zenoh payload holding a JSON array of complete samples
(:func:`codec.decode_samples` reads either form), with congestion control BLOCK, so zenoh
itself never drops.

The period adapts to the load: ``batch_period_s`` (20 ms) while samples come slower than
``busy_rate_hz`` (a real-time run: ~1k samples/s, so a live monitor lags ≤ 20 ms),
``busy_batch_period_s`` (250 ms) when faster (a lockstep run: 15–20k samples/s a process).
Every flush wakes the thread, takes the GIL from the control loop and makes zenoh's own
threads (and each subscriber's) wake: measured on two cores, a recorder attached to a
lockstep run cost 15–20 % of its real-time factor with 20–100 ms flushes, and −4…8 % (noise
included) with 250 ms (``bench/telemetry.py``).

Nobody listening, nothing built: a sample of a stream topic (every topic but ``events`` and
``status``) is published only while zenoh reports a matching subscriber for its key (a
matching listener per topic keeps :meth:`TelemetryPublisher.wants` current); the callers ask
``wants(topic)`` before they build a sample's fields. A sample skipped that way consumes no
``seq`` and is not counted as published: what zenoh would have dropped for want of a route is
not made. Events and status are always published (rare; recordings align on events).

If ``queue_size`` samples are pending or in flight the sample is dropped and counted (its
``seq`` is consumed, so subscribers see the gap). ``publish()`` may be called from several
threads (a lock keeps ``seq`` and order consistent). Fields are encoded when ``publish()`` is
called (numpy arrays as they are, by orjson; others as lists).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from qfsitl.telemetry import topics
from qfsitl.telemetry.codec import encode, encode_batch

DEFAULT_BATCH_PERIOD_S = 0.02
"""Flush period [s] at low sample rates (live latency)."""
DEFAULT_BUSY_BATCH_PERIOD_S = 0.25
"""Flush period [s] while samples come at ``DEFAULT_BUSY_RATE_HZ`` or faster (lockstep)."""
DEFAULT_BUSY_RATE_HZ = 5000.0
"""Samples per wall second (all topics) from which the publisher counts as busy."""
DEFAULT_MAX_BATCH = 5000
"""Samples of one topic in one zenoh payload at most (~3 MB of state samples)."""
DEFAULT_QUEUE_SIZE = 100_000
"""Samples the publisher buffers before it drops (about 30 MB of small payloads)."""

_log = logging.getLogger("qfsitl.telemetry")


def _to_jsonable(value: Any) -> Any:
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    return tolist() if tolist is not None else value


def _matching(publisher: Any) -> bool:
    status = publisher.matching_status
    return bool(getattr(status, "matching", status))


#: topics published whether or not a subscriber matches (rare, and recordings align on them)
ALWAYS_PUBLISHED = frozenset({"events", "status"})


class TelemetryPublisher:
    """Publishes telemetry samples of one process under ``qfsitl/<vehicle>/<topic>``.

    :param session: an open zenoh session, or None for a disabled (no-op) publisher.
    :param vehicle: vehicle name (key expression segment).
    :param source: name of the publishing process, e.g. ``vehicle`` or ``offboard``.
    :param queue_size: samples buffered before dropping.
    :param decimate: per-topic factor N: publish one call in N (e.g. ``{"state": 10}``).
    :param clock: wall clock in seconds (Unix epoch), for ``t_wall_s``.
    :param batch_period_s: samples wait at most this long [s] to share a payload, while the
        publisher is not busy.
    :param busy_batch_period_s: the same, while samples come at ``busy_rate_hz`` or faster.
    :param busy_rate_hz: samples per wall second (all topics) from which the publisher is busy.
    :param max_batch: at most this many samples in one payload.
    """

    def __init__(
        self,
        session: zenoh.Session | None,
        vehicle: str,
        source: str,
        *,
        queue_size: int = DEFAULT_QUEUE_SIZE,
        decimate: Mapping[str, int] | None = None,
        clock: Callable[[], float] = time.time,
        batch_period_s: float = DEFAULT_BATCH_PERIOD_S,
        busy_batch_period_s: float = DEFAULT_BUSY_BATCH_PERIOD_S,
        busy_rate_hz: float = DEFAULT_BUSY_RATE_HZ,
        max_batch: int = DEFAULT_MAX_BATCH,
    ) -> None:
        self.vehicle = vehicle
        self.source = source
        self.batch_period_s = batch_period_s
        self.busy_batch_period_s = max(batch_period_s, busy_batch_period_s)
        self.busy_rate_hz = busy_rate_hz
        self.max_batch = max(1, int(max_batch))
        self._session = session
        self._clock = clock
        self._max = int(queue_size)
        self._decimate = {t: max(1, int(n)) for t, n in (decimate or {}).items() if int(n) > 1}
        self._schemas = {name: (t.schema, t.version) for name, t in topics.TOPICS.items()}
        self._keys = {t: topics.key(vehicle, t) for t in topics.TOPICS}
        self._calls: dict[str, int] = dict.fromkeys(topics.TOPICS, 0)
        self._seq: dict[str, int] = dict.fromkeys(topics.TOPICS, 0)
        self._sent: dict[str, int] = dict.fromkeys(topics.TOPICS, 0)
        self._dropped: dict[str, int] = dict.fromkeys(topics.TOPICS, 0)
        self._errors = 0
        self._warned: set[str] = set()
        self._enqueued = 0
        self._done = 0
        self._high_water = 0
        self._last_status: tuple[float, dict[str, int]] | None = None
        self._pending: dict[str, list[bytes]] = {t: [] for t in topics.TOPICS}
        self._wake = threading.Event()
        self._stopping = False
        self._lock = threading.Lock()
        self._closed = session is None
        self._thread: threading.Thread | None = None
        #: topic -> a subscriber matches it now (kept by matching listeners; see ``wants``)
        self._wanted: dict[str, bool] = dict.fromkeys(topics.TOPICS, session is not None)
        self._listeners: list[Any] = []
        if session is not None:
            self._publishers = {
                t: session.declare_publisher(
                    k,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                )
                for t, k in self._keys.items()
            }
            self._listeners = [self._watch(t) for t in self._keys if t not in ALWAYS_PUBLISHED]
            self._thread = threading.Thread(
                target=self._run, name=f"telemetry-{source}", daemon=True
            )
            self._thread.start()

    @property
    def enabled(self) -> bool:
        """True when samples go out (a session was given and close() not called)."""
        return not self._closed

    def _watch(self, topic: str) -> Any:
        """Keep ``_wanted[topic]`` current with a matching listener; its handle (None when the
        publisher has none, e.g. a test's stand-in: then the topic is always wanted)."""
        pub = self._publishers[topic]
        declare = getattr(pub, "declare_matching_listener", None)
        if declare is None:
            return None

        def changed(status: Any) -> None:
            self._wanted[topic] = bool(status.matching)

        listener = declare(changed)
        self._wanted[topic] = _matching(pub)  # after the listener: no change is missed
        return listener

    def wants(self, topic: str) -> bool:
        """True if a sample of ``topic`` published now would go out: the publisher is open
        and, for a stream topic, a subscriber matches (callers skip building the fields
        otherwise). Raises KeyError for an unknown topic."""
        return self._wanted[topic] and not self._closed

    def publish(self, topic: str, t_sim_s: float, **fields: Any) -> bool:
        """Queue one sample of ``topic`` at simulated time ``t_sim_s`` [s]; never blocks.

        Returns True if queued; False if disabled, nobody subscribes (``wants``), decimated
        away or dropped (queue full). Raises KeyError for an unknown topic.
        """
        if self._closed or not self._wanted[topic]:
            if topic not in self._calls:
                raise KeyError(topic)
            return False
        schema, version = self._schemas[topic]
        with self._lock:
            n = self._calls[topic]
            self._calls[topic] = n + 1
            every = self._decimate.get(topic)
            if every is not None and n % every:
                return False
            seq = self._seq[topic]
            self._seq[topic] = seq + 1
            depth = self._enqueued - self._done
            if depth >= self._max:
                self._dropped[topic] += 1
                return False
            payload = {
                "schema": schema,
                "version": version,
                "seq": seq,
                "t_sim_s": t_sim_s,
                "t_wall_s": self._clock(),
                "vehicle": self.vehicle,
                "source": self.source,
                **fields,
            }
            try:
                data = encode(payload)
            except (TypeError, ValueError):
                try:  # e.g. a numpy view orjson will not take as it is: plain lists
                    data = encode({k: _to_jsonable(v) for k, v in payload.items()})
                except (TypeError, ValueError) as exc:
                    self._errors += 1
                    if topic not in self._warned:
                        self._warned.add(topic)
                        _log.warning("telemetry %s/%s not sent: %s", self.vehicle, topic, exc)
                    return False
            if depth >= self._high_water:
                self._high_water = depth + 1
            self._enqueued += 1
            self._pending[topic].append(data)
        return True

    def event(self, t_sim_s: float, kind: str, text: str = "") -> bool:
        """Publish an ``events`` sample; ``kind`` is one of :data:`topics.EVENT_KINDS`."""
        return self.publish("events", t_sim_s, kind=kind, text=text)

    def publish_status(
        self,
        t_sim_s: float,
        counters: Mapping[str, int] | None = None,
        link: Mapping[str, Any] | None = None,
    ) -> bool:
        """Publish a ``status`` sample: this publisher's rates and counters, plus extras.

        Rates [Hz] are samples published per topic per wall second since the previous call.
        """
        now = self._clock()
        sent = self.counts()
        rates: dict[str, float] = {}
        if self._last_status is not None:
            t0, sent0 = self._last_status
            dt = max(now - t0, 1e-9)
            rates = {t: (sent[t] - sent0.get(t, 0)) / dt for t in sent}
        self._last_status = (now, sent)
        all_counters = {f"published.{t}": n for t, n in sent.items()}
        all_counters.update({f"dropped.{t}": n for t, n in self._dropped.items() if n})
        all_counters["queue_high_water"] = self._high_water
        all_counters.update(counters or {})
        return self.publish(
            "status", t_sim_s, rates_hz=rates, counters=all_counters, link=dict(link or {})
        )

    def counts(self) -> dict[str, int]:
        """Samples handed to zenoh per topic (every topic listed)."""
        return dict(self._sent)

    def dropped(self) -> dict[str, int]:
        """Samples dropped per topic because the queue was full."""
        return dict(self._dropped)

    def stats(self) -> dict[str, Any]:
        """Counters: sent, dropped, decimated-away calls, queue depth and high water, errors."""
        decimated = {
            t: self._calls[t] - self._seq[t] for t in self._calls if self._calls[t] - self._seq[t]
        }
        return {
            "sent": self.counts(),
            "dropped": self.dropped(),
            "decimated": decimated,
            "queue_depth": self._enqueued - self._done,
            "queue_high_water": self._high_water,
            "queue_size": self._max,
            "errors": self._errors,
        }

    def wait_for_subscribers(self, timeout_s: float, topic_names: list[str] | None = None) -> bool:
        """Wait up to ``timeout_s`` [s] until every topic has a matching subscriber."""
        if self._session is None:
            return False
        names = list(topic_names or topics.TOPICS)
        deadline = time.monotonic() + timeout_s
        while True:
            # The stub says bool, but zenoh 1.10 returns a MatchingStatus (always truthy).
            if all(_matching(self._publishers[t]) for t in names):
                for t in names:  # seen now: a listener's note may still be on its way
                    self._wanted[t] = True
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Send what is pending now; wait up to ``timeout_s`` [s] until it went to zenoh."""
        deadline = time.monotonic() + timeout_s
        target = self._enqueued
        self._wake.set()
        while self._done < target:
            if time.monotonic() >= deadline or self._thread is None:
                return False
            time.sleep(0.001)
        return True

    def close(self, timeout_s: float = 5.0) -> bool:
        """Flush (up to ``timeout_s`` [s]), stop the thread, undeclare. The session stays open.

        Returns True if everything queued was sent.
        """
        if self._thread is None:
            self._closed = True
            return True
        flushed = self.flush(timeout_s)
        self._closed = True
        self._stopping = True
        self._wake.set()
        self._thread.join(timeout_s)
        for handle in self._listeners:
            if handle is not None:
                with contextlib.suppress(zenoh.ZError):
                    handle.undeclare()
        for pub in self._publishers.values():
            with contextlib.suppress(zenoh.ZError):
                pub.undeclare()
        self._thread = None
        return flushed

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _send(self, topic: str, encoded: list[bytes]) -> None:
        data = encoded[0] if len(encoded) == 1 else encode_batch(encoded)
        try:
            self._publishers[topic].put(data)
            self._sent[topic] += len(encoded)
        except (zenoh.ZError, TypeError, ValueError) as exc:
            self._errors += len(encoded)
            if topic not in self._warned:
                self._warned.add(topic)
                _log.warning("telemetry %s/%s not sent: %s", self.vehicle, topic, exc)
        self._done += len(encoded)

    def _run(self) -> None:
        """Each period (or when :meth:`flush` asks): take the pending samples, one put per
        topic and batch; the next period is ``busy_batch_period_s`` if samples came at
        ``busy_rate_hz`` or faster since the previous flush, else ``batch_period_s``."""
        max_batch = self.max_batch
        period = self.batch_period_s
        since, counted = time.monotonic(), 0  # the rate is judged over >= half a period
        while True:
            self._wake.wait(period)
            self._wake.clear()
            stopping = self._stopping
            with self._lock:
                taken = {t: b for t, b in self._pending.items() if b}
                for t in taken:
                    self._pending[t] = []
            counted += sum(len(b) for b in taken.values())
            now = time.monotonic()
            if now - since >= 0.5 * self.batch_period_s:  # not after an early flush()
                busy = counted / (now - since) >= self.busy_rate_hz
                period = self.busy_batch_period_s if busy else self.batch_period_s
                since, counted = now, 0
            for topic, batch in taken.items():
                for i in range(0, len(batch), max_batch):
                    self._send(topic, batch[i:i + max_batch])
            if stopping:
                return
