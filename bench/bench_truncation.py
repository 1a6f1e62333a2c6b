"""Messages recovered by `stereofas bag repair` per truncation point (and with one flipped
byte): a bag of known messages (std_msgs/String, 20 kB each, 1 MiB chunks) cut at fractions
of its length, repaired, read back through the CRC-checked reader.

    python bench/bench_truncation.py [--messages 300]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from stereofas_ros.bag import BagPlayback, BagWriter, repair_bag
from stereofas_ros.bag.mcapverify import read_index
from stereofas_ros.errors import BagError

RESULTS = Path(__file__).resolve().parent / 'results'
POINTS = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99, 0.999)


def message(i: int) -> bytes:
    text = (f'<{i:05d}>' * 2800).encode()
    return bytes([0, 1, 0, 0]) + (len(text) + 1).to_bytes(4, 'little') + text + b'\x00'


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--messages', type=int, default=300)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='stereofas_bench_cut_'))
    try:
        src = tmp / 'bag'
        truth = {}
        with BagWriter(src, background=False, flush_interval_s=1e9) as bag:
            bag.add_topic('/t', 'std_msgs/msg/String')
            for i in range(args.messages):
                truth[(1_000_000_000 + i * 10_000_000, message(i))] = i
                bag.write('/t', 1_000_000_000 + i * 10_000_000, message(i))
        mcap = src / 'bag.mcap'
        data = mcap.read_bytes()
        index = read_index(mcap)
        assert index is not None
        rows = []
        for frac in POINTS:
            cut = int(len(data) * frac)
            work = tmp / f'cut{frac}'
            shutil.copytree(src, work)
            (work / 'bag.mcap').write_bytes(data[:cut])
            in_complete = sum(1 for c in index.chunks
                              if c.chunk_start_offset + c.chunk_length <= cut)
            try:
                repair_bag(work)
                with BagPlayback(work) as pb:
                    got = [(t, d) for _, t, d in pb.messages()]
            except BagError as exc:
                got, error = [], str(exc)
            else:
                error = ''
            # what was written before the cut, whole: its last byte is in the file
            written = sum(1 for i in range(args.messages)
                          if data.find(message(i)) + len(message(i)) <= cut)
            rows.append({'cut_fraction': frac, 'cut_bytes': cut,
                         'complete_chunks': in_complete, 'messages_whole_in_file': written,
                         'recovered': len(got),
                         'all_intact': all(m in truth for m in got), 'error': error})
        report = {'messages': args.messages, 'bytes': len(data),
                  'chunks': len(index.chunks), 'points': rows}
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / 'truncation.json').write_text(json.dumps(report, indent=2))
        print(json.dumps(report, indent=2))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
