"""A Foxglove WebSocket client that is not ours (foxglove.sdk.v1, the protocol once named
foxglove.websocket.v1; both are offered).

Connects to ws://127.0.0.1:PORT, subscribes to TOPICS as they are advertised, and prints one
JSON object once each topic has delivered WANT messages (or exits 1 after the timeout).
"""

from __future__ import annotations

import asyncio
import json
import struct
import sys
from typing import Any

import websockets

MESSAGE_DATA = 0x01


async def watch(port: int, topics: list[str], want: int, timeout_s: float) -> dict[str, Any]:
    seen: dict[str, dict[str, Any]] = {}
    by_subscription: dict[int, str] = {}
    uri = f"ws://127.0.0.1:{port}"
    async with websockets.connect(
        uri, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]
    ) as ws:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while len(seen) < len(topics) or any(s["messages"] < want for s in seen.values()):
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise TimeoutError(f"after {timeout_s} s: {seen}")
            frame = await asyncio.wait_for(ws.recv(), remaining)
            if isinstance(frame, str):
                message = json.loads(frame)
                if message.get("op") != "advertise":
                    continue
                subscriptions = []
                for channel in message["channels"]:
                    if channel["topic"] in topics and channel["topic"] not in seen:
                        sub = len(by_subscription) + 1
                        by_subscription[sub] = channel["topic"]
                        seen[channel["topic"]] = {
                            "schema": channel["schemaName"],
                            "encoding": channel["encoding"],
                            "messages": 0,
                        }
                        subscriptions.append({"id": sub, "channelId": channel["id"]})
                if subscriptions:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            elif frame[0] == MESSAGE_DATA:
                (sub,) = struct.unpack_from("<I", frame, 1)
                payload = frame[13:]
                entry = seen[by_subscription[sub]]
                entry["messages"] += 1
                if entry["encoding"] == "json":
                    entry["keys"] = sorted(json.loads(payload))
                else:
                    entry["has_png"] = b"\x89PNG" in payload
    return seen


if __name__ == "__main__":
    port, want = int(sys.argv[1]), int(sys.argv[2])
    print(json.dumps(asyncio.run(watch(port, sys.argv[3:], want, timeout_s=30.0))), flush=True)
