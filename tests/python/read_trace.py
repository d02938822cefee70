"""Reads a servo recording with the `mcap` package alone (no servo code): checks the
encodings, and writes every trace sample, in file order, packed in the 120-byte layout of
ipc_types::TraceSample, so the Rust test compares them bit for bit with what was sent.

usage: read_trace.py FILE.mcap OUT.bin   (prints one JSON object)
"""

import json
import struct
import sys

from mcap.reader import make_reader

# cycle, timestamp_ns, r, v, a, y, e, sliding, u_ff, u_fb, u_sw, u, gains_version,
# profile_start_cycle, state, flags
TRACE = struct.Struct("<QQ10dQQII")
FLOATS = ["r_m", "v_mps", "a_mps2", "y_m", "e_m", "sliding", "u_ff_n", "u_fb_n", "u_sw_n", "u_n"]


def main():
    path, out = sys.argv[1], sys.argv[2]
    counts = {}
    encodings = set()
    trace = 0
    with open(path, "rb") as f, open(out, "wb") as o:
        reader = make_reader(f)
        summary = reader.get_summary()
        stats = summary.statistics
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            encodings.add((schema.encoding, channel.message_encoding))
            if schema.name != "servo.TraceSample":
                continue
            assert "properties" in json.loads(schema.data)
            m = json.loads(message.data)
            o.write(
                TRACE.pack(
                    m["cycle"],
                    m["timestamp_ns"],
                    *[float(m[k]) for k in FLOATS],
                    m["gains_version"],
                    m["profile_start_cycle"],
                    m["state"],
                    m["flags"],
                )
            )
            trace += 1
    print(
        json.dumps(
            {
                "trace": trace,
                "channels": counts,
                "encodings": sorted("/".join(e) for e in encodings),
                "statistics_message_count": stats.message_count,
                "statistics_chunk_count": stats.chunk_count,
            }
        )
    )


main()
