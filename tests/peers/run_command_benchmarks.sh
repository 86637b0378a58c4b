#!/usr/bin/env bash
# Whole-command speed of `panoptes events ...` against their kernels and the peers
# (BENCHMARKS.md, "Whole commands").
#
#   tests/peers/run_command_benchmarks.sh
#
# Builds the CLI and the codec examples in release, writes big.raw (EVT 3.0) and big.aedat4 of
# at least 20 M events (example make_big, kept between runs unless REMAKE is set), then, ROUNDS
# times (default 3), for each PANOPTES_SIMD level of LEVELS (default "avx2 scalar avx512"),
# everything pinned to the same CPU (PIN_CPU, default 1) and in the same round:
#   - the whole process `panoptes events info` on both files, and `events convert` (to EVT 3.0
#     and to AEDAT4), `events render` (histogram, voxel, time surface, accumulator) and
#     `events filter` on big.raw: best and median wall time of RUNS runs (default 5) after
#     one warm-up run, the files in the page cache;
#   - the kernels under `events info` with the file in memory (example info_kernels);
# and once per round the peers, tests/peers/bench_peers.py (faery 0.7.1 reading the EVT 3.0
# file, dv-processing 2.0.4 reading the AEDAT4 file: the read loop alone, objects made and
# modules imported outside the timed region).
#
# Prints one JSON line per measurement on stdout:
#   {"what":"command","cmd":"events info","file":...,"simd":...,"events":...,"runs":...,
#    "seconds":best wall,"median":...,"mev_s":events/best,"cpu_seconds":best user+sys,
#    "cpu_mev_s":events/cpu_seconds}   (the CPU time: what the run costs on a loaded machine)
#   {"kernel":...,"simd":...,"mev_s":...}      (info_kernels)
#   {"peer":...,"seconds":...,"mev_s":...}     (bench_peers.py)
# Environment: PANOPTES_PEERS_PYTHON (default target/peers-venv/bin/python), BIG_DIR (default
# target/peers-bench), MIN_EVENTS (default 20000000), ROUNDS, RUNS, LEVELS, PIN_CPU, PEERS (0:
# skip the peers), CARGO_TARGET_DIR, PANOPTES_FIXTURES.
set -euo pipefail
cd "$(dirname "$0")/../.."
export PANOPTES_FIXTURES="${PANOPTES_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
PY="${PANOPTES_PEERS_PYTHON:-target/peers-venv/bin/python}"
BIG_DIR="${BIG_DIR:-target/peers-bench}"
MIN_EVENTS="${MIN_EVENTS:-20000000}"
ROUNDS="${ROUNDS:-3}"
RUNS="${RUNS:-5}"
LEVELS="${LEVELS:-avx2 scalar avx512}"
TARGET="${CARGO_TARGET_DIR:-target}"
PIN=()
if command -v taskset >/dev/null 2>&1; then PIN=(taskset -c "${PIN_CPU:-1}"); fi

cargo build --release -p panoptes-cli >&2
cargo build --release -p panoptes-codec --example make_big --example info_kernels >&2
BIN="$TARGET/release/panoptes"
EX="$TARGET/release/examples"
echo "# $BIN: $(stat -c '%y' "$BIN")" >&2
mkdir -p "$BIG_DIR"
if [ ! -s "$BIG_DIR/big.raw" ] || [ ! -s "$BIG_DIR/big.aedat4" ] || [ -n "${REMAKE:-}" ]; then
    "$EX/make_big" "$BIG_DIR" "$MIN_EVENTS" >&2
fi
RAW="$BIG_DIR/big.raw"
AEDAT="$BIG_DIR/big.aedat4"
OUT="$BIG_DIR/command-out"
mkdir -p "$OUT"

# time_cmd NAME FILE LEVEL EVENTS -- COMMAND...: one warm-up run, then RUNS timed runs.
time_cmd() {
    local name=$1 file=$2 level=$3 events=$4
    shift 5
    python3 - "$name" "$file" "$level" "$events" "$RUNS" "$@" <<'EOF'
import json, os, resource, statistics, subprocess, sys, time
name, file, level, events, runs = sys.argv[1:6]
cmd = sys.argv[6:]
env = dict(os.environ, PANOPTES_SIMD=level)
subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
walls, cpus = [], []
for _ in range(int(runs)):
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    walls.append(time.perf_counter() - t)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpus.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
best, cpu = min(walls), min(cpus)
n = int(events)
print(json.dumps({"what": "command", "cmd": name, "file": file, "simd": level, "events": n,
                  "runs": len(walls), "seconds": round(best, 4),
                  "median": round(statistics.median(walls), 4), "mev_s": round(n / best / 1e6, 1),
                  "cpu_seconds": round(cpu, 4),
                  "cpu_mev_s": round(n / cpu / 1e6, 1) if cpu > 0 else None}), flush=True)
EOF
}

count_of() {
    "$BIN" events info --json "$1" | python3 -c 'import json,sys; print(json.load(sys.stdin)["count"])'
}
N_RAW=$(count_of "$RAW")
N_AEDAT=$(count_of "$AEDAT")

for round in $(seq 1 "$ROUNDS"); do
    echo "# round $round: $(uptime)" >&2
    for level in $LEVELS; do
        time_cmd "events info" "$RAW" "$level" "$N_RAW" -- "${PIN[@]}" "$BIN" events info --json "$RAW"
        time_cmd "events info" "$AEDAT" "$level" "$N_AEDAT" -- "${PIN[@]}" "$BIN" events info --json "$AEDAT"
        time_cmd "events convert (evt3)" "$RAW" "$level" "$N_RAW" -- "${PIN[@]}" "$BIN" events convert "$RAW" "$OUT/c.raw"
        time_cmd "events convert (aedat4)" "$RAW" "$level" "$N_RAW" -- "${PIN[@]}" "$BIN" events convert "$RAW" "$OUT/c.aedat4"
        for repr in histogram voxel timesurface accumulator; do
            time_cmd "events render $repr" "$RAW" "$level" "$N_RAW" -- "${PIN[@]}" "$BIN" events render "$RAW" --repr "$repr" --out "$OUT/r.npy"
        done
        time_cmd "events filter" "$RAW" "$level" "$N_RAW" -- "${PIN[@]}" "$BIN" events filter "$RAW" "$OUT/f.raw" --baf-us 2000
        PANOPTES_SIMD="$level" "${PIN[@]}" "$EX/info_kernels" "$RAW" "$AEDAT" 5
    done
    if [ "${PEERS:-1}" != 0 ]; then
        "${PIN[@]}" "$PY" tests/peers/bench_peers.py "$RAW" "$AEDAT"
    fi
done
