#!/usr/bin/env python3
"""Check an MCAP recording of bpc-daqd with the generic Python readers.

Reads every message with `mcap.reader.make_reader`, decodes the raw topics with
`mcap_protobuf.decoder.DecoderFactory` (the schema in the file is all it
needs) and the JSON topics with `json.loads`, recomputes per source the
blocks, samples, sum of samples, first and last sample, and the decimated and
event counts, and compares them with the expected JSON (`inspect()` output).

Usage: recording_check.py FILE.mcap EXPECTED.json
Exit 0 with one summary line when everything matches; exit 1 listing what differs.
"""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def recompute(path):
    sources = {}
    decimated = 0
    events = 0
    topics = {}
    factory = DecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.message_encoding == "protobuf":
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                block = decoders[channel.id](message.data)
                width = block.channels
                values = list(block.samples)
                if width != 4 or len(values) % width != 0:
                    raise SystemExit(f"{channel.topic}: block {block.sequence} has {len(values)} values, channels={width}")
                rows = [values[i : i + width] for i in range(0, len(values), width)]
                s = sources.setdefault(
                    block.source,
                    {"blocks": 0, "samples": 0, "sum_samples": 0, "first_sample": None, "last_sample": None, "gaps": 0},
                )
                s["blocks"] += 1
                s["samples"] += len(rows)
                s["sum_samples"] += sum(values)
                if rows:
                    if s["first_sample"] is None:
                        s["first_sample"] = rows[0]
                    s["last_sample"] = rows[-1]
                if block.gap_before > 0:
                    s["gaps"] += 1
                if list(block.channel_names) == [] or block.volts_per_count <= 0:
                    raise SystemExit(f"{channel.topic}: block {block.sequence} lacks channel names or volts_per_count")
            elif channel.message_encoding == "json":
                value = json.loads(message.data)
                if schema.name == "foxglove.Log":
                    events += 1
                    t = value["timestamp"]["sec"] * 1_000_000_000 + value["timestamp"]["nsec"]
                    if t != message.log_time:
                        raise SystemExit(f"event at log time {message.log_time} has timestamp {t}")
                elif channel.topic == "/bpc/decimated":
                    decimated += 1
                    if value["time_ns"] != message.log_time:
                        raise SystemExit(f"decimated row time_ns {value['time_ns']} != log time {message.log_time}")
    return {"sources": sources, "decimated_rows": decimated, "events": events, "topics": topics}


def main():
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    path, expected_path = sys.argv[1], sys.argv[2]
    with open(expected_path) as f:
        expected = json.load(f)
    got = recompute(path)
    differences = []
    for key in ("decimated_rows", "events", "topics"):
        if got[key] != expected.get(key):
            differences.append(f"{key}: file has {got[key]!r}, expected {expected.get(key)!r}")
    names = sorted(set(got["sources"]) | set(expected.get("sources", {})))
    for name in names:
        g = got["sources"].get(name)
        e = expected.get("sources", {}).get(name)
        if g is None or e is None:
            differences.append(f"source {name}: in file: {g is not None}, in expected: {e is not None}")
            continue
        for field in ("blocks", "samples", "sum_samples", "first_sample", "last_sample"):
            if g[field] != e.get(field):
                differences.append(f"source {name} {field}: file has {g[field]!r}, expected {e.get(field)!r}")
        gaps_with_samples = sum(1 for gap in e.get("gaps", []) if gap.get("missing_samples", 0) > 0)
        if g["gaps"] != gaps_with_samples:
            differences.append(f"source {name} blocks after a gap: file has {g['gaps']}, expected {gaps_with_samples}")
    if differences:
        print(f"recording_check: {path} differs from {expected_path}:", file=sys.stderr)
        for d in differences:
            print(f"  - {d}", file=sys.stderr)
        return 1
    total_blocks = sum(s["blocks"] for s in got["sources"].values())
    total_samples = sum(s["samples"] for s in got["sources"].values())
    print(
        f"recording_check: OK {path}: {len(got['sources'])} sources, {total_blocks} blocks, "
        f"{total_samples} samples, {got['decimated_rows']} decimated rows, {got['events']} events"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
