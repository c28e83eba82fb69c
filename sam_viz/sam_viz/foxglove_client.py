"""A client of the Foxglove WebSocket protocol, as a viewer speaks it to ``sam-foxglove``: for the
tests, the benchmark of the live view and a headless check of a running server.

It speaks the subprotocol the foxglove-sdk server serves (``foxglove.sdk.v1``): reads
``serverInfo`` and ``advertise``, sends ``subscribe``, and decodes every binary ``messageData``
frame (opcode 0x01, the subscription id, the timestamp [ns], the payload) with the schema the
server advertised: protobuf channels with the advertisement's FileDescriptorSet
(``google.protobuf``), JSON channels as JSON. Nothing of sam-foxglove's own code is used to
decode, so what it reads is what any Foxglove client would.

Needs ``websockets`` and ``protobuf`` (requirements.txt). With sam-foxglove running::

    with FoxgloveClient(8765) as c:
        c.wait_for_channels(['/sam/foxglove/com'], timeout=10.0)
        c.subscribe(['/sam/foxglove/com'])
        c.poll(timeout=1.0)
        stamp_ns, doc = c.messages['/sam/foxglove/com'][-1]  # the decoded JSON document
"""

from __future__ import annotations

import base64
import json
import struct
import time
from collections import defaultdict
from collections.abc import Sequence
from contextlib import ExitStack
from typing import Any, Self

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect
from websockets.typing import Subprotocol

SUBPROTOCOL = Subprotocol('foxglove.sdk.v1')
#: the opcode of a binary messageData frame
MESSAGE_DATA = 0x01


class ProtocolError(RuntimeError):
    """The server sent something the protocol does not allow (or that this client does not know)."""


class FoxgloveClient:
    """A Foxglove WebSocket client: subscribes to channels, decodes their messages."""

    def __init__(self, port: int, host: str = '127.0.0.1', *, open_timeout: float = 10.0) -> None:
        self._exit = ExitStack()
        self.ws = self._exit.enter_context(connect(f'ws://{host}:{port}', subprotocols=[SUBPROTOCOL],
                                                   open_timeout=open_timeout, max_size=None))
        if self.ws.subprotocol != SUBPROTOCOL:
            self.close()
            msg = f'the server chose the subprotocol {self.ws.subprotocol!r}, not {SUBPROTOCOL!r}'
            raise ProtocolError(msg)
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}  # id -> the advertised channel
        self.subscriptions: dict[int, int] = {}  # subscription id -> channel id
        self.messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)  # topic -> (timestamp, decoded)
        self._decoders: dict[int, Any] = {}

    def close(self) -> None:
        self._exit.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def poll(self, timeout: float = 0.0) -> None:
        """Read every frame that has come (waiting up to ``timeout`` [s] for the first)."""
        while True:
            try:
                frame = self.ws.recv(timeout=timeout)
            except TimeoutError:
                return
            timeout = 0.0
            if isinstance(frame, str):
                self._on_text(json.loads(frame))
            else:
                self._on_binary(frame)

    def _on_text(self, msg: dict[str, Any]) -> None:
        if msg['op'] == 'serverInfo':
            self.server_info = msg
        elif msg['op'] == 'advertise':
            for ch in msg['channels']:
                self.channels[ch['id']] = ch
        elif msg['op'] == 'unadvertise':
            for ch_id in msg['channelIds']:
                self.channels.pop(ch_id, None)

    def _on_binary(self, frame: bytes) -> None:
        if not frame or frame[0] != MESSAGE_DATA:
            msg = f'a binary frame with opcode {frame[:1].hex() or "none"}, not messageData (01)'
            raise ProtocolError(msg)
        sub_id, stamp = struct.unpack_from('<IQ', frame, 1)
        channel = self.channels[self.subscriptions[sub_id]]
        self.messages[channel['topic']].append((stamp, self._decode(channel, frame[13:])))

    def _decode(self, channel: dict[str, Any], payload: bytes) -> Any:
        if channel['encoding'] == 'json':
            return json.loads(payload)
        if channel['encoding'] != 'protobuf' or channel['schemaEncoding'] != 'protobuf':
            msg = f'channel {channel["topic"]}: encoding {channel["encoding"]!r} is not decoded here'
            raise ProtocolError(msg)
        cls = self._decoders.get(channel['id'])
        if cls is None:
            files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
            pool = descriptor_pool.DescriptorPool()
            for f in files.file:
                pool.Add(f)
            cls = self._decoders[channel['id']] = message_factory.GetMessageClass(
                pool.FindMessageTypeByName(channel['schemaName']))
        return cls.FromString(payload)

    def topic_channel(self, topic: str) -> dict[str, Any] | None:
        """The advertised channel of ``topic`` (None if it is not advertised)."""
        return next((c for c in self.channels.values() if c['topic'] == topic), None)

    def wait_for_channels(self, topics: Sequence[str], timeout: float) -> None:
        """Read until ``serverInfo`` and every one of ``topics`` is advertised; TimeoutError if not."""
        deadline = time.monotonic() + timeout
        while not (self.server_info and all(self.topic_channel(t) for t in topics)):
            if time.monotonic() > deadline:
                lacking = [t for t in topics if not self.topic_channel(t)]
                msg = f'timed out after {timeout} s waiting for serverInfo and the channels {lacking}'
                raise TimeoutError(msg)
            self.poll(timeout=0.1)

    def subscribe(self, topics: Sequence[str]) -> None:
        """Subscribe to the advertised channels of ``topics`` (KeyError for one not advertised)."""
        subs = []
        for topic in topics:
            ch = self.topic_channel(topic)
            if ch is None:
                msg = f'{topic} is not advertised (advertised: {sorted(c["topic"] for c in self.channels.values())})'
                raise KeyError(msg)
            sub_id = len(self.subscriptions) + 1
            self.subscriptions[sub_id] = ch['id']
            subs.append({'id': sub_id, 'channelId': ch['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))


__all__ = ['MESSAGE_DATA', 'SUBPROTOCOL', 'FoxgloveClient', 'ProtocolError']
