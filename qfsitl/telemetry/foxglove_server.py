"""``qfsitl foxglove``: every vehicle heard on zenoh, live, on a Foxglove WebSocket server.

Built on Foxglove's official SDK (``foxglove-sdk``): its server speaks the Foxglove WebSocket
protocol on 127.0.0.1 (``ws://127.0.0.1:8765`` by default), advertises each channel with its
schema and sends a channel's messages only to the viewers subscribed to it. Channels:

- ``qfsitl/<vehicle>/<topic>``: each telemetry topic as it is published, JSON with the
  topic's JSON Schema (:func:`qfsitl.telemetry.topics.json_schema`);
- ``qfsitl/<vehicle>/foxglove/{tf,pose,scene,log}``: Foxglove's well-known schemas
  (:mod:`qfsitl.telemetry.foxglove_scene`, the same conversion the recorder writes).

The flight never waits for a viewer: the zenoh callback only appends the payload to a
bounded queue (the oldest payloads go first when the relay falls behind; counted), and the
SDK keeps a bounded backlog per viewer (``message_backlog_size``), dropping for a slow viewer
only. Viewers reach the SDK's server (on an internal loopback port) through
:mod:`qfsitl.telemetry.foxglove_guard` on the public port: a viewer that sends garbage, an
unknown op, subscribes to unknown channels or sends a huge frame gets the protocol's error
``status`` and is disconnected, alone (the SDK can close no single client itself).
A viewer that subscribes after the flight began gets the events it missed (the raw
``events`` and the typed ``log`` channel: :mod:`qfsitl.telemetry.foxglove_history`) from the
guard, once, then the live ones.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import sys
import threading
import time
from typing import Any

import foxglove
import zenoh
from foxglove import channels as fox_channels

from qfsitl.mavlink.ports import FOXGLOVE_PORT, LOOPBACK, ws_url
from qfsitl.telemetry import lifecycle, session, topics
from qfsitl.telemetry.codec import decode_samples, encode
from qfsitl.telemetry.foxglove_guard import REFUSALS, FoxgloveGuard
from qfsitl.telemetry.foxglove_history import EventHistory
from qfsitl.telemetry.foxglove_scene import KINDS, Scenes, topic_of

#: the telemetry topic of the events, and its typed Foxglove channel's kind (kept for late
#: viewers: ``qfsitl.telemetry.foxglove_history``)
EVENTS_TOPIC, EVENTS_KIND = "events", "log"

QUEUE_PAYLOADS = 20000  # zenoh payloads held for the relay thread at most
BACKLOG_MESSAGES = 200_000  # messages held per viewer by the SDK at most (a lockstep burst)
SCENE_WALL_PERIOD_S = 0.1  # live scenes at most 10 a second per vehicle
_CHANNEL_TYPES = {
    "tf": fox_channels.FrameTransformChannel,
    "pose": fox_channels.PoseInFrameChannel,
    "scene": fox_channels.SceneUpdateChannel,
    "log": fox_channels.LogChannel,
}
assert set(_CHANNEL_TYPES) == set(KINDS)


class FoxgloveRelay:
    """A Foxglove server fed by a zenoh subscription to ``qfsitl/**``.

    :param zsession: open zenoh session (not closed here).
    :param port: TCP port on 127.0.0.1 (0: any free one; see :attr:`port`).
    :param arm_length_m: the vehicles' arm length, to draw them.
    """

    def __init__(self, zsession: zenoh.Session, port: int = FOXGLOVE_PORT, *,
                 arm_length_m: float, name: str = "qfsitl") -> None:
        self._context = foxglove.Context()
        self._server = foxglove.start_server(  # internal: viewers come through the guard
            name=name, host=LOOPBACK, port=0, context=self._context,
            message_backlog_size=BACKLOG_MESSAGES)
        self.history = EventHistory()
        try:
            self.guard = FoxgloveGuard(self._server.port, port, history=self.history)
        except RuntimeError:
            self._server.stop()
            raise
        self.port = self.guard.port
        self._scenes = Scenes(arm_length_m, SCENE_WALL_PERIOD_S)
        self._raw: dict[str, foxglove.Channel] = {}
        self._typed: dict[str, Any] = {}
        self._vehicles: set[str] = set()
        self._queue: collections.deque[tuple[str, bytes]] = collections.deque(
            maxlen=QUEUE_PAYLOADS)
        self._wake = threading.Event()
        self._stop = False
        self.received = 0
        self.dropped = 0  # payloads the relay fell behind on (queue full)
        self.invalid = 0  # payloads that were not qfsitl JSON
        self.samples: collections.Counter[str] = collections.Counter()  # relayed, per key
        self._thread = threading.Thread(target=self._run, name="foxglove-relay", daemon=True)
        self._thread.start()

        def on_sample(sample: zenoh.Sample) -> None:
            if len(self._queue) == QUEUE_PAYLOADS:
                self.dropped += 1
            self._queue.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._wake.set()

        self._subscriber = zsession.declare_subscriber(topics.subscription(), on_sample)

    def close(self) -> None:
        """Stop listening, relay what is queued, stop the server."""
        self._subscriber.undeclare()
        self._stop = True
        self._wake.set()
        self._thread.join(10.0)
        self.guard.close()
        self._server.stop()

    def _raw_channel(self, key: str, topic: str) -> foxglove.Channel:
        ch = self._raw.get(key)
        if ch is None:
            schema = topics.viewer_json_schema(topic) if topic in topics.TOPICS else None
            ch = self._raw[key] = foxglove.Channel(key, schema=schema, message_encoding="json",
                                                   context=self._context)
        return ch

    def _typed_channel(self, topic: str) -> Any:
        ch = self._typed.get(topic)
        if ch is None:
            kind = topic.rsplit("/", 1)[1]
            ch = self._typed[topic] = _CHANNEL_TYPES[kind](topic, context=self._context)
        return ch

    def _advertise_vehicle(self, vehicle: str) -> None:
        """Every channel of a vehicle at once, on its first sample: a viewer subscribes to
        them while the flight starts, and misses none of its first samples (a message sent
        on a channel before a viewer subscribed is not sent to that viewer)."""
        self._vehicles.add(vehicle)
        for topic in topics.TOPICS:
            self._raw_channel(topics.key(vehicle, topic), topic)
        for kind in KINDS:
            self._typed_channel(topic_of(vehicle, kind))

    def relay(self, key: str, data: bytes) -> None:
        """Relay one zenoh payload (one sample or a batch of them)."""
        self.received += 1
        try:
            vehicle, topic = topics.parse_key(key)
            samples = decode_samples(data)
        except ValueError:
            self.invalid += 1
            return
        if vehicle not in self._vehicles:
            self._advertise_vehicle(vehicle)
        raw = self._raw_channel(key, topic)
        kept = topic == EVENTS_TOPIC  # for late viewers, watched or not
        watched = kept or raw.has_sinks()
        wanted = self._wanted_or_kept if kept else self._wanted
        single = len(samples) == 1
        for payload in samples:
            if not isinstance(payload, dict):
                self.invalid += 1
                continue
            now_ns = time.time_ns()
            if watched:  # a payload of one sample is relayed as it came, not re-encoded
                out = data if single else encode(payload)
                if kept:  # the guard tells a kept message from a live one by its log time
                    self.history.add(key, now_ns, out)
                raw.log(out, log_time=now_ns)
            self.samples[key] += 1
            for fox_topic, message in self._scenes.add(vehicle, topic, payload, wanted):
                if kept:
                    self.history.add(fox_topic, now_ns, message.encode())
                self._typed_channel(fox_topic).log(message, log_time=now_ns)

    def _wanted_or_kept(self, fox_topic: str) -> bool:
        return fox_topic.rsplit("/", 1)[1] == EVENTS_KIND or self._wanted(fox_topic)

    def _wanted(self, fox_topic: str) -> bool:
        """Whether a viewer subscribed to ``fox_topic`` (else its message is not built)."""
        return self._typed_channel(fox_topic).has_sinks()

    def _run(self) -> None:
        while True:
            self._wake.wait(0.5)
            self._wake.clear()
            while self._queue:
                key, data = self._queue.popleft()
                try:
                    self.relay(key, data)
                except Exception as exc:  # one bad payload never ends the relay
                    self.invalid += 1
                    print(f"qfsitl foxglove: payload on {key} not relayed: {exc}",
                          file=sys.stderr)
            if self._stop:
                return


def add_foxglove_args(parser: argparse.ArgumentParser) -> None:
    """Options of ``qfsitl foxglove``."""
    parser.add_argument("--port", type=int, default=FOXGLOVE_PORT,
                        help=f"WebSocket port on {LOOPBACK} (default %(default)s)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds of wall time (default: until Ctrl-C)")
    session.add_zenoh_args(parser)


def serve(args: argparse.Namespace, arm_length_m: float) -> int:
    """``qfsitl foxglove``: relay until SIGINT/SIGTERM (or ``--duration``)."""
    zsession = session.session_from_args(args, "tool")
    try:
        with lifecycle.stop_on_signals() as stop:
            try:
                relay = FoxgloveRelay(zsession, args.port, arm_length_m=arm_length_m)
            except RuntimeError as exc:
                print(f"error: cannot start the Foxglove server on {LOOPBACK}:"
                      f"{args.port}: {exc}", file=sys.stderr)
                return 2
            try:
                print(f"qfsitl foxglove: foxglove server on {ws_url(relay.port)}"
                      f" relaying {topics.subscription()} (Ctrl-C to stop)",
                      file=sys.stderr, flush=True)
                lifecycle.wait(stop, args.duration)
            finally:
                relay.close()
        print(f"qfsitl foxglove: relayed {relay.received} payloads, {relay.dropped} dropped "
              f"(relay behind), {relay.invalid} invalid; samples "
              + json.dumps(dict(sorted(relay.samples.items()))), flush=True)
        print(f"qfsitl foxglove: {relay.guard.viewers} viewers, {relay.guard.frames} frames "
              f"relayed to them, {relay.guard.replayed} kept events sent to late viewers, "
              "dropped for bad input "
              + json.dumps({r: relay.guard.refused[r] for r in REFUSALS}), flush=True)
    finally:
        with contextlib.suppress(Exception):
            zsession.close()
    return 0
