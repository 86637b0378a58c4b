#!/usr/bin/env python3
"""Print the event rate of one or more events services, once per second: events per second,
the ON fraction, packets, and samples lost, reading each packet's events in place.

    python event_rates.py dvs/events dvs-clean/events --duration-s 10
"""

import argparse
import time

import panoptes


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("services", nargs="*", default=["dvs/events"])
    ap.add_argument("--duration-s", type=float, default=0.0, help="0 = until Ctrl-C")
    args = ap.parse_args()

    client = panoptes.Client()
    subs = [client.subscribe(s) for s in args.services]
    counts = {s.service: [0, 0, 0] for s in subs}  # events, on events, packets
    start = last = time.monotonic()
    try:
        while not args.duration_s or time.monotonic() - start < args.duration_s:
            for sub in panoptes.wait(subs, timeout=0.5):  # one WaitSet for all of them
                while (packet := sub.try_receive()) is not None:
                    with packet:
                        c = counts[sub.service]
                        c[0] += packet.count
                        c[1] += int(packet.events["p"].sum())
                        c[2] += 1
            now = time.monotonic()
            if now - last >= 1.0:
                for sub in subs:
                    ev, on, packets = counts[sub.service]
                    rate = ev / (now - last)
                    print(f"{sub.service}: {rate / 1e6:8.3f} Mev/s  ON {on / max(ev, 1):5.1%}  "
                          f"{packets / (now - last):7.1f} packets/s  lost {sub.stats.lost}",
                          flush=True)
                    counts[sub.service] = [0, 0, 0]
                last = now
    except KeyboardInterrupt:
        pass
    finally:
        client.close()


if __name__ == "__main__":
    main()
