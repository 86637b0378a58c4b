#!/usr/bin/env bash
# Event file decoding against peers (BENCHMARKS.md, "Event file decoding against peers").
#
#   tests/peers/run_benchmarks.sh
#
# Builds the panoptes-codec examples in release, writes big.raw (EVT 3.0) and big.aedat4 of at
# least 20 M events with our own writers (example make_big: moving_edges.npy repeated), then
# measures, each pinned to CPU 0:
#   ours:  examples evt_speed (EVT 3.0 decode: whole file into one buffer, and streaming in
#          packet-sized chunks into a reused buffer) and aedat_speed (AEDAT4 read), file in memory;
#   peers: tests/peers/bench_peers.py: faery 0.7.1 (EVT 3.0) and dv-processing 2.0.4 (AEDAT4),
#          reading the file from the page cache;
# and prints a table. Environment: PANOPTES_PEERS_PYTHON (default target/peers-venv/bin/python,
# as made by .ci/run), BIG_DIR (default target/peers-bench), MIN_EVENTS (default 20000000),
# PANOPTES_FIXTURES, CARGO_TARGET_DIR.
set -euo pipefail
cd "$(dirname "$0")/../.."
export PANOPTES_FIXTURES="${PANOPTES_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
PY="${PANOPTES_PEERS_PYTHON:-target/peers-venv/bin/python}"
BIG_DIR="${BIG_DIR:-target/peers-bench}"
MIN_EVENTS="${MIN_EVENTS:-20000000}"
TARGET="${CARGO_TARGET_DIR:-target}"
PIN=()
if command -v taskset >/dev/null 2>&1; then PIN=(taskset -c 0); fi

cargo build --release -p panoptes-codec --example make_big --example evt_speed --example aedat_speed
EX="$TARGET/release/examples"
mkdir -p "$BIG_DIR"
"$EX/make_big" "$BIG_DIR" "$MIN_EVENTS"

OUT="$BIG_DIR/results"
mkdir -p "$OUT"
"${PIN[@]}" "$EX/evt_speed" "$BIG_DIR/big.raw" | tee "$OUT/ours_evt3.txt"
"${PIN[@]}" "$EX/aedat_speed" "$BIG_DIR/big.aedat4" | tee "$OUT/ours_aedat4.txt"
"${PIN[@]}" "$PY" tests/peers/bench_peers.py "$BIG_DIR/big.raw" "$BIG_DIR/big.aedat4" \
    | tee "$OUT/peers.jsonl"

"$PY" - "$OUT" "$BIG_DIR" <<'EOF'
import json, os, re, sys
out, big = sys.argv[1], sys.argv[2]
evt = open(f"{out}/ours_evt3.txt").read()
aed = open(f"{out}/ours_aedat4.txt").read()
fig = lambda key: float(re.search(key + r" (\d+(?:\.\d+)?) Mev/s", evt).group(1))
decode, both = fig(", decode"), fig("count\\+decode")
replay, loan, loan_dec = fig("stream-replay"), fig("stream-loan"), fig("stream-loan-decode")
ours_aedat = float(re.search(r"(\d+(?:\.\d+)?) Mev/s", aed).group(1))
peers = {}
for line in open(f"{out}/peers.jsonl"):
    d = json.loads(line)
    if "peer" in d:
        peers[d["peer"]] = d
fe, dv, fa = peers["faery-evt3"], peers["dv-processing-aedat4"], peers["faery-aedat4"]
size = lambda p: f"{os.path.getsize(p) / 1e6:.0f} MB"
print()
print(f"files: {big}/big.raw {size(big + '/big.raw')}, {fe['events']} events; "
      f"{big}/big.aedat4 {size(big + '/big.aedat4')}, {dv['events']} events")
print()
print("| file | ours (Mev/s) | peer | peer (Mev/s) | ours / peer | goal |")
print("|---|---|---|---|---|---|")
print(f"| EVT 3.0 decode | {decode:.0f} | faery 0.7.1 | {fe['mev_s']:.1f} | {decode / fe['mev_s']:.1f} | >= 6 |")
print(f"| EVT 3.0 count + decode | {both:.0f} | faery 0.7.1 | {fe['mev_s']:.1f} | {both / fe['mev_s']:.1f} | (>= 6) |")
print(f"| EVT 3.0 streaming, replay groups | {replay:.0f} | faery 0.7.1 | {fe['mev_s']:.1f} | {replay / fe['mev_s']:.1f} | (>= 6) |")
print(f"| EVT 3.0 streaming, loan chunks, count + decode | {loan:.0f} | faery 0.7.1 | {fe['mev_s']:.1f} | {loan / fe['mev_s']:.1f} | (>= 6) |")
print(f"| EVT 3.0 streaming, loan chunks, decode | {loan_dec:.0f} | faery 0.7.1 | {fe['mev_s']:.1f} | {loan_dec / fe['mev_s']:.1f} | >= 6 |")
print(f"| AEDAT4 read | {ours_aedat:.1f} | dv-processing 2.0.4 | {dv['mev_s']:.1f} | {ours_aedat / dv['mev_s']:.2f} | >= 2.5 |")
print(f"| AEDAT4 read | {ours_aedat:.1f} | faery 0.7.1 (reference) | {fa['mev_s']:.1f} | {ours_aedat / fa['mev_s']:.2f} | - |")
EOF
