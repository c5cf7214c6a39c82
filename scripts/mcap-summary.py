#!/usr/bin/env python3
"""Reads every message of an MCAP with the independent Python readers (PyPI's `mcap` and
`mcap-protobuf-support`) and prints one JSON object: per topic its schema name and encoding,
message encoding, how many messages, how many decoded, and how many samples (a JSON message
of samples in columns, a `time_s` list, counts its samples, as does one with a `samples` list,
written before; any other one counts one). Used by tests/e2e/recording.rs."""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    decoder = DecoderFactory()
    topics = {}
    metadata = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[decoder])
        for m in reader.iter_metadata():
            metadata[m.name] = dict(m.metadata)
        for schema, channel, message in reader.iter_messages():
            t = topics.setdefault(channel.topic, {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "message_encoding": channel.message_encoding,
                "messages": 0,
                "decoded": 0,
                "samples": 0,
                "first": None,
            })
            t["messages"] += 1
            if channel.message_encoding == "json":
                value = json.loads(message.data)
                if isinstance(value.get("time_s"), list):
                    t["samples"] += len(value["time_s"])
                elif isinstance(value.get("samples"), list):
                    t["samples"] += len(value["samples"])
                else:
                    t["samples"] += 1
            else:
                decode = decoder.decoder_for(channel.message_encoding, schema)
                proto = decode(message.data)
                value = {"frame_id": getattr(proto, "frame_id", None),
                         "ranges": len(getattr(proto, "ranges", []))}
                t["samples"] += 1
            t["decoded"] += 1
            if t["first"] is None:
                t["first"] = value if channel.message_encoding != "json" else sorted(value)
    print(json.dumps({"topics": topics, "metadata": metadata}))


if __name__ == "__main__":
    main(sys.argv[1])
