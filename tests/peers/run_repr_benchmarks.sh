#!/usr/bin/env bash
# Representation and filter speed, ours and the peers', in the same run, pinned to one CPU
# (PIN_CPU, default 1), ROUNDS rounds (default 3).
# Both sides are measured the same way (repr_speed for ours, bench_repr.py for the peers):
# round-robin over the measurements of one process, BURSTS bursts (default 20) of BURST passes
# in a row (default 3) per measurement, the best pass counts; a pass is 0.5-40 ms, so a stretch
# of interference from the rest of the machine spoils a few bursts, not a whole measurement
# (tonic, tens of ms to seconds per pass: best of 5).
# Needs the peers' virtualenv (.ci/run makes it in target/peers-venv) or PANOPTES_PEERS_PYTHON.
# Output: one JSON line per measurement (see BENCHMARKS.md, "Event representations"). Ours
# start with a `{"simd": ...}` line (the level and every kernel's), run at the PANOPTES_SIMD
# level, and add `*_avx2` / `*_scalar` lines for each lower level the CPU has, where a kernel
# has SIMD paths (panoptes_simd::set_cap; every level gives the same bytes).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY="${PANOPTES_PEERS_PYTHON:-target/peers-venv/bin/python}"
FIX="${PANOPTES_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
TARGET="${CARGO_TARGET_DIR:-target}"
ROUNDS="${ROUNDS:-3}"
BURSTS="${BURSTS:-20}"
BURST="${BURST:-3}"
export REPR_SPEED_RUNS="$BURSTS" REPR_SPEED_BURST="$BURST"
PIN=(taskset -c "${PIN_CPU:-1}")
cargo build --release -q -p panoptes-repr --example repr_speed
for round in $(seq 1 "$ROUNDS"); do
    echo "# round $round: $(uptime)" >&2
    # A DAVIS-class sensor (320x240, 473 k events) and a 1280x720 one (2.34 M events).
    "${PIN[@]}" "$TARGET/release/examples/repr_speed" "$FIX/events/dvs.csv"
    "${PIN[@]}" "$PY" tests/peers/bench_repr.py "$FIX/events/dvs.csv" 320 240 "$BURSTS" "$BURST"
    "${PIN[@]}" "$TARGET/release/examples/repr_speed" "$FIX/events/moving_edges.npy"
    "${PIN[@]}" "$PY" tests/peers/bench_repr.py "$FIX/events/moving_edges.npy" 1280 720 \
        "$FIX/events/moving_edges_dv.aedat4" "$BURSTS" "$BURST"
done
