#!/usr/bin/env python3
"""Peer figure for the BEV benchmark: cv2.remap of the four cameras through the maps that
`panoptes bev --map-out` writes (converted to CV_16SC2 fixed point), then the weighted sum with
numpy (float32), one thread. No gain balance (ours does it in the same time).

    target/peers-venv/bin/python tests/peers/bench_bev.py --panoptes target/release/panoptes \
        --rig config/examples/rigs/sim-surround.toml --dir /tmp/bev-peer --runs 20
"""

import argparse
import os
import subprocess
import time

import cv2
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--panoptes", required=True)
    ap.add_argument("--rig", required=True)
    ap.add_argument("--dir", required=True)
    ap.add_argument("--runs", type=int, default=20)
    a = ap.parse_args()
    os.makedirs(a.dir, exist_ok=True)
    sim = os.path.join(a.dir, "sim")
    maps = os.path.join(a.dir, "maps")
    subprocess.run([a.panoptes, "bev", "simulate", "--rig", a.rig, "--out-dir", sim], check=True,
                   stdout=subprocess.DEVNULL)
    subprocess.run([a.panoptes, "bev", "--rig", a.rig, "--map-out", maps], check=True,
                   stdout=subprocess.DEVNULL)
    cams = ["front", "left", "rear", "right"]
    cv2.setNumThreads(1)
    imgs = [cv2.imread(os.path.join(sim, f"{c}.png"), cv2.IMREAD_COLOR) for c in cams]
    fixed = []
    weights = []
    for c in cams:
        m = np.load(os.path.join(maps, f"{c}_map.npy"))
        m = np.where(np.isnan(m), -10.0, m).astype(np.float32)
        m1, m2 = cv2.convertMaps(m[..., 0], m[..., 1], cv2.CV_16SC2)
        fixed.append((m1, m2))
        weights.append(np.load(os.path.join(maps, f"{c}_weight.npy"))[..., None])

    def frame():
        acc = None
        for img, (m1, m2), w in zip(imgs, fixed, weights):
            r = cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            t = r.astype(np.float32) * w
            acc = t if acc is None else acc + t
        return np.clip(acc + 0.5, 0, 255).astype(np.uint8)

    frame()
    times = []
    cpu = []
    for _ in range(a.runs):
        t0 = time.perf_counter()
        c0 = time.thread_time()
        frame()
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    times.sort()
    cpu.sort()
    med = times[len(times) // 2]
    cmed = cpu[len(cpu) // 2]
    h, w = weights[0].shape[:2]
    print(f"cv2.remap x4 (CV_16SC2) + numpy weighted sum, 4 x {imgs[0].shape[1]}x{imgs[0].shape[0]}"
          f" -> {w}x{h}, 1 thread: wall median {med:.2f} ms ({1e3 / med:.0f} fps), min {times[0]:.2f} ms;"
          f" thread CPU time median {cmed:.2f} ms ({1e3 / cmed:.0f} fps on one core)")


if __name__ == "__main__":
    main()
