"""Peers' speed on the same events as `repr_speed`: dv-processing 2.0 TimeSurface,
Accumulator and BackgroundActivityNoiseFilter (C++ through its Python binding, whole event
store in one call), tonic 1.7 ToFrame and ToVoxelGrid (numpy). Best of N runs, one JSON line
each.

Usage: bench_repr.py EVENTS.npy EVENTS.aedat4 [RUNS]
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
    npy, aedat = sys.argv[1], sys.argv[2]
    runs = int(sys.argv[3]) if len(sys.argv) > 3 else 5
    import dv_processing as dv

    rec = dv.io.MonoCameraRecording(aedat)
    res = rec.getEventResolution()
    store = dv.EventStore()
    while True:
        b = rec.getNextEventBatch()
        if b is None:
            break
        store.add(b)
    n = len(store)

    def report(impl, what, secs, count=n):
        print(json.dumps({"impl": impl, "what": what, "events": count, "seconds": secs,
                          "mev_s": count / secs / 1e6}), flush=True)

    def ts():
        s = dv.TimeSurface(res)
        s.accept(store)

    report("dv-processing", "timesurface_update", best(runs, ts))

    def acc():
        a = dv.Accumulator(res)
        a.accept(store)

    report("dv-processing", "accumulator", best(runs, acc))

    def baf():
        f = dv.noise.BackgroundActivityNoiseFilter(
            res, backgroundActivityDuration=datetime.timedelta(microseconds=2000))
        f.accept(store)
        f.generateEvents()

    report("dv-processing", "baf", best(runs, baf))

    from tonic.functional import to_frame_numpy, to_voxel_grid_numpy

    ev = np.load(npy)
    tev = np.zeros(len(ev), dtype=[("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")])
    for k in "xytp":
        tev[k] = ev[k]
    w, h = int(ev["x"].max()) + 1, int(ev["y"].max()) + 1
    sensor = (max(w, res[0]), max(h, res[1]), 2)
    report("tonic", "histogram",
           best(max(1, runs // 2), lambda: to_frame_numpy(tev, sensor, n_time_bins=1)), len(ev))
    report("tonic", "voxel_5_bins",
           best(max(1, runs // 2), lambda: to_voxel_grid_numpy(tev.copy(), sensor, 5)), len(ev))


if __name__ == "__main__":
    main()
