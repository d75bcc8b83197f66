#!/bin/bash
# The sizing of docs/PERFORMANCE.md (issue 15, part 5): astrocal-server on SQLite and on PostgreSQL (a cluster
# of this script's own, fsync on), loaded by astrocal_load on the same machine.
#   - real time: N stations at 200 Hz (ten packets a second) for 20 s, N = 8 … 256: acknowledgement
#     percentiles, and the server's resident memory before and while the N sessions are open;
#   - flat out: 8 and 32 stations as fast as the server acknowledges: durable samples/s.
# Prints one JSON line per run (backend, rss_before_mib, rss_open_mib or rss_peak_mib, astrocal_load's keys).
#   bench/sizing.sh [BUILD_DIR] [N …]        (default build/release; N = 8 64 128 192 256)
# ASTROCAL_SIZING_SERVER=PATH measures another astrocal-server binary with this build's load generator (a
# baseline: the server of an earlier commit); ASTROCAL_SIZING_FLAT=0 leaves out the flat-out runs;
# ASTROCAL_SIZING_BACKENDS="sqlite postgresql" (the default) chooses the backends; ASTROCAL_SIZING_ARGS adds
# arguments to the server's command line (e.g. "--db-connections 8").
# Run as root (PostgreSQL then runs as the user nobody) or as an ordinary user. Takes about 8 minutes.
set -euo pipefail
build=${1:-build/release}
shift || true
counts=("$@")
[ ${#counts[@]} -gt 0 ] || counts=(8 64 128 192 256)
server_bin=${ASTROCAL_SIZING_SERVER:-$build/server/astrocal-server}
load_bin=$build/bench/astrocal_load
[ -x "$server_bin" ] && [ -x "$load_bin" ] || { echo "sizing.sh: build first (deploy/build.sh release)" >&2; exit 2; }
work=$(mktemp -d /tmp/astrocal-sizing-XXXXXX)
chmod 0777 "$work"
server_pid=
pg_bin=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -1)
as_pg=()
[ "$(id -u)" = 0 ] && as_pg=(runuser -u nobody --)
cleanup() {
  [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null && wait "$server_pid" 2>/dev/null || true
  [ -d "$work/pg" ] && "${as_pg[@]}" "$pg_bin/pg_ctl" -D "$work/pg" -m immediate stop >/dev/null 2>&1 || true
  rm -rf "$work"
}
trap cleanup EXIT

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
rss_mib() { awk '/VmRSS/ {printf "%.1f", $2 / 1024}' "/proc/$server_pid/status"; }
peak_mib() { awk '/VmHWM/ {printf "%.1f", $2 / 1024}' "/proc/$server_pid/status"; }
open_sessions() { curl -s "http://127.0.0.1:$http_port/metrics" | awk '/^astrocal_open_sessions / {print $2}'; }

start_server() {  # $1: --db
  grpc_port=$(free_port)
  http_port=$(free_port)
  "$server_bin" --db "$1" --grpc-listen "127.0.0.1:$grpc_port" --http-listen "127.0.0.1:$http_port" \
    --log-level warn ${ASTROCAL_SIZING_ARGS:-} 2>"$work/server.log" &
  server_pid=$!
  for _ in $(seq 1 300); do
    curl -sf "http://127.0.0.1:$http_port/healthz" >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  echo "sizing.sh: the server did not start: $(cat "$work/server.log")" >&2
  exit 1
}
stop_server() { kill "$server_pid"; wait "$server_pid" || true; server_pid=; }

run_backend() {  # $1: name, $2: --db
  for n in "${counts[@]}"; do
    start_server "$2"
    before=$(rss_mib)
    "$load_bin" --server "127.0.0.1:$grpc_port" --stations "$n" --rate-hz 200 --duration-s 20 --json \
      >"$work/load.json" &
    load_pid=$!
    # The memory while every session is open, near the end of the 20 s (the stations simulate their
    # sessions before they open them: wait until all are open).
    open=0
    for _ in $(seq 1 1200); do
      open=$(open_sessions)
      [ "${open:-0}" -ge "$n" ] && break
      kill -0 "$load_pid" 2>/dev/null || break
      sleep 0.1
    done
    sleep 17
    open=$(open_sessions)
    during=$(rss_mib)
    wait "$load_pid" || true
    echo "{\"backend\": \"$1\", \"mode\": \"real time\", \"rss_before_mib\": $before, \"rss_open_mib\": $during," \
         "\"open_sessions_seen\": ${open:-0}, \"load\": $(cat "$work/load.json")}"
    stop_server
  done
  [ "${ASTROCAL_SIZING_FLAT:-1}" = 1 ] || return 0
  for n in 8 32; do
    start_server "$2"
    before=$(rss_mib)
    "$load_bin" --server "127.0.0.1:$grpc_port" --stations "$n" --json >"$work/load.json" || true
    # The peak: n whole `paper` sessions (36 min at 200 Hz each) open at once, and their solves.
    echo "{\"backend\": \"$1\", \"mode\": \"flat out\", \"rss_before_mib\": $before," \
         "\"rss_peak_mib\": $(peak_mib), \"load\": $(cat "$work/load.json")}"
    stop_server
  done
}

backends=${ASTROCAL_SIZING_BACKENDS:-sqlite postgresql}
if [[ " $backends " == *" sqlite "* ]]; then
  run_backend sqlite "$work/sizing.db"
fi
if [[ " $backends " == *" postgresql "* ]]; then
  pg_port=$(free_port)
  mkdir -p "$work/pg" && chown "$( [ "$(id -u)" = 0 ] && echo nobody || id -un)" "$work/pg"
  "${as_pg[@]}" "$pg_bin/initdb" -D "$work/pg" -U astrocal -A trust -E UTF8 >"$work/initdb.log" 2>&1
  "${as_pg[@]}" "$pg_bin/pg_ctl" -D "$work/pg" -l "$work/pg.log" -w -o \
    "-p $pg_port -c listen_addresses=127.0.0.1 -k $work -c max_connections=200" start >/dev/null
  "${as_pg[@]}" "$pg_bin/createdb" -h 127.0.0.1 -p "$pg_port" -U astrocal astrocal
  run_backend postgresql "postgresql://astrocal@127.0.0.1:$pg_port/astrocal"
fi
