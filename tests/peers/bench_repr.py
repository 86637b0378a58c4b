"""Peers' speed on the same events as `repr_speed`: dv-processing 2.0 TimeSurface,
Accumulator and BackgroundActivityNoiseFilter (C++ through its Python binding, whole event
store in one call), tonic 1.7 ToFrame and ToVoxelGrid (numpy). Best of N runs, one JSON line
each.

Usage: bench_repr.py EVENTS.npy|EVENTS.csv WIDTH HEIGHT [EVENTS.aedat4] [RUNS]

Without an AEDAT4 file the dv-processing event store is filled from the npy/csv events (setup,
not timed).
"""

import datetime
import json
import sys
import time

import numpy as np


def best(runs, f):
    out = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        f()
        out = min(out, time.perf_counter() - t)
    return out


def main():
    path, width, height = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    aedat = sys.argv[4] if len(sys.argv) > 4 and sys.argv[4].endswith(".aedat4") else None
    runs = int(sys.argv[-1]) if sys.argv[-1].isdigit() and len(sys.argv) > 4 else 5
    import dv_processing as dv

    if path.endswith(".csv"):
        raw = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.int64)
        ev = np.zeros(len(raw), dtype=[("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])
        ev["t"], ev["x"], ev["y"], ev["p"] = raw[:, 0], raw[:, 1], raw[:, 2], raw[:, 3]
    else:
        ev = np.load(path)
    res = (width, height)
    store = dv.EventStore()
    if aedat:
        rec = dv.io.MonoCameraRecording(aedat)
        while True:
            b = rec.getNextEventBatch()
            if b is None:
                break
            store.add(b)
    else:
        for t, x, y, p in zip(ev["t"].tolist(), ev["x"].tolist(), ev["y"].tolist(), ev["p"].tolist()):
            store.push_back(t, x, y, bool(p))
    n = len(store)

    def report(impl, what, secs, count=n):
        print(json.dumps({"impl": impl, "file": path.rsplit("/", 1)[-1], "what": what,
                          "events": count, "seconds": secs,
                          "mev_s": count / secs / 1e6}), flush=True)

    def ts():
        s = dv.TimeSurface(res)
        s.accept(store)

    report("dv-processing", "timesurface_update", best(runs, ts))

    def acc():
        a = dv.Accumulator(res)
        a.accept(store)

    report("dv-processing", "accumulator", best(runs, acc))

    def acc_frame():
        a = dv.Accumulator(res)
        a.accept(store)
        a.generateFrame()

    report("dv-processing", "accumulator_with_frame", best(runs, acc_frame))

    def baf():
        f = dv.noise.BackgroundActivityNoiseFilter(
            res, backgroundActivityDuration=datetime.timedelta(microseconds=2000))
        f.accept(store)
        f.generateEvents()

    report("dv-processing", "baf", best(runs, baf))

    from tonic.functional import to_frame_numpy, to_voxel_grid_numpy

    tev = np.zeros(len(ev), dtype=[("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")])
    for k in "xytp":
        tev[k] = ev[k]
    sensor = (width, height, 2)
    report("tonic", "histogram",
           best(max(1, runs // 2), lambda: to_frame_numpy(tev, sensor, n_time_bins=1)), len(ev))
    report("tonic", "voxel_5_bins",
           best(max(1, runs // 2), lambda: to_voxel_grid_numpy(tev.copy(), sensor, 5)), len(ev))


if __name__ == "__main__":
    main()
