#!/usr/bin/env python3
"""Read speed of the peers on large event files (run it pinned to one core: taskset -c 0).

Usage: bench_peers.py BIG.raw BIG.aedat4 [ROUNDS]

- faery 0.7.1 reading the EVT 3.0 file (faery.events_stream_from_file, every packet);
- dv-processing 2.0.4 reading the AEDAT4 file (dv.io.MonoCameraRecording.getNextEventBatch until
  None; events are counted with the batch's size, no conversion to numpy);
- faery reading the AEDAT4 file too, for reference.

Each measurement is the best of ROUNDS (default 3) full reads from the page cache (one warm-up
read first). Prints one JSON line per measurement: {"peer", "file", "events", "seconds", "mev_s"}.
"""

from __future__ import annotations

import json
import os
import sys
import time


def faery_read(path: str) -> int:
    import faery

    n = 0
    for packet in faery.events_stream_from_file(path):
        n += len(packet)
    return n


def dv_read(path: str) -> int:
    import dv_processing as dv

    recording = dv.io.MonoCameraRecording(path)
    n = 0
    while True:
        batch = recording.getNextEventBatch()
        if batch is None:
            break
        n += batch.size()
    return n


def measure(name: str, read, path: str, rounds: int) -> dict:
    read(path)  # warm-up: page cache, imports
    best = float("inf")
    best_cpu = float("inf")
    events = 0
    for _ in range(rounds):
        start, cpu = time.perf_counter(), time.process_time()
        events = read(path)
        best = min(best, time.perf_counter() - start)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return {
        "peer": name,
        "file": path,
        "bytes": os.path.getsize(path),
        "events": events,
        "seconds": round(best, 4),
        "mev_s": round(events / best / 1e6, 2),
        # CPU time of the process (all its threads) during the read: on a loaded machine the
        # cost of the work, where the wall time also counts other processes' turns.
        "cpu_seconds": round(best_cpu, 4),
        "cpu_mev_s": round(events / best_cpu / 1e6, 2) if best_cpu > 0 else None,
    }


def main() -> int:
    if len(sys.argv) not in (3, 4):
        print(__doc__, file=sys.stderr)
        return 2
    raw, aedat = sys.argv[1], sys.argv[2]
    rounds = int(sys.argv[3]) if len(sys.argv) == 4 else 3
    if hasattr(os, "sched_getaffinity"):
        print(json.dumps({"cpus": sorted(os.sched_getaffinity(0))}), flush=True)
    for name, read, path in [
        ("faery-evt3", faery_read, raw),
        ("dv-processing-aedat4", dv_read, aedat),
        ("faery-aedat4", faery_read, aedat),
    ]:
        print(json.dumps(measure(name, read, path, rounds)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
