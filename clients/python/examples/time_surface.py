#!/usr/bin/env python3
"""Compute a time surface in numpy from a live event stream.

For every pixel and polarity the surface is exp(-(t_ref - t_last) / tau), 0 where the pixel
never fired: the same definition as the daemon's `timesurface` plugin (2, H, W) float32
[OFF, ON]. Each packet is folded into the per-pixel last timestamps straight from the
shared-memory view (no copy of the events).

    python time_surface.py dvs/events --tau-us 50000 --duration-s 2 --out surface.npy
"""

import argparse
import time

import numpy as np

import panoptes

NEVER = np.iinfo(np.int64).min


class TimeSurface:
    """Per-pixel, per-polarity last event time, rendered as an exponential decay."""

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self.last_t = np.full((2, height, width), NEVER, dtype=np.int64)

    def add(self, events) -> None:
        """Folds a batch of events (fields t, x, y, p; time-ordered) into the surface."""
        if len(events) == 0:
            return
        idx = (events["p"].astype(np.int64) * self.height + events["y"]) * self.width
        idx += events["x"]
        # The last event of each pixel wins: first occurrences of the reversed batch.
        rev = idx[::-1]
        cells, first = np.unique(rev, return_index=True)
        flat = self.last_t.reshape(-1)
        flat[cells] = np.maximum(flat[cells], events["t"][::-1][first])

    def render(self, t_ref_us: int, tau_us: float) -> np.ndarray:
        """(2, H, W) float32: exp(-(t_ref - t_last) / tau), 0 where a pixel never fired;
        events later than t_ref count as age 0."""
        seen = self.last_t != NEVER
        age = np.where(seen, np.maximum(t_ref_us - self.last_t, 0), 0).astype(np.float64)
        return np.where(seen, np.exp(-age / tau_us), 0.0).astype(np.float32)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("service", nargs="?", default="dvs/events")
    ap.add_argument("--tau-us", type=float, default=50000.0)
    ap.add_argument("--duration-s", type=float, default=2.0)
    ap.add_argument("--out", default="surface.npy")
    args = ap.parse_args()

    client = panoptes.Client()
    surface = None
    t_last = 0
    deadline = time.monotonic() + args.duration_s
    with client.subscribe(args.service) as sub:
        while time.monotonic() < deadline:
            packet = sub.receive(timeout=1.0)
            if packet is None:
                continue
            with packet:
                if surface is None:
                    surface = TimeSurface(packet.width, packet.height)
                surface.add(packet.events)  # reads shared memory in place
                t_last = max(t_last, packet.t_last_us)
    if surface is None:
        raise SystemExit(f"no events from {args.service}")
    image = surface.render(t_last, args.tau_us)
    np.save(args.out, image)
    print(f"{args.out}: {image.shape} float32 at t={t_last} us, "
          f"{int((surface.last_t != NEVER).sum())} pixel-polarities fired")


if __name__ == "__main__":
    main()
