"""
A Foxglove WebSocket protocol client for the tests, written from the protocol, not the SDK.

It speaks the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``, the successor of
``foxglove.websocket.v1``, whose messages it keeps): JSON text frames from the server
(``serverInfo``, ``advertise``, ``unadvertise``, ``status``), JSON ``subscribe`` and
``unsubscribe`` from the client, and binary message-data frames (opcode 1, uint32 subscription
id, uint64 log time ns, payload; little endian). Payloads are decoded with what the server
advertised: a ``protobuf`` channel through the FileDescriptorSet of its schema
(google.protobuf's descriptor pool, not the SDK's classes), a ``json`` channel with
``json.loads``.
"""

from __future__ import annotations

import base64
import json
import struct
import threading
import time
from typing import Any

from google.protobuf import descriptor_pb2
from google.protobuf import descriptor_pool
from google.protobuf import message_factory
from websockets.sync.client import connect

SDK_SUBPROTOCOL = 'foxglove.sdk.v1'
OLD_SUBPROTOCOL = 'foxglove.websocket.v1'
MESSAGE_DATA = 0x01


def protobuf_decoder(schema_name: str, descriptor_set: bytes):
    """Return bytes -> message of ``schema_name`` from a serialized FileDescriptorSet."""
    files = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name)).FromString


def decoder(channel: dict[str, Any]):
    """Return a function bytes -> decoded message for an advertised channel."""
    if channel['encoding'] == 'json':
        return lambda payload: json.loads(payload.decode('utf-8'))
    if channel['encoding'] == 'protobuf':
        assert channel['schemaEncoding'] == 'protobuf', channel
        return protobuf_decoder(channel['schemaName'], base64.b64decode(channel['schema']))
    raise AssertionError(f'unexpected encoding {channel["encoding"]!r}')


def read_view_mcap(path) -> dict[str, list[tuple[int, Any]]]:
    """Read an MCAP file of the view: topic -> [(log time, decoded message)], decoded as above."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, Any]]] = {}
    decoders: dict[int, Any] = {}
    with open(path, 'rb') as stream:
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=True):
            if channel.id not in decoders:
                if channel.message_encoding == 'json':
                    decoders[channel.id] = lambda data: json.loads(data.decode('utf-8'))
                else:
                    assert channel.message_encoding == 'protobuf', channel
                    assert schema.encoding == 'protobuf', schema
                    decoders[channel.id] = protobuf_decoder(schema.name, schema.data)
            out.setdefault(channel.topic, []).append(
                (message.log_time, decoders[channel.id](message.data)))
    return out


class FoxgloveClient:
    """
    One connection; a reader thread collects everything the server sends.

    :param url: ``ws://host:port``.
    :param subprotocols: the ones offered, in order of preference.
    """

    def __init__(self, url: str, subprotocols: tuple[str, ...] = (SDK_SUBPROTOCOL,)) -> None:
        self.ws = connect(url, subprotocols=list(subprotocols), open_timeout=10,
                          max_size=None)
        self.subprotocol = self.ws.subprotocol
        self.lock = threading.RLock()
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}
        self.texts: list[dict[str, Any]] = []
        self.received: list[tuple[str, int, Any, float]] = []  # topic, log time, msg, wall
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._decoders: dict[int, Any] = {}
        self._next_id = 1
        self.closed_reason: str | None = None
        self._closing = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    self._on_text(json.loads(frame))
                else:
                    self._on_binary(frame)
        except Exception as err:  # noqa: BLE001 - the reason is kept for the assertions
            if not self._closing:
                self.closed_reason = repr(err)

    def _on_text(self, msg: dict[str, Any]) -> None:
        with self.lock:
            self.texts.append(msg)
            if msg['op'] == 'serverInfo':
                self.server_info = msg
            elif msg['op'] == 'advertise':
                for channel in msg['channels']:
                    self.channels[channel['id']] = channel
            elif msg['op'] == 'unadvertise':
                for cid in msg['channelIds']:
                    self.channels.pop(cid, None)

    def _on_binary(self, frame: bytes) -> None:
        assert frame[0] == MESSAGE_DATA, f'unexpected binary opcode {frame[0]}'
        sub_id, log_time = struct.unpack_from('<IQ', frame, 1)
        with self.lock:
            channel = self.channels[self._subs[sub_id]]
            decode = self._decoders[sub_id]
        msg = decode(bytes(frame[13:]))
        with self.lock:
            self.received.append((channel['topic'], log_time, msg, time.monotonic()))

    def wait(self, predicate, timeout: float = 10.0, what: str = '') -> None:
        """Wait until ``predicate(self)`` holds (checked every 10 ms) or fail."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                if predicate(self):
                    return
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out after {timeout} s waiting for {what} '
                                     f'(closed: {self.closed_reason})')
            time.sleep(0.01)

    def channel_id(self, topic: str) -> int:
        with self.lock:
            return next(cid for cid, ch in self.channels.items() if ch['topic'] == topic)

    def subscribe(self, *topics: str) -> list[int]:
        """Subscribe to the advertised channels of ``topics``; return the subscription ids."""
        self.wait(lambda c: all(any(ch['topic'] == t for ch in c.channels.values())
                                for t in topics), what=f'the advertisement of {topics}')
        subs = []
        with self.lock:
            for topic in topics:
                cid = next(c for c, ch in self.channels.items() if ch['topic'] == topic)
                sub_id = self._next_id
                self._next_id += 1
                self._subs[sub_id] = cid
                self._decoders[sub_id] = decoder(self.channels[cid])
                subs.append({'id': sub_id, 'channelId': cid})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
        return [s['id'] for s in subs]

    def unsubscribe(self, *sub_ids: int) -> None:
        self.ws.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': list(sub_ids)}))

    def messages(self, topic: str) -> list[tuple[int, Any, float]]:
        """(log time, decoded message, monotonic arrival) of ``topic``, in arrival order."""
        with self.lock:
            return [(t, m, w) for top, t, m, w in self.received if top == topic]

    def close(self) -> None:
        self._closing = True
        self.ws.close()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
