#!/usr/bin/env python3
"""panoptes-remap against cv2.remap on the same maps, in the same run.

Usage: bench_remap.py [--dir DIR] [--runs N] [--no-ours]

Unless --no-ours, first runs our example (release build; honours CARGO_TARGET_DIR)
    cargo run --release -p panoptes-remap --example remap_speed -- --runs N --dump DIR
which prints our figures and dumps, per case, the float map (map_<case>.npy, float32 (H, W, 2),
NaN where nothing maps), the source (src_<case>.npy) and our output (out_<case>.npy). Then, with
cv2.setNumThreads(1), for each case:
  - cv2.convertMaps(..., CV_16SC2) and cv2.remap(INTER_LINEAR, BORDER_CONSTANT), best of N;
  - cv2.remap with the float32 maps, best of N;
  - for the NV12 case: cv2.cvtColor(COLOR_YUV2RGB_NV12) then cv2.remap (CV_16SC2), 1 and 2 threads;
  - max |output - exact bilinear (float64)| over 200k random inside pixels, for cv2 and for ours
    (packed cases), and max |ours - cv2|;
  - for the seam case (the dual-fisheye stitch): cvtColor(NV12 -> RGB), cv2.remap of each lens's
    map (CV_16SC2), cv2.blendLinear with the feathering weights (no gains), 1 and 2 threads.
Prints one line per measurement and a summary with the ratios.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time

import cv2
import numpy as np

OW, OH = 3840, 1920


def best_ms(fn, runs: int) -> float:
    fn()
    best = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        best = min(best, (time.perf_counter() - t) * 1e3)
    return best


def exact_bilinear(img: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    x = np.clip(mx.astype(np.float64), 0, w - 1)
    y = np.clip(my.astype(np.float64), 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    f = img.astype(np.float64)
    top = f[y0, x0] * (1 - fx) + f[y0, x0 + 1] * fx
    bot = f[y0 + 1, x0] * (1 - fx) + f[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bot * fy


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="target/remap-bench")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--no-ours", action="store_true")
    args = ap.parse_args()
    ours: dict[str, tuple[float, float]] = {}
    if not args.no_ours:
        cmd = ["cargo", "run", "--quiet", "--release", "-p", "panoptes-remap", "--example",
               "remap_speed", "--", "--runs", str(args.runs), "--dump", args.dir]
        res = subprocess.run(cmd, check=True, capture_output=True, text=True)
        sys.stdout.write(res.stdout)
        for line in res.stdout.splitlines():
            m = re.match(r"(\S+)\s.*1 thread\s+([\d.]+) ms.*2 threads\s+([\d.]+) ms", line)
            if m:
                ours[m.group(1)] = (float(m.group(2)), float(m.group(3)))
    print(f"cv2 {cv2.__version__}, numpy {np.__version__}, best of {args.runs}")
    rng = np.random.default_rng(1)
    summary = []
    for case in ["fisheye-rgb", "rotate-rgb", "dual-nv12"]:
        mpath = os.path.join(args.dir, f"map_{case}.npy")
        if not os.path.exists(mpath):
            print(f"{case}: {mpath} missing, skipped")
            continue
        fmap = np.load(mpath)
        src = np.load(os.path.join(args.dir, f"src_{case}.npy"))
        out_ours = np.load(os.path.join(args.dir, f"out_{case}.npy"))
        mx = np.nan_to_num(fmap[..., 0], nan=-1e4)
        my = np.nan_to_num(fmap[..., 1], nan=-1e4)
        m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        cv2.setNumThreads(1)
        if case == "dual-nv12":
            rgb = cv2.cvtColor(src, cv2.COLOR_YUV2RGB_NV12)
            ms_cvt = best_ms(lambda: cv2.cvtColor(src, cv2.COLOR_YUV2RGB_NV12), args.runs)

            def pipeline():
                cv2.remap(cv2.cvtColor(src, cv2.COLOR_YUV2RGB_NV12), m1, m2, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)

            ms1 = best_ms(pipeline, args.runs)
            cv2.setNumThreads(2)
            ms2 = best_ms(pipeline, args.runs)
            cv2.setNumThreads(1)
            ms_remap = best_ms(lambda: cv2.remap(rgb, m1, m2, cv2.INTER_LINEAR,
                                                 borderMode=cv2.BORDER_CONSTANT), args.runs)
            print(f"{case:12} cv2 cvtColor NV12->RGB + remap CV_16SC2: 1 thread {ms1:7.2f} ms | "
                  f"2 threads {ms2:7.2f} ms ({1e3 / ms2:.1f} fps) | cvtColor alone {ms_cvt:.2f} ms, "
                  f"remap alone {ms_remap:.2f} ms")
            if case in ours:
                o1, o2 = ours[case]
                summary.append(f"{case}: ours 1 thread {o1:.2f} ms vs cv2 {ms1:.2f} ms "
                               f"({ms1 / o1:.2f}x); ours 2 threads {o2:.2f} ms ({1e3 / o2:.1f} fps) "
                               f"vs cv2 {ms2:.2f} ms ({ms2 / o2:.2f}x)")
            continue
        out = np.empty((OH, OW, 3), np.uint8)
        ms16 = best_ms(lambda: cv2.remap(src, m1, m2, cv2.INTER_LINEAR, dst=out,
                                         borderMode=cv2.BORDER_CONSTANT), args.runs)
        msf = best_ms(lambda: cv2.remap(src, mx, my, cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_CONSTANT), args.runs)
        cv2.setNumThreads(2)
        ms16_2 = best_ms(lambda: cv2.remap(src, m1, m2, cv2.INTER_LINEAR, dst=out,
                                           borderMode=cv2.BORDER_CONSTANT), args.runs)
        cv2.setNumThreads(1)
        out_cv = cv2.remap(src, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        h, w = src.shape[:2]
        fx, fy = fmap[..., 0].ravel(), fmap[..., 1].ravel()
        # Pixels whose whole 2x2 neighbourhood is inside (no border convention differences).
        inside = np.flatnonzero((fx >= 0) & (fx <= w - 1) & (fy >= 0) & (fy <= h - 1))
        pick = rng.choice(inside, size=min(200_000, inside.size), replace=False)
        exact = exact_bilinear(src, fx[pick], fy[pick])
        err_cv = np.abs(out_cv.reshape(-1, 3)[pick] - exact).max()
        err_ours = np.abs(out_ours.reshape(-1, 3)[pick] - exact).max()
        diff = np.abs(out_cv.reshape(-1, 3)[inside].astype(np.int16)
                      - out_ours.reshape(-1, 3)[inside].astype(np.int16)).max()
        print(f"{case:12} cv2.remap RGB8 CV_16SC2: 1 thread {ms16:7.2f} ms "
              f"({OW * OH / ms16 / 1e3:6.1f} Mpx/s) | 2 threads {ms16_2:7.2f} ms | float maps "
              f"{msf:7.2f} ms | max err vs exact: cv2 {err_cv:.3f} LSB, ours {err_ours:.3f} LSB | "
              f"max |ours - cv2| {diff}")
        if case in ours:
            o1, o2 = ours[case]
            summary.append(f"{case}: ours 1 thread {o1:.2f} ms vs cv2 CV_16SC2 {ms16:.2f} ms "
                           f"({ms16 / o1:.2f}x); 2 threads ours {o2:.2f} ms vs cv2 {ms16_2:.2f} ms "
                           f"({ms16_2 / o2:.2f}x)")
    p0 = os.path.join(args.dir, "map_seam0.npy")
    if os.path.exists(p0):
        src = np.load(os.path.join(args.dir, "src_dual-nv12.npy"))
        w0 = np.load(os.path.join(args.dir, "w0_seam.npy"))
        w1 = (1.0 - w0).astype(np.float32)
        maps = []
        for name in ["seam0", "seam1"]:
            f = np.load(os.path.join(args.dir, f"map_{name}.npy"))
            maps.append(cv2.convertMaps(np.nan_to_num(f[..., 0], nan=-1e4),
                                        np.nan_to_num(f[..., 1], nan=-1e4), cv2.CV_16SC2))

        def stitch():
            rgb = cv2.cvtColor(src, cv2.COLOR_YUV2RGB_NV12)
            a = cv2.remap(rgb, maps[0][0], maps[0][1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)
            b = cv2.remap(rgb, maps[1][0], maps[1][1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT)
            return cv2.blendLinear(a, b, w0, w1)

        cv2.setNumThreads(1)
        ms1 = best_ms(stitch, args.runs)
        cv2.setNumThreads(2)
        ms2 = best_ms(stitch, args.runs)
        cv2.setNumThreads(1)
        print(f"{'seam-nv12':12} cv2 cvtColor + 2 x remap CV_16SC2 + blendLinear: 1 thread "
              f"{ms1:7.2f} ms | 2 threads {ms2:7.2f} ms ({1e3 / ms2:.1f} fps)")
        if "seam-nv12" in ours:
            o1, o2 = ours["seam-nv12"]
            summary.append(f"seam-nv12: ours 1 thread {o1:.2f} ms vs cv2 {ms1:.2f} ms "
                           f"({ms1 / o1:.2f}x); ours 2 threads {o2:.2f} ms ({1e3 / o2:.1f} fps) "
                           f"vs cv2 {ms2:.2f} ms ({ms2 / o2:.2f}x)")
    for s in summary:
        print("summary:", s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
