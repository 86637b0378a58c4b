"""Table of tests/peers/run_benchmarks.sh's rounds (ours and the peers' figures of each round).

Usage: summarize_benchmarks.py BIG_DIR ROUNDS
"""

import json
import os
import re
import sys

FIG = re.compile(
    r"(stream-replay|stream-loan-decode|stream-loan|count\+decode|decode|count) "
    r"(\d+(?:\.\d+)?) Mev/s"
)
NAMES = [
    ("decode", "decode, whole file into one buffer"),
    ("count+decode", "count + decode, whole file"),
    ("count", "count alone, whole file"),
    ("stream-replay", "streaming, replay groups (`decode_to_vec`)"),
    ("stream-loan", "streaming, loan chunks, count + decode"),
    ("stream-loan-decode", "streaming, loan chunks, decode alone"),
]


def ours_evt(text):
    """{(kernel, figure): Mev/s} from evt_speed's output."""
    out = {}
    for line in text.splitlines():
        line = line.strip()
        # evt_speed prefixes each line with the level it ran at (PANOPTES_SIMD and below).
        kernel = "AVX-512"
        for prefix, name in (("avx512 ", "AVX-512"), ("avx2 ", "AVX2"), ("neon ", "NEON"),
                             ("scalar ", "scalar")):
            if line.startswith(prefix):
                kernel, line = name, line[len(prefix):]
                break
        for key, value in FIG.findall(line):
            out[(kernel, key)] = float(value)
    return out


def main():
    big, rounds = sys.argv[1], int(sys.argv[2])
    rows = {}
    info = None
    for r in range(1, rounds + 1):
        d = f"{big}/results/round{r}"
        evt = ours_evt(open(f"{d}/ours_evt3.txt").read())
        aedat = float(re.search(r"(\d+(?:\.\d+)?) Mev/s", open(f"{d}/ours_aedat4.txt").read()).group(1))
        peers = {}
        for line in open(f"{d}/peers.jsonl"):
            j = json.loads(line)
            if "peer" in j:
                peers[j["peer"]] = j
        fe, dv, fa = peers["faery-evt3"], peers["dv-processing-aedat4"], peers["faery-aedat4"]
        info = (fe["events"], dv["events"])
        for kernel in ("AVX-512", "AVX2", "NEON", "scalar"):
            for key, what in NAMES:
                if (kernel, key) in evt:
                    rows.setdefault((f"EVT 3.0 {what}, {kernel}", "faery 0.7.1"), []).append(
                        (evt[(kernel, key)], fe["mev_s"]))
        rows.setdefault(("AEDAT4 read (one thread)", "dv-processing 2.0.4"), []).append((aedat, dv["mev_s"]))
        rows.setdefault(("AEDAT4 read (one thread)", "faery 0.7.1 (reference)"), []).append((aedat, fa["mev_s"]))
    size = lambda p: f"{os.path.getsize(p) / 1e6:.1f} MB"
    print()
    print(f"files: big.raw {size(big + '/big.raw')}, {info[0]} events; "
          f"big.aedat4 {size(big + '/big.aedat4')}, {info[1]} events")
    print()
    print("| measurement | peer | ours (Mev/s), rounds | peer (Mev/s), rounds | ours / peer, rounds |")
    print("|---|---|---|---|---|")
    for (what, peer), vals in rows.items():
        ours = ", ".join(f"{o:.0f}" for o, _ in vals)
        theirs = ", ".join(f"{p:.1f}" for _, p in vals)
        ratio = ", ".join(f"{o / p:.2f}" for o, p in vals)
        print(f"| {what} | {peer} | {ours} | {theirs} | {ratio} |")


if __name__ == "__main__":
    main()
