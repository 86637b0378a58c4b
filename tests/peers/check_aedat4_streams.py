"""Reads every stream of a multi-camera AEDAT4 file with dv-processing and prints, per camera
named on the command line, one JSON line: the counts of events, frames, IMU samples and
triggers, the events' exact sums, and the frames' sizes.

usage: check_aedat4_streams.py FILE CAMERA [CAMERA...]
"""

import json
import sys

import dv_processing as dv


def camera_summary(path, camera):
    rec = dv.io.MonoCameraRecording(path, camera)
    out = {
        "camera": rec.getCameraName(),
        "events": None,
        "frames": None,
        "imu": None,
        "triggers": None,
    }
    if rec.isEventStreamAvailable():
        count = sum_x = sum_y = on = 0
        t_first = t_last = None
        resolution = rec.getEventResolution()
        while True:
            batch = rec.getNextEventBatch()
            if batch is None:
                break
            if len(batch) == 0:
                continue
            arr = batch.numpy()
            count += len(arr)
            sum_x += int(arr["x"].astype("int64").sum())
            sum_y += int(arr["y"].astype("int64").sum())
            on += int(arr["polarity"].astype("int64").sum())
            if t_first is None:
                t_first = int(arr["timestamp"][0])
            t_last = int(arr["timestamp"][-1])
        out["events"] = count
        out["t_first"] = t_first
        out["t_last"] = t_last
        out["sum_x"] = sum_x
        out["sum_y"] = sum_y
        out["on_count"] = on
        out["width"], out["height"] = int(resolution[0]), int(resolution[1])
    if rec.isFrameStreamAvailable():
        n = 0
        sizes = set()
        while True:
            f = rec.getNextFrame()
            if f is None:
                break
            n += 1
            sizes.add((int(f.image.shape[1]), int(f.image.shape[0])))
        out["frames"] = n
        out["frame_sizes"] = sorted(sizes)
    if rec.isImuStreamAvailable():
        n = 0
        while True:
            b = rec.getNextImuBatch()
            if b is None:
                break
            n += len(b)
        out["imu"] = n
    if rec.isTriggerStreamAvailable():
        n = 0
        while True:
            b = rec.getNextTriggerBatch()
            if b is None:
                break
            n += len(b)
        out["triggers"] = n
    return out


def main():
    path = sys.argv[1]
    for camera in sys.argv[2:]:
        print(json.dumps(camera_summary(path, camera)), flush=True)


if __name__ == "__main__":
    main()
