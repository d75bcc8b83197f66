#!/usr/bin/env bash
# The main job: installs what is missing, builds, starts astrocal-server on its embedded SQLite database,
# simulates a 36-minute `paper` calibration session, streams it to the server as a station would, prints the
# calibration stored for the unit's serial and writes its report (build/demo/report.html). The server listens on 127.0.0.1 only and is stopped at the end.
# Usage: deploy/run.sh [SESSION_FILE]   (default: a simulated `paper` session)
set -euo pipefail
cd "$(dirname "$0")/.."
deploy/build.sh release astrocal astrocal-server  # the two programs only: the tests build in deploy/test.sh
bin=build/release
work=build/demo
mkdir -p "$work"
rm -f "$work"/astrocal.db*

"$bin/server/astrocal-server" --grpc-listen 127.0.0.1:0 --http-listen 127.0.0.1:0 --db "$work/astrocal.db" \
  > "$work/server.out" 2> "$work/server.log" &
server_pid=$!
trap 'kill -TERM $server_pid 2>/dev/null; wait $server_pid 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do
  grep -q "listening" "$work/server.out" 2>/dev/null && break
  sleep 0.1
done
grpc=$(sed -n 's/.*grpc=\([^ ]*\).*/\1/p' "$work/server.out")
http=$(sed -n 's/.*http=\([^ ]*\).*/\1/p' "$work/server.out")
if [[ -z "$grpc" ]]; then
  echo "astrocal-server did not start; its log:" >&2
  cat "$work/server.log" >&2
  exit 1
fi
echo "== astrocal-server on gRPC $grpc, REST $http, database $work/astrocal.db"

session="${1:-}"
serial=""
if [[ -z "$session" ]]; then
  session="$work/paper.jsonl.gz"
  serial="SIM-0001"
  echo "== astrocal simulate --scenario paper --seed 1"
  "$bin/client/astrocal" simulate --scenario paper --seed 1 --serial "$serial" -o "$session"
fi
echo "== astrocal stream $session"
"$bin/client/astrocal" stream "$session" --server "$grpc"
if [[ -n "$serial" ]]; then
  echo "== astrocal get $serial (the stored calibration, by serial)"
  "$bin/client/astrocal" get "$serial" --server "$grpc"
  echo "== astrocal report $serial (the paper's figures)"
  "$bin/client/astrocal" report "$serial" --server "$grpc" -o "$work/report.html"
  echo "== REST: curl http://$http/v1/calibrations/$serial"
fi
