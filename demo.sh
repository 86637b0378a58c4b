#!/usr/bin/env bash
# Builds panoptes, runs panoptesd on its built-in simulated sensors and shows it working:
# the services, their rates, a few headers, the latency, and snapshots as PNG files in demo/.
# The daemon keeps running until Ctrl-C (or for DEMO_SECONDS seconds when that is set).
set -euo pipefail
cd "$(dirname "$0")"
cargo build --release --workspace --bins
bin="${CARGO_TARGET_DIR:-target}/release"
export PANOPTES_DOMAIN="${PANOPTES_DOMAIN:-demo}"

"$bin/panoptesd" &
pid=$!
trap 'kill -TERM "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true' EXIT INT TERM

for _ in $(seq 100); do
  "$bin/panoptes" status --timeout-s 1 >/dev/null 2>&1 && break
  sleep 0.2
done
sleep 2 # let the rates settle

section() { printf '\n== %s\n' "$1"; }
section "panoptes list"
"$bin/panoptes" list
section "panoptes status"
"$bin/panoptes" status
section "panoptes echo panoptes/dvs/events --count 3"
"$bin/panoptes" echo panoptes/dvs/events --count 3
section "panoptes latency panoptes/pano/frames --count 60 (publish to receive, 3840x1920 RGB)"
"$bin/panoptes" latency panoptes/pano/frames --count 60
section "snapshots"
mkdir -p demo
"$bin/panoptes" snapshot panoptes/pano/frames --out demo/pano.png
"$bin/panoptes" snapshot panoptes/pano-preview/frames --out demo/pano-preview.png
"$bin/panoptes" snapshot panoptes/dvs/events --out demo/dvs-events.png
"$bin/panoptes" snapshot panoptes/dvs-frame/frames --out demo/dvs-frame.png
"$bin/panoptes" snapshot panoptes/dvs-ts/frames --out demo/dvs-timesurface.png
"$bin/panoptes" snapshot panoptes/dvs-activity/frames --out demo/dvs-activity.png

printf '\npanoptesd is running (pid %s, PANOPTES_DOMAIN=%s). Try, in another shell:\n' "$pid" "$PANOPTES_DOMAIN"
printf '  PANOPTES_DOMAIN=%s %s/panoptes status\n' "$PANOPTES_DOMAIN" "$bin"
if [ -n "${DEMO_SECONDS:-}" ]; then
  sleep "$DEMO_SECONDS"
else
  echo "Ctrl-C stops it."
  wait "$pid"
fi
