"""Compares `panoptes events render` / `panoptes events filter` outputs with the peers'
definitions on the same events.

Usage: check_repr.py MANIFEST.json

The manifest lists cases {"check", "events" (a .npy of the input events), "aedat4" (the same
events as an AEDAT4 file for dv-processing), "ours" (our output file), "width", "height",
parameters}. Prints one JSON line per case: {"check", "status": "ok"|"mismatch"|"error",
"max_abs_err", ...}; exits 1 when any case is not ok.

Peers: tonic 1.7 (ToFrame, ToVoxelGrid), dv-processing 2.0 (Accumulator,
BackgroundActivityNoiseFilter), and numpy transcriptions of the published definitions where a
peer has none (rpg_e2vid's voxel grid, the per-polarity time surface).
"""

import datetime
import json
import sys

import numpy as np


def load_events(path):
    ev = np.load(path)
    return ev


def tonic_events(ev):
    out = np.zeros(len(ev), dtype=[("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")])
    for k in "xytp":
        out[k] = ev[k]
    return out


def window(ev, start, end):
    a = np.searchsorted(ev["t"], start, side="left")
    b = np.searchsorted(ev["t"], end, side="left")
    return ev[a:b]


def dv_batches(path):
    import dv_processing as dv

    rec = dv.io.MonoCameraRecording(path)
    while True:
        batch = rec.getNextEventBatch()
        if batch is None:
            break
        yield batch


def check_histogram(c, ev, ours):
    from tonic.functional import to_frame_numpy

    w, h = c["width"], c["height"]
    win = window(ev, c["start_us"], c["end_us"])
    frames = to_frame_numpy(
        tonic_events(win),
        (w, h, 2),
        time_window=c["end_us"] - c["start_us"],
        start_time=c["start_us"],
        end_time=c["end_us"],
    )
    peer = np.asarray(frames[0]).astype(np.int64)
    return ours.astype(np.int64), peer, 0.0, {"events": int(len(win))}


def e2vid_voxel(win, bins, w, h):
    """rpg_e2vid's events_to_voxel_grid, transcribed: (bins - 1) normalisation."""
    grid = np.zeros(bins * h * w, np.float64)
    if len(win) == 0:
        return grid.reshape(bins, h, w)
    t = win["t"].astype(np.float64)
    dt = t[-1] - t[0]
    if dt == 0:
        dt = 1.0
    ts = (bins - 1) * (t - t[0]) / dt
    xs = win["x"].astype(np.int64)
    ys = win["y"].astype(np.int64)
    pols = np.where(win["p"] > 0, 1.0, -1.0)
    tis = ts.astype(np.int64)
    dts = ts - tis
    left = tis < bins
    np.add.at(grid, xs[left] + ys[left] * w + tis[left] * w * h, pols[left] * (1.0 - dts[left]))
    right = (tis + 1) < bins
    np.add.at(grid, xs[right] + ys[right] * w + (tis[right] + 1) * w * h, pols[right] * dts[right])
    return grid.reshape(bins, h, w)


def check_voxel(c, ev, ours):
    w, h, bins = c["width"], c["height"], c["bins"]
    win = window(ev, c["start_us"], c["end_us"])
    if c["norm"] == "tonic":
        from tonic.functional import to_voxel_grid_numpy

        peer = np.asarray(to_voxel_grid_numpy(tonic_events(win), (w, h, 2), bins)).reshape(bins, h, w)
    else:
        peer = e2vid_voxel(win, bins, w, h)
    return ours, peer, 1e-4, {"events": int(len(win))}


def check_timesurface(c, ev, ours):
    w, h = c["width"], c["height"]
    win = window(ev, c["start_us"], c["end_us"])
    t_ref = c["end_us"]
    peer = np.zeros((2, h, w), np.float64)
    for p in (0, 1):
        sel = win[(win["p"] > 0) == bool(p)]
        last = np.full(h * w, np.iinfo(np.int64).min, np.int64)
        np.maximum.at(last, sel["y"].astype(np.int64) * w + sel["x"], sel["t"])
        fired = last != np.iinfo(np.int64).min
        plane = np.zeros(h * w)
        plane[fired] = np.exp(-(t_ref - last[fired]) / c["tau_us"])
        peer[p] = plane.reshape(h, w)
    return ours, peer, 1e-6, {"events": int(len(win))}


def check_accumulator(c, ev, ours):
    import dv_processing as dv

    acc = None
    for batch in dv_batches(c["aedat4"]):
        if acc is None:
            acc = dv.Accumulator((c["width"], c["height"]))
        acc.accept(batch)
    peer = acc.getPotentialSurface().astype(np.float64)
    frame = acc.generateFrame().image.astype(np.int64)
    ours8 = np.clip(np.round(ours.astype(np.float64) * 255.0), 0, 255).astype(np.int64)
    extra = {"max_frame_err_lsb": int(np.abs(ours8 - frame).max())}
    if extra["max_frame_err_lsb"] > 1:
        return ours, peer, -1.0, extra
    return ours, peer, 1.0 / 255.0, extra


def check_baf(c, ev, ours):
    import dv_processing as dv

    res = (c["width"], c["height"])
    f = dv.noise.BackgroundActivityNoiseFilter(
        res, backgroundActivityDuration=datetime.timedelta(microseconds=c["duration_us"])
    )
    kept = []
    for batch in dv_batches(c["aedat4"]):
        f.accept(batch)
        kept.append(f.generateEvents().numpy())
    kept = np.concatenate(kept)
    peer = np.stack([kept["timestamp"], kept["x"], kept["y"], kept["polarity"]]).astype(np.int64)
    mine = np.stack([ours["t"], ours["x"], ours["y"], ours["p"]]).astype(np.int64)
    extra = {"peer_kept": int(peer.shape[1]), "ours_kept": int(mine.shape[1]), "input": int(len(ev))}
    return mine, peer, 0.0, extra


CHECKS = {
    "histogram": check_histogram,
    "voxel": check_voxel,
    "timesurface": check_timesurface,
    "accumulator": check_accumulator,
    "baf": check_baf,
}


def main():
    cases = json.load(open(sys.argv[1]))
    failed = False
    for c in cases:
        line = {"check": c["name"]}
        try:
            ev = load_events(c["events"])
            ours = np.load(c["ours"])
            mine, peer, tol, extra = CHECKS[c["check"]](c, ev, ours)
            line.update(extra)
            if mine.shape != peer.shape:
                line.update(status="mismatch", reason=f"shape {mine.shape} vs {peer.shape}")
            else:
                err = float(np.abs(mine.astype(np.float64) - peer.astype(np.float64)).max()) if mine.size else 0.0
                line["max_abs_err"] = err
                line["nonzero"] = int(np.count_nonzero(peer))
                line["status"] = "ok" if tol >= 0 and err <= tol else "mismatch"
        except Exception as e:  # report, never hide
            line.update(status="error", reason=f"{type(e).__name__}: {e}")
        failed |= line["status"] != "ok"
        print(json.dumps(line), flush=True)
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
