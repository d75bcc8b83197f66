#!/usr/bin/env bash
# Fuzzes each target of tests/fuzz for SECONDS (default 30) under ASan + UBSan + LeakSanitizer, one per core, each on
# a copy of its corpus, so that the repository's corpus never gains inputs in CI. The targets are built in the asan
# preset's tree (build/asan, clang 14) from the libraries its tests use, the edges a station's bytes cross compiled
# with libFuzzer's coverage (cmake/AstrocalHelpers.cmake, astrocal_fuzz_coverage); ASTROCAL_FUZZ_PRESET=fuzz builds
# them in build/fuzz with every library instrumented instead, for a long campaign. Exit 1 on any crash, leak,
# timeout or out-of-memory, with the reproducer's path; `build/PRESET/tests/fuzz/TARGET REPRODUCER` replays it.
# Usage: deploy/fuzz.sh [SECONDS] [TARGET…]   (ASTROCAL_FUZZ_KEEP=DIR keeps the grown corpora and logs in DIR)
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-30}"
shift || true
targets=("$@")
((${#targets[@]})) || targets=(fuzz_session_file fuzz_rest_json fuzz_ingest)

# Inputs up to a few times the largest seed; a session file of a few epochs and a few hundred samples fits.
declare -A max_len=([fuzz_session_file]=65536 [fuzz_rest_json]=16384 [fuzz_ingest]=65536)

preset="${ASTROCAL_FUZZ_PRESET:-asan}"
[[ "$preset" == asan || "$preset" == fuzz ]] || { echo "fuzz.sh: ASTROCAL_FUZZ_PRESET is asan or fuzz, not $preset" >&2; exit 2; }
bin="build/$preset/tests/fuzz"
cmake --preset "$preset" >/dev/null
cmake --build --preset "$preset" -j "$(nproc)" --target "${targets[@]}"

work="${ASTROCAL_FUZZ_KEEP:-$(mktemp -d -t astrocal-fuzz.XXXXXX)}"
mkdir -p "$work"
[[ -n "${ASTROCAL_FUZZ_KEEP:-}" ]] || trap 'rm -rf "$work"' EXIT
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:symbolize=1${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1${UBSAN_OPTIONS:+:$UBSAN_OPTIONS}"
# One target: its corpus copied, libFuzzer for SECONDS, the exit code in $work/$t/rc.
fuzz_one() {
  local t="$1" corpus="$work/$1/corpus" artifacts="$work/$1/artifacts/"
  local dict=()
  [[ -f tests/fuzz/$t.dict ]] && dict=(-dict="tests/fuzz/$t.dict")
  local rc=0
  "$bin/$t" "$corpus" "${dict[@]}" -max_total_time="$seconds" -max_len="${max_len[$t]:-65536}" \
    -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 -artifact_prefix="$artifacts" \
    >"$work/$t/fuzz.log" 2>&1 || rc=$?
  echo "$rc" >"$work/$t/rc"
}

# The targets side by side, one per core (libFuzzer is single-threaded), then each one's result in order.
jobs_max="$(nproc)"
for t in "${targets[@]}"; do
  rm -rf "$work/$t" && mkdir -p "$work/$t/corpus" "$work/$t/artifacts"
  cp -r tests/fuzz/corpus/"$t"/. "$work/$t/corpus"/
  echo "fuzz: $t for ${seconds} s on $(find "$work/$t/corpus" -type f | wc -l) inputs (log $work/$t/fuzz.log)"
  while (($(jobs -rp | wc -l) >= jobs_max)); do wait -n || true; done
  fuzz_one "$t" &
done
wait
status=0
for t in "${targets[@]}"; do
  artifacts="$work/$t/artifacts/"
  if [[ "$(cat "$work/$t/rc" 2>/dev/null || echo missing)" == "0" ]]; then
    grep -E '^#[0-9]+.*DONE' "$work/$t/fuzz.log" | tail -1 | sed "s/^/fuzz: $t: /" || true
    grep -E '^stat::(number_of_executed_units|average_exec_per_sec|peak_rss_mb)' "$work/$t/fuzz.log" |
      sed "s/^/fuzz: $t: /" || true
  else
    status=1
    tail -60 "$work/$t/fuzz.log" >&2
    for a in "$artifacts"*; do
      [[ -e "$a" ]] || continue
      kept="build/$preset/findings/$t-$(basename "$a")"
      mkdir -p "build/$preset/findings" && cp "$a" "$kept"
      echo "fuzz: $t FAILED: reproducer $kept (replay: $bin/$t $kept)" >&2
    done
  fi
done
exit "$status"
