"""Counts the messages of a recording chunk by chunk with the `mcap` package alone (no servo
code), using the file's own chunk index: a chunk that fails to decode (or its CRC check) is
counted as failed and the others are decoded, which is what a reader with the index can
recover from a file damaged in the middle.

usage: count_by_chunk_index.py FILE.mcap   (prints one JSON object)
"""

import io
import json
import sys

from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import ReadDataStream, breakup_chunk


def main():
    path = sys.argv[1]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        messages = 0
        failed = []
        for number, ci in enumerate(indexes, start=1):
            f.seek(ci.chunk_start_offset + 9)  # opcode and record length
            body = f.read(ci.chunk_length - 9)
            try:
                chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                records = breakup_chunk(chunk, validate_crc=True)
            except Exception:  # noqa: BLE001 - any failure is a chunk it cannot decode
                failed.append(number)
                continue
            messages += sum(isinstance(r, Message) for r in records)
    print(
        json.dumps(
            {
                "chunks": len(indexes),
                "failed_chunks": failed,
                "messages": messages,
                "statistics_message_count": summary.statistics.message_count,
            }
        )
    )


if __name__ == "__main__":
    main()
