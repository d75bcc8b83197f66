#!/usr/bin/env bash
# The main job: installs what is missing, builds, and calibrates a session.
# Until the server lands (issue 4) this is offline: it solves the golden `paper` session (an independent
# generator's 36-minute, 73-epoch session with every error on) and prints the calibration.
# Usage: deploy/run.sh [SESSION_FILE]
set -euo pipefail
cd "$(dirname "$0")/.."
deploy/build.sh release
session="${1:-tests/data/golden/paper.jsonl.gz}"
echo
echo "== astrocal solve $session"
build/release/client/astrocal solve "$session"
