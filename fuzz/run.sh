#!/usr/bin/env bash
# Builds and runs every fuzz target for SECONDS each (default 10) on the stable toolchain.
# Exits non-zero when a target crashes (panic, failed invariant, sanitizer report, timeout or
# out-of-memory); the reproducer is left in fuzz/artifacts/<target>/.
#
#   bash fuzz/run.sh [SECONDS]            all targets
#   bash fuzz/run.sh 60 evt3_decoder csv  some targets
#
# Environment: FUZZ_SANITIZER (default address; "none" where the sanitizer runtime is
# missing). Seeds are made in fuzz/target/seeds/<target>/ from the fixtures by seeds.py and only
# read: new inputs go to a scratch corpus under fuzz/target/corpus/, kept between runs.
set -euo pipefail
cd "$(dirname "$0")"
SECONDS_EACH="${1:-10}"
shift || true
SANITIZER="${FUZZ_SANITIZER:-address}"
# cargo-fuzz needs -Z flags (sanitizer, coverage passes): RUSTC_BOOTSTRAP allows them on stable.
export RUSTC_BOOTSTRAP=1
# The targets build into fuzz/target with cargo-fuzz's own flags, never the workspace's.
unset CARGO_TARGET_DIR CARGO_BUILD_TARGET_DIR RUSTFLAGS

if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "installing cargo-fuzz"
    cargo install cargo-fuzz --locked
fi

if [ "$#" -gt 0 ]; then
    targets=("$@")
else
    mapfile -t targets < <(cargo fuzz list)
fi

# Seeds: slices of the fixtures, made at run time (fixtures are never copied into the repo).
fixtures="${PANOPTES_FIXTURES:-$(cd .. && cd .. && pwd)/shared/fixtures}"
if [ -f "$fixtures/events/expected.json" ]; then
    python3 seeds.py "$fixtures"
elif [ "${CI:-}" = "true" ]; then
    echo "fuzz: fixtures not found at $fixtures (set PANOPTES_FIXTURES)" >&2
    exit 1
else
    echo "fuzz: fixtures not found at $fixtures; running without seeds"
fi

start=$(date +%s)
cargo fuzz build --sanitizer "$SANITIZER"
echo "build: $(($(date +%s) - start)) s (sanitizer $SANITIZER)"

failed=()
summary=()
for t in "${targets[@]}"; do
    scratch="target/corpus/$t"
    log="target/logs/$t.log"
    mkdir -p "$scratch" "target/seeds/$t" "$(dirname "$log")"
    echo "=== fuzz $t for ${SECONDS_EACH}s"
    status=0
    # Read-only seeds: the committed corpus (corpus/<target>/, see make_corpus.sh) and the
    # fixture slices of seeds.py.
    seeds=("target/seeds/$t")
    if [ -d "corpus/$t" ]; then seeds+=("corpus/$t"); fi
    cargo fuzz run --sanitizer "$SANITIZER" "$t" "$scratch" "${seeds[@]}" -- \
        -max_total_time="$SECONDS_EACH" -timeout=20 -rss_limit_mb=2048 -print_final_stats=1 \
        >"$log" 2>&1 || status=$?
    runs=$(grep -Eo '^Done [0-9]+ runs' "$log" | grep -Eo '[0-9]+' || echo "?")
    cov=$(grep -Eo 'cov: [0-9]+' "$log" | tail -1 | grep -Eo '[0-9]+' || echo "?")
    if [ "$status" -ne 0 ]; then
        failed+=("$t")
        summary+=("$t: CRASH (exit $status) after ${runs} runs, see $log and artifacts/$t/")
        grep -E -A30 'panicked|ERROR: libFuzzer|ERROR: AddressSanitizer|SUMMARY' "$log" | head -60 || tail -40 "$log"
    else
        summary+=("$t: ok, $runs runs in ${SECONDS_EACH}s, coverage $cov")
    fi
done

echo
echo "=== fuzz summary ($(($(date +%s) - start)) s in all)"
printf '%s\n' "${summary[@]}"
if [ "${#failed[@]}" -gt 0 ]; then
    echo "crashed: ${failed[*]}"
    exit 1
fi
