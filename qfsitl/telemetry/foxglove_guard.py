"""The edge of ``qfsitl foxglove``: drops a misbehaving viewer, alone, with the protocol's error.

foxglove-sdk's server answers a viewer's garbage with an error ``status`` and keeps reading it,
and cannot close one client (docs/telemetry.md, "Live in Foxglove"). This guard listens
on the public port and relays each viewer to the SDK's server on an internal loopback port,
frame by frame and unchanged (the subprotocol the viewer offers goes to the SDK, the one the
SDK selects back to the viewer). It reads what the SDK tells each viewer (``serverInfo``'s
capabilities, ``advertise``'s channel ids) and checks each frame the viewer sends against the
Foxglove WebSocket protocol v1 (foxglove/ws-protocol ``docs/spec.md``; the SDK's
``rust/foxglove/src/protocol/v1/client.rs``):

- a text frame must be a JSON object whose ``op`` is a client operation of the protocol;
- ``subscribe`` must name channels the SDK advertised to that viewer, ``unsubscribe`` the
  subscriptions it made;
- a binary frame must start with an opcode whose capability the SDK offered (qfsitl's server
  offers none of them);
- a message must be at most :data:`MAX_VIEWER_MESSAGE_BYTES`; a frame the WebSocket layer
  refuses (invalid UTF-8, a protocol error) is refused the same way.

A refused viewer gets a ``status`` of level 2 (error) saying why, then a close frame (1008,
or 1009 for a message too big, 1007/1002 for a bad frame); the refusal is counted per reason
(:attr:`FoxgloveGuard.refused`). The SDK sees only frames that passed. Other viewers and the
flight are not affected: each viewer has its own connection to the SDK, whose frames are
written to the viewer as they are parsed; while a slow viewer's socket is full, reading from
the SDK for it pauses, so the SDK drops for it alone (its per-viewer backlog). Written against
websockets 17 (its sans-I/O ``Protocol.fail`` and ``send_*``, its connections'
``process_event``/``data_received``/``resume_writing``).

A viewer that subscribes to a channel whose messages are kept for late viewers (the events:
:mod:`qfsitl.telemetry.foxglove_history`) is sent, :data:`REPLAY_DELAY_S` after its
``subscribe``, every kept message the SDK did not send it on that subscription (told apart by
log time), as the protocol's Message Data (spec.md: opcode 0x01, uint32 subscription id,
uint64 log time [ns], the payload; little-endian).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import struct
import threading
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed, InvalidState, InvalidStatus
from websockets.frames import DATA_OPCODES, CloseCode, Frame, Opcode
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from qfsitl.mavlink.ports import LOOPBACK, ws_url
from qfsitl.telemetry.foxglove_history import EventHistory

MAX_VIEWER_MESSAGE_BYTES = 1 << 20
"""The largest message a viewer may send [bytes]: a ``subscribe`` to a thousand channels is
about 40 kB; anything larger from a viewer of a server that takes no client data is garbage."""
ERROR = 2  # the protocol's status level "error" (spec.md, "Status": 0 info, 1 warning, 2 error)
CLIENT_OPS = frozenset({
    "subscribe", "unsubscribe", "advertise", "unadvertise", "getParameters", "setParameters",
    "subscribeParameterUpdates", "unsubscribeParameterUpdates", "subscribeConnectionGraph",
    "unsubscribeConnectionGraph", "fetchAsset"})
"""The JSON operations a client may send (spec.md, "Sent by client"; the SDK's ``JsonMessage``)."""
BINARY_CAPABILITY = {1: "clientPublish", 2: "services", 3: "playbackControl"}
"""A client binary opcode -> the server capability that allows it (the SDK's ``BinaryOpcode``)."""
REPLAY_DELAY_S = 0.2
"""How long after a viewer's ``subscribe`` its kept messages are sent [s]: the SDK applies a
subscription within milliseconds on loopback; a message logged before it did is then kept
and not sent by the SDK, one logged after it is sent by the SDK and not again."""
MESSAGE_DATA = 0x01  # the server's binary opcode of a message (spec.md, "Message Data")
_MESSAGE_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time [ns]
REFUSALS = ("too_big", "bad_frame", "not_json", "unknown_op", "malformed", "unknown_channel",
            "unknown_subscription", "binary")
"""The reasons a viewer is refused, the keys of :attr:`FoxgloveGuard.refused`."""
_FRAME_ERRORS: dict[int, str] = {CloseCode.MESSAGE_TOO_BIG: "too_big",
                                 CloseCode.INVALID_DATA: "bad_frame",
                                 CloseCode.PROTOCOL_ERROR: "bad_frame"}


class ViewerError(Exception):
    """A viewer's frame that ends its connection: ``reason`` (one of :data:`REFUSALS`), why."""

    def __init__(self, reason: str, why: str) -> None:
        super().__init__(why)
        self.reason = reason


def status_error(why: str) -> str:
    """The protocol's ``status`` message of level error, as sent to a refused viewer."""
    return json.dumps({"op": "status", "level": ERROR,
                       "message": f"qfsitl foxglove: {why}; closing this connection"})


@dataclass
class Viewer:
    """What the server told one viewer, and the check of that viewer's frames against it."""

    capabilities: frozenset[str] = frozenset()
    channels: set[int] = field(default_factory=set)  # ever advertised: a late subscribe passes
    subscriptions: set[int] = field(default_factory=set)
    topics: dict[int, str] = field(default_factory=dict)  # channel id -> its topic
    subscribed: list[tuple[int, str]] = field(default_factory=list)  # (id, topic): not yet
    # taken by ``take_subscribed``

    def heard(self, text: str) -> None:
        """Note a text frame of the server (``serverInfo``, ``advertise``; others ignored)."""
        with contextlib.suppress(ValueError, TypeError, AttributeError, KeyError):
            msg = json.loads(text)
            if msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels.add(int(ch["id"]))
                    self.topics[int(ch["id"])] = str(ch.get("topic", ""))
            elif msg["op"] == "serverInfo":
                self.capabilities = frozenset(msg.get("capabilities") or ())

    def check(self, frame: str | bytes) -> None:
        """Pass a viewer's frame, or raise :class:`ViewerError`."""
        if isinstance(frame, bytes):
            capability = BINARY_CAPABILITY.get(frame[0]) if frame else None
            if capability not in self.capabilities:
                raise ViewerError("binary", f"binary frame of opcode "
                              f"{frame[0] if frame else None} not offered by this server")
            return
        try:
            msg: Any = json.loads(frame)
        except ValueError:
            raise ViewerError("not_json", "text frame that is not JSON") from None
        op = msg.get("op") if isinstance(msg, dict) else None
        if not isinstance(op, str):
            raise ViewerError("not_json", "text frame that is not a JSON object with an op")
        if op not in CLIENT_OPS:
            raise ViewerError("unknown_op", f"unknown op {op[:40]!r}")
        if op == "subscribe":
            self._subscribe(msg.get("subscriptions"))
        elif op == "unsubscribe":
            self._unsubscribe(msg.get("subscriptionIds"))

    def _subscribe(self, subs: Any) -> None:
        if not isinstance(subs, list) or not all(
                isinstance(s, dict) and _is_id(s.get("id")) and _is_id(s.get("channelId"))
                for s in subs):
            raise ViewerError("malformed", "subscribe without a list of {id, channelId}")
        for s in subs:
            if s["channelId"] not in self.channels:
                raise ViewerError("unknown_channel",
                                  f"subscribe to unknown channel {s['channelId']}")
        self.subscriptions.update(s["id"] for s in subs)
        self.subscribed += [(s["id"], self.topics.get(s["channelId"], "")) for s in subs]

    def take_subscribed(self) -> list[tuple[int, str]]:
        """The subscriptions (id, channel topic) made since the last call."""
        out, self.subscribed = self.subscribed, []
        return out

    def _unsubscribe(self, ids: Any) -> None:
        if not isinstance(ids, list) or not all(_is_id(i) for i in ids):
            raise ViewerError("malformed", "unsubscribe without a list of subscription ids")
        for i in ids:
            if i not in self.subscriptions:
                raise ViewerError("unknown_subscription",
                                  f"unsubscribe of unknown subscription {i}")
        self.subscriptions.difference_update(ids)


def _is_id(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 1 << 32


class _GuardedConnection(ServerConnection):
    """A viewer's connection whose WebSocket-layer failures (a message over the limit,
    invalid UTF-8, a protocol error) send the error status before the close frame."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.refusal: str | None = None
        self.upstream: _Upstream | None = None
        fail = self.protocol.fail

        def fail_with_status(code: CloseCode | int, reason: str = "") -> None:
            kind = _FRAME_ERRORS.get(code)
            if kind is not None and self.refusal is None and self.protocol.close_sent is None:
                self.refusal = kind
                with contextlib.suppress(Exception):
                    self.protocol.send_text(status_error(reason or kind).encode())
            fail(code, reason)

        self.protocol.fail = fail_with_status  # type: ignore[method-assign]

    def resume_writing(self) -> None:
        """The viewer's socket drained: read the SDK again."""
        super().resume_writing()
        if self.upstream is not None:
            self.upstream.transport.resume_reading()


class _Upstream(ClientConnection):
    """The guard's connection to the SDK for one viewer. Each data frame the SDK sends is
    written to the viewer as it is parsed, unchanged (no message queue, no task switch); while
    the viewer's socket buffer is full, reading from the SDK pauses, so the SDK's backlog for
    this viewer fills and the SDK drops for it alone."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.viewer: _GuardedConnection | None = None
        self.heard: Viewer | None = None
        self.frames = 0  # data frames relayed to the viewer
        self.replayed = 0  # kept messages sent to the viewer
        self._early: list[Frame] = []  # frames of the SDK before the viewer's handshake ended
        # subscription id -> log times the SDK sent on it [ns], until its kept messages went
        self._sent_on: dict[int, set[int]] = {}

    def attach(self, viewer: _GuardedConnection, heard: Viewer) -> None:
        """Relay to ``viewer`` from now on (and what came before), noting text in ``heard``."""
        self.viewer, self.heard = viewer, heard
        viewer.upstream = self
        for frame in self._early:
            self._forward(frame)
        self._early.clear()
        self._flush()

    def process_event(self, event: Any) -> None:
        if isinstance(event, Frame) and event.opcode in DATA_OPCODES:
            if self.viewer is None:
                self._early.append(event)
            else:
                self._forward(event)
        else:
            super().process_event(event)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._flush()

    def _forward(self, frame: Frame) -> None:
        assert self.viewer is not None and self.heard is not None
        out = self.viewer.protocol
        try:
            if frame.opcode is Opcode.TEXT:
                if frame.fin:  # the SDK sends whole text messages
                    self.heard.heard(bytes(frame.data).decode(errors="replace"))
                out.send_text(bytes(frame.data), fin=frame.fin)
            elif frame.opcode is Opcode.BINARY:
                if self._sent_on and frame.fin:
                    self._note_sent(frame.data)
                out.send_binary(bytes(frame.data), fin=frame.fin)
            else:
                out.send_continuation(bytes(frame.data), fin=frame.fin)
        except InvalidState:  # the viewer is closing
            return
        self.frames += 1

    def _note_sent(self, data: bytes | bytearray | memoryview) -> None:
        if len(data) >= _MESSAGE_HEADER.size and data[0] == MESSAGE_DATA:
            _, sub, log_time_ns = _MESSAGE_HEADER.unpack_from(data)
            sent = self._sent_on.get(sub)
            if sent is not None:
                sent.add(log_time_ns)

    def watch(self, subscription: int) -> None:
        """Note the log times the SDK sends on ``subscription`` until ``replay``."""
        self._sent_on[subscription] = set()

    def replay(self, subscription: int, topic: str, history: EventHistory) -> None:
        """Send the viewer the kept messages of ``topic`` the SDK did not send it on
        ``subscription`` (nothing if the viewer unsubscribed or left meanwhile)."""
        sent = self._sent_on.pop(subscription, None)
        if sent is None or self.viewer is None or self.heard is None \
                or subscription not in self.heard.subscriptions:
            return
        out = self.viewer.protocol
        try:
            for log_time_ns, payload in history.kept(topic):
                if log_time_ns not in sent:
                    out.send_binary(_MESSAGE_HEADER.pack(MESSAGE_DATA, subscription,
                                                         log_time_ns) + payload)
                    self.replayed += 1
        except InvalidState:  # the viewer is closing
            return
        self._flush()

    def _flush(self) -> None:
        viewer = self.viewer
        if viewer is None:
            return
        try:
            viewer.send_data()
        except Exception:  # the viewer's socket failed: its connection ends on its own
            return
        if viewer.paused:
            self.transport.pause_reading()


class FoxgloveGuard:
    """The public Foxglove port, relaying each viewer to ``ws://127.0.0.1:upstream_port``.

    :param upstream_port: the SDK server's port on 127.0.0.1.
    :param port: the public port on 127.0.0.1 (0: any free one; see :attr:`port`).
    :param history: the messages kept for late viewers (None: none).
    :raises RuntimeError: if the port cannot be bound.
    """

    def __init__(self, upstream_port: int, port: int,
                 history: EventHistory | None = None) -> None:
        self._upstream = ws_url(upstream_port)
        self._history = history
        self.replayed = 0  # kept messages sent to late viewers
        self.refused: collections.Counter[str] = collections.Counter()  # viewers, per reason
        self.viewers = 0  # viewers relayed
        self.frames = 0  # frames relayed from the SDK to the viewers
        self.port = 0
        self._pending: dict[Any, _Upstream] = {}
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Future[None] = self._loop.create_future()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop.run_until_complete,
                                        args=(self._serve(port),), name="foxglove-guard",
                                        daemon=True)
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None or not self.port:
            self.close()
            raise RuntimeError(f"guard on {LOOPBACK}:{port}: {self._error or 'no start'}")

    def close(self) -> None:
        """Close every viewer's connection and the port."""
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set_result, None)
            self._thread.join(10.0)
        if not self._thread.is_alive() and not self._loop.is_closed():
            self._loop.close()

    async def _serve(self, port: int) -> None:
        try:
            server = await serve(
                self._relay, LOOPBACK, port, process_request=self._open_upstream,
                select_subprotocol=self._select, process_response=self._handshake_done,
                create_connection=_GuardedConnection,
                compression=None, max_size=MAX_VIEWER_MESSAGE_BYTES, ping_interval=None)
        except OSError as exc:
            self._error = exc
            self._ready.set()
            return
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        async with server:
            await self._stop
            server.close()

    async def _open_upstream(self, conn: ServerConnection, request: Request) -> Response | None:
        """Open the viewer's connection to the SDK with the subprotocols the viewer offered;
        the SDK's refusal is the viewer's."""
        offered = [Subprotocol(p.strip()) for h in request.headers.get_all(
            "Sec-WebSocket-Protocol") for p in h.split(",") if p.strip()]
        try:
            upstream = await connect(
                self._upstream, subprotocols=offered or None, compression=None,
                max_size=None, ping_interval=None, open_timeout=10,
                create_connection=_Upstream)
        except InvalidStatus as exc:
            r = exc.response
            return Response(r.status_code, r.reason_phrase, Headers(), r.body)
        except (OSError, TimeoutError) as exc:
            return conn.respond(HTTPStatus.SERVICE_UNAVAILABLE, f"Foxglove server: {exc}\n")
        assert isinstance(upstream, _Upstream)
        self._pending[conn] = upstream
        return None

    async def _handshake_done(self, conn: ServerConnection, _request: Request,
                              response: Response) -> None:
        """A handshake that did not open the viewer's connection closes its upstream."""
        if response.status_code != HTTPStatus.SWITCHING_PROTOCOLS:
            upstream = self._pending.pop(conn, None)
            if upstream is not None:
                await upstream.close()

    def _select(self, conn: ServerConnection, _offered: Any) -> Subprotocol | None:
        upstream = self._pending.get(conn)
        return None if upstream is None else upstream.subprotocol

    async def _relay(self, conn: ServerConnection) -> None:
        assert isinstance(conn, _GuardedConnection)
        upstream = self._pending.pop(conn)
        self.viewers += 1
        viewer = Viewer()
        upstream.attach(conn, viewer)
        down = asyncio.create_task(self._close_with(upstream, conn))
        try:
            async for frame in conn:
                viewer.check(frame)
                await upstream.send(frame)
                self._replay_later(upstream, viewer)
        except ViewerError as exc:
            self.refused[exc.reason] += 1
            with contextlib.suppress(ConnectionClosed):
                await conn.send(status_error(str(exc)))
            await conn.close(CloseCode.POLICY_VIOLATION, exc.reason)
        except ConnectionClosed:
            pass
        finally:
            refusal = getattr(conn, "refusal", None)
            if refusal is not None:
                self.refused[refusal] += 1
            down.cancel()
            await upstream.close()
            self.frames += upstream.frames
            self.replayed += upstream.replayed

    def _replay_later(self, upstream: _Upstream, viewer: Viewer) -> None:
        """For each new subscription to a kept channel, its kept messages in
        REPLAY_DELAY_S."""
        for sub, topic in viewer.take_subscribed():
            if self._history is not None and topic in self._history:
                upstream.watch(sub)
                asyncio.get_running_loop().call_later(
                    REPLAY_DELAY_S, upstream.replay, sub, topic, self._history)

    @staticmethod
    async def _close_with(upstream: ClientConnection, conn: ServerConnection) -> None:
        """The SDK closed the viewer's connection: close it to the viewer."""
        await upstream.wait_closed()
        await conn.close()
