"""The official Python MCAP writer on the same raw blocks as bpc's recorder (`mcap_write` bench).

    python mcap_write.py --messages FILE --schema FILE --topics T0,T1,T2,T3 --chunk-bytes N
                         --repeats R --compare BPC.mcap --out FILE

The messages are already encoded (bpc.RawBlock protobuf, by the Rust side): the peer times only
what the `mcap` package does, writing them with zstd chunks of --chunk-bytes, one protobuf schema
and four channels, as its documentation shows. After timing, it reads its own file and bpc's
back with the official reader and compares the raw messages (topic, log time, bytes). On stdout:
one JSON object (times, peak RSS, versions); in --out: [1 if the files hold the same messages
else 0, messages compared, the size of its file in bytes] as little-endian f64. The writer
compresses with `zstandard.compress` at its default level (3); its API has no level.
"""

import argparse
import json
import os
import resource
import struct
import sys
import tempfile
import time
from importlib.metadata import version

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def load_messages(path):
    data = open(path, "rb").read()
    out, pos = [], 0
    while pos < len(data):
        source, log_time, sequence, length = struct.unpack_from("<HQII", data, pos)
        pos += 18
        out.append((source, log_time, sequence, data[pos : pos + length]))
        pos += length
    return out


def write(path, messages, schema, topics, chunk_bytes):
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        writer.start(profile="", library="python mcap")
        schema_id = writer.register_schema(name="bpc.RawBlock", encoding="protobuf", data=schema)
        channels = [
            writer.register_channel(topic=t, message_encoding="protobuf", schema_id=schema_id)
            for t in topics
        ]
        for source, log_time, sequence, data in messages:
            writer.add_message(
                channel_id=channels[source],
                log_time=log_time,
                data=data,
                publish_time=log_time,
                sequence=sequence,
            )
        writer.finish()


def raw_messages(path, topics):
    with open(path, "rb") as f:
        return [
            (channel.topic, message.log_time, bytes(message.data))
            for _, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=False)
        ]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", required=True)
    ap.add_argument("--schema", required=True)
    ap.add_argument("--topics", required=True)
    ap.add_argument("--chunk-bytes", type=int, required=True)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--compare", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    messages = load_messages(args.messages)
    schema = open(args.schema, "rb").read()
    topics = args.topics.split(",")
    fd, path = tempfile.mkstemp(suffix=".mcap")
    os.close(fd)
    try:
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            write(path, messages, schema, topics, args.chunk_bytes)
            times.append(time.perf_counter() - t0)
        size = os.path.getsize(path)
        ours = raw_messages(path, topics)
        theirs = raw_messages(args.compare, topics)
    finally:
        os.remove(path)
    same = ours == theirs and len(ours) == len(messages)
    np.array([1.0 if same else 0.0, float(len(theirs)), float(size)], dtype="<f8").tofile(args.out)
    versions = {"python": sys.version.split()[0], "mcap": version("mcap"), "zstandard": version("zstandard")}
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"times_s": times, "peak_rss_kib": peak_kib, "versions": versions}))


if __name__ == "__main__":
    main()
