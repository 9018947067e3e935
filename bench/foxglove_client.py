"""A Foxglove WebSocket client for the graph benchmark, run as its own process (as the
Foxglove app is): subscribes to every channel the server advertises, counts the
message frames per topic, and prints the counts as JSON when its stdin closes.

Usage: python bench/foxglove_client.py ws://127.0.0.1:PORT
Prints ``subscribed N`` once it has subscribed to the first N channels.
"""
from __future__ import annotations

import asyncio
import json
import struct
import sys

import websockets


async def main(url: str) -> None:
    counts: dict[str, int] = {}
    channels: dict[int, str] = {}
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        async def read() -> None:
            async for message in ws:
                if isinstance(message, str):
                    data = json.loads(message)
                    if data.get("op") != "advertise":
                        continue
                    new = [c for c in data["channels"] if c["id"] not in channels]
                    channels.update({c["id"]: c["topic"] for c in new})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in new]}))
                    print(f"subscribed {len(channels)}", flush=True)
                elif message[0] == 0x01:
                    topic = channels[struct.unpack_from("<I", message, 1)[0]]
                    counts[topic] = counts.get(topic, 0) + 1
        reader = asyncio.ensure_future(read())
        await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
        reader.cancel()
    print(json.dumps(counts), flush=True)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1]))
