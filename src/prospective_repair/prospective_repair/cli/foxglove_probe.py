"""``python -m prospective_repair.cli.foxglove_probe [URL] [--seconds S]``: a Foxglove
WebSocket client that subscribes to every channel a server advertises and decodes what arrives.

It speaks the Foxglove WebSocket protocol with the ``websockets`` package, offering the
subprotocol names ``foxglove.sdk.v1`` (what ``foxglove-sdk`` servers and ``foxglove_bridge`` 3
accept) and ``foxglove.websocket.v1`` (its earlier name; the protocol is the same): it reads
``serverInfo`` and ``advertise``, subscribes to each channel, and decodes each binary message
(opcode 1: subscription id, timestamp, payload) with the channel's schema: CDR with a
``ros2msg`` schema through ``mcap_ros2``'s decoder, JSON with ``json``. It prints one line per
channel (topic, schema, messages, bytes, a short sample). The tests and
``launch_scripts/bench_foxglove.sh`` use it as the viewer; it is also a quick check that
``foxglove_view`` serves what a Foxglove app would show. Exit code 1 if it could not connect
or no channel was advertised.
"""

from __future__ import annotations

import argparse
import asyncio
from dataclasses import dataclass, field
import json
import os
import struct
import sys
import threading
import time
from typing import Any

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
import websockets

from . import quiet_on_closed_stdout

SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
MESSAGE_DATA = 0x01
_HEADER = struct.Struct('<BIQ')  # opcode, subscription id, timestamp (ns)


@dataclass
class ChannelLog:
    """What arrived on one advertised channel."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    messages: int = 0
    bytes: int = 0
    errors: list[str] = field(default_factory=list)
    first: Any = None  # the first decoded message
    last: Any = None  # the last decoded message
    decoded: list[Any] = field(default_factory=list)  # up to ``keep`` decoded messages


class FoxgloveProbe:
    """Connects to ``url``, subscribes to every channel, decodes every message. Use ``run``
    (blocking, for ``seconds``) or ``start`` / ``stop`` (a background thread)."""

    def __init__(self, url: str, keep: int = 0) -> None:
        self.url = url
        self.keep = keep
        self.channels: dict[int, ChannelLog] = {}
        self.server_info: dict | None = None
        self.subprotocol: str | None = None
        self.error: str | None = None
        self._decoders: dict[int, Any] = {}
        self._factory = DecoderFactory()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.connected = threading.Event()

    # -- running ------------------------------------------------------------------------------
    def run(self, seconds: float) -> None:
        asyncio.run(self._main(time.monotonic() + seconds))

    def start(self, cpus: set[int] | None = None) -> None:
        """Listen in a background thread (pinned to ``cpus``, if given) until ``stop``."""
        def listen() -> None:
            if cpus:
                os.sched_setaffinity(0, cpus)  # 0: this thread (Linux)
            self.run(1e9)

        self._thread = threading.Thread(target=listen, daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    async def _main(self, deadline: float) -> None:
        try:
            async with websockets.connect(self.url, subprotocols=SUBPROTOCOLS,
                                          open_timeout=10, max_size=None) as ws:
                self.subprotocol = ws.subprotocol
                self.connected.set()
                while not self._stop.is_set() and time.monotonic() < deadline:
                    try:
                        msg = await asyncio.wait_for(ws.recv(), 0.2)
                    except asyncio.TimeoutError:
                        continue
                    if isinstance(msg, str):
                        await self._on_text(ws, json.loads(msg))
                    else:
                        self._on_binary(msg)
        except (OSError, websockets.WebSocketException, asyncio.TimeoutError) as exc:
            self.error = f'{type(exc).__name__}: {exc}'
            self.connected.set()

    # -- the protocol -------------------------------------------------------------------------
    async def _on_text(self, ws: websockets.ClientConnection, msg: dict) -> None:
        op = msg.get('op')
        if op == 'serverInfo':
            self.server_info = msg
        elif op == 'advertise':
            subs = []
            for ch in msg.get('channels', []):
                log = ChannelLog(ch['id'], ch['topic'], ch['encoding'], ch.get('schemaName', ''),
                                 ch.get('schemaEncoding', ''))
                self.channels[log.id] = log
                self._decoders[log.id] = self._decoder(ch)
                subs.append({'id': log.id, 'channelId': log.id})
            if subs:
                await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
        elif op == 'unadvertise':
            for cid in msg.get('channelIds', []):
                self._decoders.pop(cid, None)

    def _decoder(self, ch: dict):
        if ch['encoding'] == 'json':
            return lambda data: json.loads(data)
        if ch['encoding'] == 'cdr' and ch.get('schemaEncoding') == 'ros2msg':
            schema = Schema(id=ch['id'], name=ch['schemaName'], encoding='ros2msg',
                            data=ch['schema'].encode('utf-8'))
            return self._factory.decoder_for('cdr', schema)
        return None

    def _on_binary(self, data: bytes) -> None:
        if not data or data[0] != MESSAGE_DATA:
            return
        _, sub_id, _stamp = _HEADER.unpack_from(data)
        log = self.channels.get(sub_id)
        if log is None:
            return
        payload = data[_HEADER.size:]
        log.messages += 1
        log.bytes += len(payload)
        decode = self._decoders.get(sub_id)
        if decode is None:
            log.errors.append(f'no decoder for {log.encoding}/{log.schema_encoding}')
            return
        try:
            value = decode(payload)
        except Exception as exc:  # noqa: BLE001 - any decoding failure is counted, not fatal
            log.errors.append(f'{type(exc).__name__}: {exc}')
            return
        if log.first is None:
            log.first = value
        log.last = value
        if len(log.decoded) < self.keep:
            log.decoded.append(value)

    def by_topic(self) -> dict[str, ChannelLog]:
        return {c.topic: c for c in self.channels.values()}


def _sample(v: Any) -> str:
    text = repr(v)
    return text if len(text) < 90 else text[:87] + '...'


@quiet_on_closed_stdout
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='foxglove_probe', description=__doc__.splitlines()[0])
    p.add_argument('url', nargs='?', default='ws://127.0.0.1:8765')
    p.add_argument('--seconds', type=float, default=5.0, help='how long to listen (5)')
    args = p.parse_args(argv)
    probe = FoxgloveProbe(args.url)
    probe.run(args.seconds)
    if probe.error:
        print(f'foxglove_probe: {args.url}: {probe.error}', file=sys.stderr)
        return 1
    print(f'{args.url}: subprotocol {probe.subprotocol}, server '
          f'{(probe.server_info or {}).get("name")!r}, {len(probe.channels)} channels')
    for c in sorted(probe.channels.values(), key=lambda c: c.topic):
        print(f'  {c.topic:<22} {c.schema_name or c.encoding:<36} {c.messages:>6} msgs '
              f'{c.bytes:>9} bytes  {len(c.errors)} undecodable'
              + (f'  last: {_sample(c.last)}' if c.last is not None else ''))
    return 0 if probe.channels else 1


if __name__ == '__main__':
    raise SystemExit(main())
