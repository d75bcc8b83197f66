#!/usr/bin/env bash
# Installs what is missing and builds one CMake preset (default: release): every target of it, or only those named.
# Usage: deploy/build.sh [release|debug|asan|tsan|fuzz] [TARGET…]
#   e.g. deploy/build.sh release astrocal astrocal-server   (the two programs and their libraries only)
set -euo pipefail
cd "$(dirname "$0")/.."
preset="${1:-release}"
shift || true
deploy/install-deps.sh
cmake --preset "$preset" >/dev/null
if (($#)); then
  cmake --build --preset "$preset" -j "$(nproc)" --target "$@"
else
  cmake --build --preset "$preset" -j "$(nproc)"
fi
