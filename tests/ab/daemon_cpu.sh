#!/usr/bin/env bash
# CPU use of `panoptesd` with its built-in default configuration, A against B (BENCHMARKS.md,
# "Issue 21 A/B: code that moved").
#
#   tests/ab/daemon_cpu.sh A_PANOPTESD B_PANOPTESD [ROUNDS] [SECONDS]
#
# Runs each daemon in its own PANOPTES_DOMAIN, alternating A and B for ROUNDS (default 3)
# rounds: 4 s of warm-up, then the process's user + system CPU time over SECONDS (default 20)
# from /proc/<pid>/stat, printed as % of one core, and the published rates read back with
# `panoptes status --json` from the same build as the daemon (when it sits beside it).
set -euo pipefail
A="$1"; B="$2"; ROUNDS="${3:-3}"; SECS="${4:-20}"
HZ=$(getconf CLK_TCK)
cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }
one() {
    local bin="$1" label="$2" round="$3"
    local domain="ab-cpu-$$-$label-$round"
    PANOPTES_DOMAIN="$domain" "$bin" >/dev/null 2>&1 &
    local pid=$!
    sleep 4
    local t0 c0 t1 c1
    t0=$(date +%s.%N); c0=$(cpu_ticks "$pid")
    sleep "$SECS"
    t1=$(date +%s.%N); c1=$(cpu_ticks "$pid")
    local cli
    cli="$(dirname "$bin")/panoptes"
    local rates=""
    if [ -x "$cli" ]; then
        rates=$(PANOPTES_DOMAIN="$domain" "$cli" status --json 2>/dev/null | python3 -c '
import json, sys
out = []
for line in sys.stdin:
    try:
        o = json.loads(line)
    except ValueError:
        continue
    name = o.get("name") or o.get("node")
    rate = o.get("rate_hz") or o.get("rate")
    if name is not None and rate is not None:
        out.append(f"{name}={float(rate):.1f}")
print(" ".join(out))' || true)
    fi
    kill -TERM "$pid"; wait "$pid" || true
    python3 -c "print(f'$label round $round: {100.0 * ($c1 - $c0) / $HZ / ($t1 - $t0):.1f} % of one core  $rates')"
}
echo "# $(uptime)"
for r in $(seq 1 "$ROUNDS"); do
    one "$A" A "$r"
    one "$B" B "$r"
done
