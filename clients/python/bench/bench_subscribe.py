#!/usr/bin/env python3
"""Frames per second and latency a Python subscriber achieves for 3840x1920 frames and 1 ms
event packets.

Starts ``$PANOPTES_DAEMON`` (or ``--daemon``) in a domain of its own with a ``test-frames``
source of 3840x1920 RGB8 (22.1 MiB frames) and a ``sim-events`` source cutting 1 ms packets,
subscribes from Python, and measures per sample:

* latency: ``time.clock_gettime_ns(CLOCK_MONOTONIC)`` right after ``receive()`` returned,
  minus the header's ``host_ns`` (stamped by the daemon just before ``send``);
* the rate received, the rate published (from the sequence numbers) and samples lost;
* this process's CPU time per sample (its own ceiling in samples per second).

Modes per stream: ``view`` (receive, build the numpy view, read one element), ``touch``
(also reduce the whole payload with numpy: a full pass over 22 MiB, or over every event's
timestamp).

    PANOPTES_DAEMON=target/release/panoptesd python clients/python/bench/bench_subscribe.py
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

import panoptes
from panoptes.testing import Daemon, unique_domain

CONFIG = """
[daemon]
status_interval_ms = 1000
stats_log_interval_s = 0
log = "warn"

[[source]]
name = "frames4k"
kind = "test-frames"
width = 3840
height = 1920
fps = {fps}
format = "rgb8"

[[source]]
name = "dvs"
kind = "sim-events"
width = 346
height = 260
rate_mev_s = {rate}
packet_us = 1000
pattern = "{pattern}"
"""


def percentile(values, q):
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) if values else float("nan")


def run(sub, duration, mode, kind):
    lat_us = []
    seqs = []
    elements = 0
    # Start from a drained queue so that latencies are of live samples.
    while (s := sub.try_receive()) is not None:
        s.release()
    lost0 = sub.stats.lost
    cpu0 = time.process_time()
    t0 = time.monotonic()
    while time.monotonic() - t0 < duration:
        sample = sub.receive(timeout=1.0)
        if sample is None:
            continue
        now = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        with sample:
            lat_us.append((now - sample.host_ns) / 1000.0)
            seqs.append(sample.seq)
            if kind == "frames":
                a = sample.array
                if mode == "touch":
                    elements += int(a.sum(dtype=np.uint64) > 0)
                else:
                    elements += int(a[0, 0, 0] >= 0)
                del a
            else:
                ev = sample.events
                if mode == "touch":
                    elements += int(ev["t"].max() >= 0) if len(ev) else 0
                elements += len(ev)
                del ev
    elapsed = time.monotonic() - t0
    cpu = time.process_time() - cpu0
    n = len(seqs)
    published = (seqs[-1] - seqs[0] + 1) if n else 0
    return {
        "stream": kind,
        "mode": mode,
        "received": n,
        "rate_hz": n / elapsed,
        "published_hz": published / elapsed,
        "lost": sub.stats.lost - lost0,
        "elements_per_s": elements / elapsed if kind == "events" else None,
        "p50_us": percentile(lat_us, 50),
        "p99_us": percentile(lat_us, 99),
        "max_us": max(lat_us) if lat_us else float("nan"),
        # This process's CPU time per sample (receive, wait, view, touch): the subscriber's
        # own ceiling is about 1e6 / cpu_us_per_sample samples per second.
        "cpu_us_per_sample": cpu / n * 1e6 if n else float("nan"),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--daemon", default=os.environ.get("PANOPTES_DAEMON"))
    ap.add_argument("--domain", help="use a running daemon in this domain instead")
    ap.add_argument("--fps", type=float, default=60.0, help="test-frames rate")
    ap.add_argument("--rate-mev-s", type=float, default=1.0, help="events per packet: x1000")
    ap.add_argument("--pattern", default="test", choices=["test", "scene"])
    ap.add_argument("--duration-s", type=float, default=10.0, help="per measurement")
    ap.add_argument("--modes", default="view,touch")
    ap.add_argument("--json", action="store_true", help="one JSON object per line")
    ap.add_argument("--rust-cli", help="also run `panoptes latency` (Rust client) on the same "
                    "services, right after the Python measurements, for comparison")
    args = ap.parse_args()

    daemon = None
    domain = args.domain
    if domain is None:
        if not args.daemon:
            sys.exit("set PANOPTES_DAEMON (or --daemon / --domain)")
        domain = unique_domain("bench")
        config = CONFIG.format(fps=args.fps, rate=args.rate_mev_s, pattern=args.pattern)
        daemon = Daemon(config, domain, args.daemon).start()
        daemon.wait_for_services(["panoptes/frames4k/frames", "panoptes/dvs/events"])
        time.sleep(1.0)
    results = []
    try:
        with panoptes.Client(domain) as client:
            for service, kind in (("frames4k/frames", "frames"), ("dvs/events", "events")):
                with client.subscribe(service) as sub:
                    for mode in args.modes.split(","):
                        r = run(sub, args.duration_s, mode, kind)
                        r["service"] = service
                        results.append(r)
                        if args.json:
                            print(json.dumps(r), flush=True)
                        else:
                            extra = (f", {r['elements_per_s'] / 1e6:.2f} Mev/s"
                                     if r["elements_per_s"] is not None else "")
                            print(f"{service:18} {mode:5}: {r['rate_hz']:8.1f}/s received "
                                  f"(published {r['published_hz']:.1f}/s, lost {r['lost']})"
                                  f"{extra}; latency p50 {r['p50_us']:.0f} us, "
                                  f"p99 {r['p99_us']:.0f} us, max {r['max_us']:.0f} us; "
                                  f"CPU {r['cpu_us_per_sample']:.0f} us/sample",
                                  flush=True)
        if args.rust_cli:
            env = dict(os.environ, PANOPTES_DOMAIN=domain)
            for service, count in (("panoptes/frames4k/frames", int(args.fps * args.duration_s)),
                                   ("panoptes/dvs/events", int(1000 * args.duration_s))):
                out = subprocess.run(
                    [args.rust_cli, "latency", service, "--count", str(count), "--json",
                     "--timeout-s", "30"],
                    env=env, capture_output=True, text=True, check=True).stdout
                r = json.loads(out.strip().splitlines()[-1])
                r["service"] = service
                r["client"] = "rust (panoptes latency)"
                results.append(r)
                if args.json:
                    print(json.dumps(r), flush=True)
                else:
                    print(f"{service[9:]:18} rust : n {r['n']}; latency p50 {r['p50_us']:.0f} us, "
                          f"p99 {r['p99_us']:.0f} us, max {r['max_us']:.0f} us", flush=True)
    finally:
        if daemon is not None:
            daemon.stop()
    return results


if __name__ == "__main__":
    main()
