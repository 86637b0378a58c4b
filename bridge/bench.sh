#!/usr/bin/env bash
# The bridge benchmark (BENCHMARKS.md, "Zenoh bridge"): two network namespaces joined by a
# veth pair (addresses only inside them), an iceoryx2 publisher + exporting panoptes-bridge
# in one, an importing panoptes-bridge + subscriber in the other; against a plain zenoh
# publisher/subscriber pair over the same link in the same run. Needs root, iproute2 and
#   cargo build --release -p panoptes-bridge --bin panoptes-bridge --example bridge_bench
# Prints one JSON line per measurement.
set -euo pipefail
cd "$(dirname "$0")/.."
REL="${CARGO_TARGET_DIR:-target}/release"
BRIDGE="$REL/panoptes-bridge"
BENCH="$REL/examples/bridge_bench"
SECONDS_PER_RUN="${SECONDS_PER_RUN:-6}"
A=pnbencha B=pnbenchb AA=10.232.0.1 BA=10.232.0.2
WORK="$(mktemp -d)"
PIDS=()
cleanup() {
    for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    ip netns del "$A" 2>/dev/null || true
    ip netns del "$B" 2>/dev/null || true
    rm -rf "$WORK"
}
trap cleanup EXIT
ip netns add "$A"; ip netns add "$B"
ip link add pnbenchva type veth peer name pnbenchvb
ip link set pnbenchva netns "$A"; ip link set pnbenchvb netns "$B"
ip -n "$A" addr add "$AA/30" dev pnbenchva; ip -n "$B" addr add "$BA/30" dev pnbenchvb
for ns in "$A" "$B"; do ip -n "$ns" link set lo up; done
ip -n "$A" link set pnbenchva up; ip -n "$B" link set pnbenchvb up

DA="bencha$$" DB="benchb$$"
cat > "$WORK/exp.toml" <<T
[zenoh]
listen = []
connect = ["tcp/$BA:7447"]
[[export]]
service = "panoptes/bench/frames"
queue = 4
[[export]]
service = "panoptes/big/frames"
max_hz = 10
downscale = 4
T
cat > "$WORK/imp.toml" <<T
[zenoh]
listen = ["tcp/$BA:7447"]
[[import]]
service = "panoptes/bench/frames"
[[import]]
service = "panoptes/big/frames"
T
cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }
TICK=$(getconf CLK_TCK)

PANOPTES_DOMAIN=$DB ip netns exec "$B" "$BRIDGE" --config "$WORK/imp.toml" 2>"$WORK/imp.log" & IMP=$!; PIDS+=("$IMP")
sleep 1
PANOPTES_DOMAIN=$DA ip netns exec "$A" "$BRIDGE" --config "$WORK/exp.toml" 2>"$WORK/exp.log" & EXP=$!; PIDS+=("$EXP")
sleep 2

# via: bridge | zenoh; size bytes; rate (0 = back to back); count to receive.
run() {
    local via=$1 size=$2 rate=$3 count=$4
    local c0e c0i c1e c1i out
    c0e=$(cpu_ticks "$EXP"); c0i=$(cpu_ticks "$IMP")
    if [ "$via" = bridge ]; then
        PANOPTES_DOMAIN=$DB ip netns exec "$B" "$BENCH" ipc-sub --service panoptes/bench/frames \
            --count "$count" --timeout-s 5 > "$WORK/sub.json" & local sub=$!
        sleep 0.5
        PANOPTES_DOMAIN=$DA ip netns exec "$A" "$BENCH" ipc-pub --service panoptes/bench/frames \
            --size "$size" --rate "$rate" --seconds "$SECONDS_PER_RUN" > "$WORK/pub.json"
    else
        ip netns exec "$B" "$BENCH" zsub --listen "tcp/$BA:7448" --count "$count" --timeout-s 5 \
            > "$WORK/sub.json" & local sub=$!
        sleep 0.5
        ip netns exec "$A" "$BENCH" zpub --connect "tcp/$BA:7448" --size "$size" --rate "$rate" \
            --seconds "$SECONDS_PER_RUN" > "$WORK/pub.json"
    fi
    wait "$sub" || true
    c1e=$(cpu_ticks "$EXP"); c1i=$(cpu_ticks "$IMP")
    out=$(cat "$WORK/sub.json")
    python3 - "$via" "$size" "$rate" "$out" "$(cat "$WORK/pub.json")" \
        "$(( c1e - c0e ))" "$(( c1i - c0i ))" "$TICK" "$SECONDS_PER_RUN" <<'PY'
import json, sys
via, size, rate, sub, pub, te, ti, tick, secs = sys.argv[1:]
s = json.loads(sub); p = json.loads(pub)
row = {"via": via, "size": int(size), "rate_hz": float(rate), **s, "published": p["published"]}
if via == "bridge":
    cpu_e = int(te) / int(tick); cpu_i = int(ti) / int(tick)
    mb = s["mb_s"] * float(secs)
    row["cpu_s_exporter"] = cpu_e; row["cpu_s_importer"] = cpu_i
    row["cpu_pct_per_mb_s"] = 100 * (cpu_e + cpu_i) / float(secs) / s["mb_s"] if s["mb_s"] > 0 else None
print(json.dumps(row))
PY
}

for via in zenoh bridge; do
    run $via 64 1000 100000
    run $via 1048576 100 100000
    run $via 25165824 5 100000
    run $via 64 0 100000000
    run $via 1048576 0 100000
    run $via 25165824 0 100000
done

# Rate limit and downscale: 3840x1920 RGB8 at 30 fps into an export with max_hz = 10 and
# downscale = 4; what arrives on the other side.
PANOPTES_DOMAIN=$DB ip netns exec "$B" "$BENCH" ipc-sub --service panoptes/big/frames \
    --count 100000 --timeout-s 5 > "$WORK/big.json" & BIGSUB=$!
sleep 0.5
c0e=$(cpu_ticks "$EXP")
PANOPTES_DOMAIN=$DA ip netns exec "$A" "$BENCH" ipc-pub --service panoptes/big/frames \
    --width 3840 --height 1920 --rate 30 --seconds "$SECONDS_PER_RUN" > "$WORK/bigpub.json"
wait "$BIGSUB" || true
c1e=$(cpu_ticks "$EXP")
python3 - "$(cat "$WORK/big.json")" "$(cat "$WORK/bigpub.json")" "$(( c1e - c0e ))" "$TICK" "$SECONDS_PER_RUN" <<'PY'
import json, sys
s = json.loads(sys.argv[1]); p = json.loads(sys.argv[2])
print(json.dumps({"via": "bridge max_hz=10 downscale=4", "source": "3840x1920 rgb8 30 fps",
    "published": p["published"], **s,
    "exporter_cpu_pct": 100 * int(sys.argv[3]) / int(sys.argv[4]) / float(sys.argv[5])}))
PY
