"""A Foxglove WebSocket protocol client for tests (``websockets``, not the SDK): what
the Foxglove app sends and receives (docs: foxglove/ws-protocol ``docs/spec.md``).

The connection runs on an asyncio loop in a background thread and records every
server message; the test's thread sends requests and waits (spinning its graph) for
what it expects.  :meth:`FoxgloveClient.close` stops the loop and joins the thread.
"""
from __future__ import annotations

import asyncio
import json
import struct
import threading
from dataclasses import dataclass, field
from typing import Any

import websockets

__all__ = ["FoxgloveClient", "SUBPROTOCOLS", "MessageData"]

#: what the client offers: the SDK's protocol, then the original one
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@dataclass
class MessageData:
    subscription: int
    log_time: int
    payload: bytes


@dataclass
class _Received:
    server_info: dict | None = None
    channels: dict[int, dict] = field(default_factory=dict)
    services: dict[str, dict] = field(default_factory=dict)
    statuses: list[dict] = field(default_factory=list)
    parameter_values: list[dict] = field(default_factory=list)
    data: dict[int, list[MessageData]] = field(default_factory=dict)
    times: list[int] = field(default_factory=list)
    responses: dict[int, tuple[int, str, bytes]] = field(default_factory=dict)
    failures: dict[int, dict] = field(default_factory=dict)
    other: list[Any] = field(default_factory=list)


class FoxgloveClient:
    """Connects at once to ``url`` (raises if the server refuses)."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self.received = _Received()
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="foxglove-test-client",
                                        daemon=True)
        self._thread.start()
        self._next_call = 1
        try:
            self._ws = self._run(self._connect(url, timeout), timeout + 1.0)
        except BaseException:
            self._stop_loop()
            raise
        self.subprotocol = self._ws.subprotocol
        self._reader = asyncio.run_coroutine_threadsafe(self._read(), self._loop)

    # ------------------------------------------------------------------ plumbing
    def _run(self, coroutine, timeout: float = 10.0):
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop).result(timeout)

    @staticmethod
    async def _connect(url: str, timeout: float):
        return await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None,
                                        open_timeout=timeout)

    async def _read(self) -> None:
        try:
            async for message in self._ws:
                with self._lock:
                    if isinstance(message, str):
                        self._on_json(json.loads(message))
                    else:
                        self._on_binary(message)
        except websockets.ConnectionClosed:
            pass

    def _on_json(self, message: dict) -> None:
        r, op = self.received, message.get("op")
        if op == "serverInfo":
            r.server_info = message
        elif op == "advertise":
            r.channels.update({c["id"]: c for c in message["channels"]})
        elif op == "unadvertise":
            for cid in message["channelIds"]:
                r.channels.pop(cid, None)
        elif op == "advertiseServices":
            r.services.update({s["name"]: s for s in message["services"]})
        elif op == "unadvertiseServices":
            gone = set(message["serviceIds"])
            for name in [n for n, s in r.services.items() if s["id"] in gone]:
                del r.services[name]
        elif op == "status":
            r.statuses.append(message)
        elif op == "parameterValues":
            r.parameter_values.append(message)
        elif op == "serviceCallFailure":
            r.failures[message["callId"]] = message
        else:
            r.other.append(message)

    def _on_binary(self, data: bytes) -> None:
        r, op = self.received, data[0]
        if op == 0x01:
            subscription, log_time = struct.unpack_from("<IQ", data, 1)
            r.data.setdefault(subscription, []).append(MessageData(subscription, log_time, bytes(data[13:])))
        elif op == 0x02:
            r.times.append(struct.unpack_from("<Q", data, 1)[0])
        elif op == 0x03:
            service, call, length = struct.unpack_from("<III", data, 1)
            encoding = data[13:13 + length].decode()
            r.responses[call] = (service, encoding, bytes(data[13 + length:]))
        else:
            r.other.append(data)

    def send(self, message: dict) -> None:
        self._run(self._ws.send(json.dumps(message)))

    # ------------------------------------------------------------------ requests
    def channel(self, topic: str) -> dict:
        with self._lock:
            for channel in self.received.channels.values():
                if channel["topic"] == topic:
                    return channel
        raise KeyError(f"no channel advertised for {topic}")

    def subscribe(self, topics: list[str], first_id: int = 1) -> dict[str, int]:
        """Subscribe to the channels of ``topics``; their subscription ids."""
        ids = {topic: first_id + i for i, topic in enumerate(topics)}
        self.send({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": self.channel(topic)["id"]} for topic, sid in ids.items()]})
        return ids

    def unsubscribe(self, ids: list[int]) -> None:
        self.send({"op": "unsubscribe", "subscriptionIds": list(ids)})

    def messages(self, subscription: int) -> list[MessageData]:
        with self._lock:
            return list(self.received.data.get(subscription, []))

    def get_parameters(self, names: list[str], request_id: str) -> None:
        self.send({"op": "getParameters", "parameterNames": names, "id": request_id})

    def set_parameters(self, parameters: list[dict], request_id: str) -> None:
        self.send({"op": "setParameters", "parameters": parameters, "id": request_id})

    def subscribe_parameters(self, names: list[str]) -> None:
        self.send({"op": "subscribeParameterUpdates", "parameterNames": names})

    def parameter_reply(self, request_id: str) -> dict | None:
        with self._lock:
            return next((m for m in self.received.parameter_values if m.get("id") == request_id), None)

    def call_service(self, name: str, payload: bytes, encoding: str = "cdr") -> int:
        """Send a Service Call Request (binary opcode 0x02); its call id."""
        with self._lock:
            service = self.received.services[name]
            call, self._next_call = self._next_call, self._next_call + 1
        encoded = encoding.encode()
        self._run(self._ws.send(struct.pack("<BIII", 0x02, service["id"], call, len(encoded))
                                + encoded + payload))
        return call

    # ----------------------------------------------------------------------- end
    def close(self) -> None:
        try:
            self._run(self._ws.close(), 5.0)
        except Exception:  # noqa: BLE001 - closing a dead connection
            pass
        try:
            self._reader.result(5.0)
        except Exception:  # noqa: BLE001
            pass
        self._stop_loop()

    def _stop_loop(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)
        self._loop.close()

    def __enter__(self) -> "FoxgloveClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
