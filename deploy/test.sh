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
  stop_asan_build     # a failure before the build beside the tests ended: it ends with the script
  echo
  echo "== test.sh: where the time went ($(nproc) cores)$( ((rc)) && echo ", stopped by a failure (exit $rc)")"
  for p in "${phases[@]}"; do echo "  $p"; done
  printf '  %-34s %5d s\n' "total" $((SECONDS - started))
  slowest release
  slowest asan
  exit "$rc"
}
trap summary EXIT

# The sanitizer's build runs beside the release tests (at nice 10, so that the tests come first), so that every
# run of the release suite is one on a loaded machine: a test that depends on who is faster shows here, not on a
# station's line. It saves no time measurable on 2 cores (docs/PERFORMANCE.md "The CI's own time"). Its output
# is in build/asan-build.log, shown on a failure.
asan_build_pid=""
start_asan_build() {
  mkdir -p build
  # A session of its own (setsid), so that a stop ends the whole build (its ninja and compilers).
  setsid nice -n 10 deploy/build.sh asan >build/asan-build.log 2>&1 &
  asan_build_pid=$!
}
finish_asan_build() {
  local rc=0
  wait "$asan_build_pid" || rc=$?
  asan_build_pid=""
  if ((rc)); then
    tail -80 build/asan-build.log >&2
    echo "test.sh: the asan build failed (exit $rc): build/asan-build.log" >&2
    return "$rc"
  fi
  tail -1 build/asan-build.log
}
stop_asan_build() { [[ -z "$asan_build_pid" ]] || kill -- "-$asan_build_pid" 2>/dev/null || true; }

phase "install-deps" deploy/install-deps.sh
phase "check-sources" deploy/check-sources.sh
phase "release build" deploy/build.sh release
if [[ "${ASTROCAL_SKIP_ASAN:-0}" != "1" ]]; then
  start_asan_build
  phase "release tests (asan build beside)" suite release
  phase "asan build, the rest of it" finish_asan_build
  phase "asan tests" suite asan
else
  phase "release tests" suite release
fi
if [[ "${ASTROCAL_TSAN:-0}" == "1" ]]; then
  phase "tsan build" deploy/build.sh tsan
  phase "tsan tests" suite tsan
fi
if [[ "${ASTROCAL_SKIP_FUZZ:-0}" != "1" ]]; then
  phase "fuzz, 30 s a target" deploy/fuzz.sh 30
fi
