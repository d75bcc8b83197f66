#!/usr/bin/env bash
# All tests: installs what is missing, checks the sources (format, file sizes), builds, runs every CTest suite in
# the release build and again under AddressSanitizer + UndefinedBehaviorSanitizer, then fuzzes each fuzz target for
# 30 s (deploy/fuzz.sh, clang's libFuzzer). ASTROCAL_SKIP_ASAN=1 skips the sanitizer pass, ASTROCAL_SKIP_FUZZ=1
# the fuzzing. ASTROCAL_TSAN=1 adds the session layer's tests under ThreadSanitizer (the tsan preset, ≈ 12 min: not in
# CI's budget, run it by hand after a change to the session layer or its locks).
set -euo pipefail
cd "$(dirname "$0")/.."
deploy/install-deps.sh
deploy/check-sources.sh
deploy/build.sh release
ctest --preset release -j "$(nproc)"
if [[ "${ASTROCAL_SKIP_ASAN:-0}" != "1" ]]; then
  deploy/build.sh asan
  ctest --preset asan -j "$(nproc)"
fi
if [[ "${ASTROCAL_TSAN:-0}" == "1" ]]; then
  deploy/build.sh tsan
  ctest --preset tsan -j "$(nproc)"
fi
if [[ "${ASTROCAL_SKIP_FUZZ:-0}" != "1" ]]; then
  deploy/fuzz.sh 30
fi
