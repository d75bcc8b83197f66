#!/usr/bin/env bash
# All tests: installs what is missing, checks the sources (format, file sizes), builds, runs every CTest suite in
# the release build and again under AddressSanitizer + UndefinedBehaviorSanitizer, then fuzzes each fuzz target for
# 30 s (deploy/fuzz.sh, clang's libFuzzer; the targets are built in the sanitizer's tree). At the end (and on a
# failure) a table of where the time went, phase by phase, and the ten slowest tests of each suite.
# ASTROCAL_SKIP_ASAN=1 skips the sanitizer pass, ASTROCAL_SKIP_FUZZ=1 the fuzzing. ASTROCAL_TSAN=1 adds the session
# layer's tests under ThreadSanitizer (the tsan preset, ≈ 12 min: not in CI's budget, run it by hand after a change
# to the session layer or its locks). The sanitizer pass runs some CPU-heavy cases smaller
# (tests/support/sanitizer.h; docs/ROBUSTNESS.md lists them).
set -euo pipefail
cd "$(dirname "$0")/.."

phases=()
started=$SECONDS
# Runs a phase: its name, then its command; its wall time is kept for the table.
phase() {
  local name=$1 t0=$SECONDS
  shift
  echo "== test.sh: $name"
  "$@"
  phases+=("$(printf '%-34s %5d s' "$name" $((SECONDS - t0)))")
}
# A suite's CTest run, its output kept for the slowest tests. One test more than cores: many of them wait on a
# server, a database or a deadline, so that with as many tests as cores the cores idle a sixth of the time (the
# sanitizer suite on 2 cores: 84 % busy at -j 2, 93 % at -j 3; docs/PERFORMANCE.md "The CI's own time").
suite() {
  ctest --preset "$1" -j "$(($(nproc) + 1))" 2>&1 | tee "build/$1/ctest-output.log"
}
slowest() {
  [[ -f "build/$1/ctest-output.log" ]] || return 0
  echo "ten slowest tests of the $1 suite (s):"
  sed -nE 's/.*Test +#[0-9]+: ([^ ]+) .* ([0-9.]+) sec$/\2 \1/p' "build/$1/ctest-output.log" | sort -rn | head -10 |
    awk '{ printf "  %7.1f  %s\n", $1, $2 }'
}
summary() {
  local rc=$?
  set +e +o pipefail  # the table never changes the exit code
  echo
  echo "== test.sh: where the time went ($(nproc) cores)$( ((rc)) && echo ", stopped by a failure (exit $rc)")"
  for p in "${phases[@]}"; do echo "  $p"; done
  printf '  %-34s %5d s\n' "total" $((SECONDS - started))
  slowest release
  slowest asan
  exit "$rc"
}
trap summary EXIT

phase "install-deps" deploy/install-deps.sh
phase "check-sources" deploy/check-sources.sh
phase "release build" deploy/build.sh release
phase "release tests" suite release
if [[ "${ASTROCAL_SKIP_ASAN:-0}" != "1" ]]; then
  phase "asan build" deploy/build.sh asan
  phase "asan tests" suite asan
fi
if [[ "${ASTROCAL_TSAN:-0}" == "1" ]]; then
  phase "tsan build" deploy/build.sh tsan
  phase "tsan tests" suite tsan
fi
if [[ "${ASTROCAL_SKIP_FUZZ:-0}" != "1" ]]; then
  phase "fuzz, 30 s a target" deploy/fuzz.sh 30
fi
