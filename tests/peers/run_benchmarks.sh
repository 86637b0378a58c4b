#!/usr/bin/env bash
# Event file decoding against peers (BENCHMARKS.md, "Event file decoding against peers").
#
#   tests/peers/run_benchmarks.sh
#
# Builds the panoptes-codec examples in release, writes big.raw (EVT 3.0) and big.aedat4 of at
# least 20 M events with our own writers (example make_big: moving_edges.npy repeated; kept
# between runs unless REMAKE is set), then measures ROUNDS times (default 3), each side pinned
# to the same CPU (PIN_CPU, default 1), ours and the peers in the same round:
#   ours:  examples evt_speed (EVT 3.0 decode: whole file into one buffer, and streaming in
#          packet-sized chunks into a reused buffer; with the run-time-selected AVX-512 kernels
#          and again with the scalar code) and aedat_speed (AEDAT4 read), file in memory;
#   peers: tests/peers/bench_peers.py: faery 0.7.1 (EVT 3.0) and dv-processing 2.0.4 (AEDAT4),
#          reading the file from the page cache;
# and prints a table of every round (tests/peers/summarize_benchmarks.py). Environment:
# PANOPTES_PEERS_PYTHON (default target/peers-venv/bin/python, as made by .ci/run), BIG_DIR
# (default target/peers-bench), MIN_EVENTS (default 20000000), ROUNDS, PIN_CPU,
# PANOPTES_FIXTURES, CARGO_TARGET_DIR.
set -euo pipefail
cd "$(dirname "$0")/../.."
export PANOPTES_FIXTURES="${PANOPTES_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
PY="${PANOPTES_PEERS_PYTHON:-target/peers-venv/bin/python}"
BIG_DIR="${BIG_DIR:-target/peers-bench}"
MIN_EVENTS="${MIN_EVENTS:-20000000}"
ROUNDS="${ROUNDS:-3}"
TARGET="${CARGO_TARGET_DIR:-target}"
PIN=()
if command -v taskset >/dev/null 2>&1; then PIN=(taskset -c "${PIN_CPU:-1}"); fi

cargo build --release -p panoptes-codec --example make_big --example evt_speed --example aedat_speed
EX="$TARGET/release/examples"
mkdir -p "$BIG_DIR"
if [ ! -s "$BIG_DIR/big.raw" ] || [ ! -s "$BIG_DIR/big.aedat4" ] || [ -n "${REMAKE:-}" ]; then
    "$EX/make_big" "$BIG_DIR" "$MIN_EVENTS"
fi

for round in $(seq 1 "$ROUNDS"); do
    OUT="$BIG_DIR/results/round$round"
    mkdir -p "$OUT"
    echo "# round $round: $(uptime)" >&2
    "${PIN[@]}" "$EX/evt_speed" "$BIG_DIR/big.raw" | tee "$OUT/ours_evt3.txt"
    "${PIN[@]}" "$EX/aedat_speed" "$BIG_DIR/big.aedat4" | tee "$OUT/ours_aedat4.txt"
    "${PIN[@]}" "$PY" tests/peers/bench_peers.py "$BIG_DIR/big.raw" "$BIG_DIR/big.aedat4" \
        | tee "$OUT/peers.jsonl"
done
"$PY" tests/peers/summarize_benchmarks.py "$BIG_DIR" "$ROUNDS"
