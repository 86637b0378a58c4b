#!/usr/bin/env python3
"""Opens event files written by panoptes with the peers and compares their summaries.

Usage: check_files.py MANIFEST.json

The manifest is a JSON list of objects:
  {"path": "...", "kind": "evt3" | "evt2" | "evt21" | "aedat4" | "dat" | "csv" | "npy",
   "expected": {"count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count"},
   "width": W, "height": H,        # optional: the sensor size (CSV has none in faery's reader)
   "t_offset_us": N}               # optional: added to the times a peer reads (the RAW header
                                   # key `t_offset_us` that panoptes writes and peers ignore)

Peers per kind: faery for RAW (EVT 3.0, 2.0), AEDAT4, DAT and CSV; dv-processing for AEDAT4;
numpy.load for npy. EVT 2.1 has no peer here: faery 0.7.1 parses its header but its decoder
panics ("not yet implemented: implement EVT2.1"); an "evt21" entry is tried with faery and
reported as an error. For each file and peer, prints one JSON line
  {"path", "kind", "peer", "status": "ok" | "mismatch" | "error", "summary", "expected", ...}
and exits 1 if any line is not "ok".
"""

from __future__ import annotations

import json
import sys
import traceback

import numpy

KEYS = ("count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count")


class Summary:
    """The exact summary of a stream of packets (same definition as panoptes_codec::Summary)."""

    def __init__(self, t_offset_us: int = 0) -> None:
        self.t_offset_us = int(t_offset_us)
        self.count = 0
        self.t_first: int | None = None
        self.t_last: int | None = None
        self.sum_dt = 0
        self.sum_x = 0
        self.sum_y = 0
        self.on_count = 0

    def add(self, t, x, y, on) -> None:
        n = len(t)
        if n == 0:
            return
        t = numpy.asarray(t, dtype=numpy.int64) + numpy.int64(self.t_offset_us)
        if self.t_first is None:
            self.t_first = int(t[0])
        # Per-packet int64 sums: a packet's (t - t_first) values stay far below 2^63 / n.
        self.sum_dt += int(numpy.sum(t - numpy.int64(self.t_first), dtype=numpy.int64))
        self.sum_x += int(numpy.sum(numpy.asarray(x), dtype=numpy.uint64))
        self.sum_y += int(numpy.sum(numpy.asarray(y), dtype=numpy.uint64))
        self.on_count += int(numpy.count_nonzero(numpy.asarray(on)))
        self.count += n
        self.t_last = int(t[-1])

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in KEYS}


def faery_summary(entry: dict) -> dict:
    import faery

    kind = entry["kind"]
    kwargs: dict = {}
    if "width" in entry and "height" in entry:
        kwargs["dimensions_fallback"] = (int(entry["width"]), int(entry["height"]))
    if kind in ("evt3", "evt2", "evt21"):
        kwargs["version_fallback"] = {"evt3": "evt3", "evt2": "evt2", "evt21": "evt2.1"}[kind]
        kwargs["file_type"] = "evt"
    elif kind == "aedat4":
        kwargs["file_type"] = "aedat"
    elif kind == "dat":
        kwargs["file_type"] = "dat"
    elif kind == "csv":
        kwargs["file_type"] = "csv"
    else:
        raise ValueError(f"faery does not read {kind}")
    summary = Summary(entry.get("t_offset_us", 0))
    for packet in faery.events_stream_from_file(entry["path"], **kwargs):
        summary.add(packet["t"], packet["x"], packet["y"], packet["on"])
    return summary.as_dict()


def dv_summary(entry: dict) -> dict:
    import dv_processing as dv

    recording = dv.io.MonoCameraRecording(entry["path"])
    if not recording.isEventStreamAvailable():
        raise ValueError("dv-processing finds no event stream")
    summary = Summary(entry.get("t_offset_us", 0))
    while True:
        batch = recording.getNextEventBatch()
        if batch is None:
            break
        a = batch.numpy()
        summary.add(a["timestamp"], a["x"], a["y"], a["polarity"])
    return summary.as_dict()


def numpy_summary(entry: dict) -> dict:
    a = numpy.load(entry["path"], mmap_mode="r")
    summary = Summary(entry.get("t_offset_us", 0))
    chunk = 1 << 20
    for start in range(0, len(a), chunk):
        p = a[start : start + chunk]
        summary.add(p["t"], p["x"], p["y"], p["p"])
    return summary.as_dict()


PEERS = {
    "evt3": [("faery", faery_summary)],
    "evt2": [("faery", faery_summary)],
    "evt21": [("faery", faery_summary)],
    "aedat4": [("faery", faery_summary), ("dv-processing", dv_summary)],
    "dat": [("faery", faery_summary)],
    "csv": [("faery", faery_summary)],
    "npy": [("numpy", numpy_summary)],
}


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    with open(sys.argv[1], encoding="utf-8") as f:
        manifest = json.load(f)
    failures = 0
    for entry in manifest:
        kind = entry["kind"]
        peers = PEERS.get(kind)
        if not peers:
            print(json.dumps({"path": entry["path"], "kind": kind, "status": "error",
                              "error": f"no peer reads {kind}"}), flush=True)
            failures += 1
            continue
        want = {k: entry["expected"][k] for k in KEYS}
        for peer, read in peers:
            line = {"path": entry["path"], "kind": kind, "peer": peer}
            try:
                got = read(entry)
            except (KeyboardInterrupt, SystemExit):
                raise
            except BaseException as e:  # noqa: BLE001 - pyo3's PanicException is no Exception
                line.update(status="error", error=f"{type(e).__name__}: {e}",
                            traceback=traceback.format_exc(limit=3))
                failures += 1
            else:
                ok = got == want
                line.update(status="ok" if ok else "mismatch", summary=got, expected=want)
                if not ok:
                    line["differ"] = [k for k in KEYS if got[k] != want[k]]
                    failures += 1
            print(json.dumps(line), flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
