#!/usr/bin/env bash
# Installs what is missing and builds one CMake preset (default: release).
# Usage: deploy/build.sh [release|debug|asan|tsan|fuzz]
set -euo pipefail
cd "$(dirname "$0")/.."
preset="${1:-release}"
deploy/install-deps.sh
cmake --preset "$preset" >/dev/null
cmake --build --preset "$preset" -j "$(nproc)"
