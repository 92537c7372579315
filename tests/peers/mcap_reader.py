"""Reads a gazepilot recording with the PyPI `mcap` reader and reports what it found.

The reader is not ours: `mcap` parses the file, `mcap-protobuf-support` decodes the Foxglove
schemas from the descriptors the file carries, and the JSON channels go through `json`.
Prints one JSON object: per topic the message count, schema and encoding, and a few decoded
fields that show the messages are what they claim to be.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding: str, schema: Any) -> Any:
        if message_encoding != "json":
            return None
        return lambda data: json.loads(data)


def read(path: str) -> dict[str, Any]:
    topics: dict[str, dict[str, Any]] = {}
    checks: dict[str, Any] = {"png_frames": 0, "ticks_with_outputs": 0}
    with open(path, "rb") as stream:
        reader = make_reader(
            stream, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()]
        )
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            entry = topics.setdefault(
                channel.topic,
                {
                    "messages": 0,
                    "schema": schema.name if schema else None,
                    "encoding": channel.message_encoding,
                },
            )
            entry["messages"] += 1
            if channel.topic == "/camera/colour":
                checks["png_frames"] += int(bytes(decoded.data[:8]) == PNG_MAGIC)
            elif channel.topic == "/camera/depth":
                checks["depth"] = [decoded.width, decoded.height, decoded.encoding]
            elif channel.topic == "/attention/heatmap":
                checks["heatmap"] = [decoded.width, decoded.height, decoded.encoding]
            elif channel.topic == "/attention/scanpath":
                checks["fixations"] = len(decoded.points[0].points)
            elif channel.topic == "/core/tick":
                checks["ticks_with_outputs"] += int("outputs" in decoded)
            elif channel.topic == "/tf":
                checks["frames"] = sorted(t.child_frame_id for t in decoded.transforms)
        summary = reader.get_summary()
        metadata = [m.name for m in reader.iter_metadata()]
    return {
        "topics": topics,
        "checks": checks,
        "metadata": metadata,
        "message_count": summary.statistics.message_count if summary else None,
    }


if __name__ == "__main__":
    print(json.dumps(read(sys.argv[1])))
