#!/bin/bash
# The sizing of docs/PERFORMANCE.md (issue 15, part 5; issue 24, item 8): astrocal-server on SQLite and on
# PostgreSQL (a cluster of this script's own, fsync on), loaded by astrocal_load on the same machine.
#   - capacity: N stations in real time at 200 Hz in packets of 20 samples (ten packets a second each) for
#     ASTROCAL_SIZING_SECONDS (default 20) s: acknowledgement percentiles (from the moment a packet is due to its
#     acknowledgement), every packet acknowledged or not, the server's CPU per packet (user + system, from
#     /proc), its resident memory;
#   - finishing: 200 stations in real time with a GetSession probe (20 a second), once alone and once while 20
#     whole sessions finish at once: the p99 of acknowledgements and of GetSession in the window of the solves;
#   - memory per open session: 100 whole `paper` sessions (36 min at 200 Hz each) streamed flat out and left
#     open: (resident with them − resident before) / 100.
# Prints one JSON line per run (server, backend, mode, the server's figures, astrocal_load's keys).
#   bench/sizing.sh [BUILD_DIR] [N …]        (default build/release; N = 250 500 750 1000 1250)
# ASTROCAL_SIZING_BASELINE=PATH: every run also against that astrocal-server binary (the server of an earlier
# commit), right before this build's, with this build's load generator; ASTROCAL_SIZING_BACKENDS="sqlite
# postgresql" (the default) chooses the backends; ASTROCAL_SIZING_PARTS="capacity finishing memory" (the
# default) the parts; ASTROCAL_SIZING_ARGS adds arguments to the servers' command lines.
# Run as root (PostgreSQL then runs as the user nobody) or as an ordinary user. Takes about 15 minutes, twice
# that with a baseline.
set -euo pipefail
build=${1:-build/release}
shift || true
counts=("$@")
[ ${#counts[@]} -gt 0 ] || counts=(250 500 750 1000 1250)
seconds=${ASTROCAL_SIZING_SECONDS:-20}
parts=${ASTROCAL_SIZING_PARTS:-capacity finishing memory}
load_bin=$build/bench/astrocal_load
servers=()
[ -n "${ASTROCAL_SIZING_BASELINE:-}" ] && servers+=("baseline=$ASTROCAL_SIZING_BASELINE")
servers+=("this=$build/server/astrocal-server")
for s in "${servers[@]}"; do
  [ -x "${s#*=}" ] || { echo "sizing.sh: no astrocal-server at ${s#*=} (deploy/build.sh release)" >&2; exit 2; }
done
[ -x "$load_bin" ] || { echo "sizing.sh: build first (deploy/build.sh release)" >&2; exit 2; }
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
# Room for every station: the default max_open_sessions (1024) is a node's, not the sizing's.
cat >"$work/config.json" <<'EOF'
{"limits": {"max_open_sessions": 8192, "max_open_sessions_per_caller": 8192}}
EOF

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
rss_mib() { awk '/VmRSS/ {printf "%.1f", $2 / 1024}' "/proc/$server_pid/status"; }
cpu_ticks() { awk '{print $14 + $15}' "/proc/$server_pid/stat"; }
ticks_per_s=$(getconf CLK_TCK)
packets_of() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["packets"])' "$1"; }

start_server() {  # $1: binary, $2: --db
  grpc_port=$(free_port)
  http_port=$(free_port)
  "$1" --db "$2" --grpc-listen "127.0.0.1:$grpc_port" --http-listen "127.0.0.1:$http_port" \
    --config "$work/config.json" --log-level warn ${ASTROCAL_SIZING_ARGS:-} 2>"$work/server.log" >/dev/null &
  server_pid=$!
  for _ in $(seq 1 300); do
    curl -sf "http://127.0.0.1:$http_port/healthz" >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  echo "sizing.sh: the server did not start: $(cat "$work/server.log")" >&2
  exit 1
}
stop_server() { kill "$server_pid"; wait "$server_pid" || true; server_pid=; }
fresh_db() {  # $1: backend → the --db of an empty database
  if [ "$1" = sqlite ]; then
    rm -f "$work"/sizing.db*
    echo "$work/sizing.db"
  else
    "${as_pg[@]}" "$pg_bin/dropdb" -h 127.0.0.1 -p "$pg_port" -U astrocal --if-exists astrocal
    "${as_pg[@]}" "$pg_bin/createdb" -h 127.0.0.1 -p "$pg_port" -U astrocal astrocal
    echo "postgresql://astrocal@127.0.0.1:$pg_port/astrocal"
  fi
}

# One run: $1 server label, $2 binary, $3 backend, $4 mode, the rest astrocal_load's arguments.
run() {
  local label=$1 bin=$2 backend=$3 mode=$4
  shift 4
  start_server "$bin" "$(fresh_db "$backend")"
  local before t0 t1 packets during
  before=$(rss_mib)
  t0=$(cpu_ticks)
  local code=0
  "$load_bin" --server "127.0.0.1:$grpc_port" --json "$@" >"$work/load.json" || code=$?
  # A load generator that died (a signal) says so in the run's line instead of ending the sizing.
  python3 -c 'import json,sys; json.load(open(sys.argv[1]))' "$work/load.json" 2>/dev/null ||
    echo "{\"packets\": 0, \"load_generator_exit\": $code}" >"$work/load.json"
  t1=$(cpu_ticks)
  [[ "$mode" == *"left open"* ]] && sleep 6  # the server gives freed memory back every 5 s
  during=$(rss_mib)
  packets=$(packets_of "$work/load.json")
  echo "{\"server\": \"$label\", \"backend\": \"$backend\", \"mode\": \"$mode\", \"rss_before_mib\": $before," \
       "\"rss_after_mib\": $during, \"server_cpu_s\": $(echo "scale=3; ($t1 - $t0) / $ticks_per_s" | bc)," \
       "\"server_cpu_us_per_packet\": $(echo "scale=1; ($t1 - $t0) * 1000000 / $ticks_per_s / ($packets + 1)" | bc)," \
       "\"load\": $(cat "$work/load.json")}"
  stop_server
}

run_backend() {  # $1: backend
  for s in "${servers[@]}"; do
    local label=${s%%=*} bin=${s#*=}
    if [[ " $parts " == *" capacity "* ]]; then
      for n in "${counts[@]}"; do
        run "$label" "$bin" "$1" "real time" --stations "$n" --rate-hz 200 --samples-per-packet 20 \
          --duration-s "$seconds"
      done
    fi
    if [[ " $parts " == *" finishing "* ]]; then
      run "$label" "$bin" "$1" "real time, none finishing" --stations 200 --rate-hz 200 --samples-per-packet 20 \
        --duration-s "$seconds" --probe-hz 20
      run "$label" "$bin" "$1" "real time, 20 finishing" --stations 200 --rate-hz 200 --samples-per-packet 20 \
        --duration-s "$seconds" --probe-hz 20 --finishers 20
    fi
    if [[ " $parts " == *" memory "* ]]; then
      # Whole sessions in packets of 2000 samples (the memory of a session is its data, not its packets).
      run "$label" "$bin" "$1" "100 whole sessions left open" --stations 100 --samples-per-packet 2000 \
        --leave-open
    fi
  done
}

backends=${ASTROCAL_SIZING_BACKENDS:-sqlite postgresql}
if [[ " $backends " == *" sqlite "* ]]; then
  run_backend sqlite
fi
if [[ " $backends " == *" postgresql "* ]]; then
  pg_port=$(free_port)
  mkdir -p "$work/pg" && chown "$( [ "$(id -u)" = 0 ] && echo nobody || id -un)" "$work/pg"
  "${as_pg[@]}" "$pg_bin/initdb" -D "$work/pg" -U astrocal -A trust -E UTF8 >"$work/initdb.log" 2>&1
  "${as_pg[@]}" "$pg_bin/pg_ctl" -D "$work/pg" -l "$work/pg.log" -w -o \
    "-p $pg_port -c listen_addresses=127.0.0.1 -k $work -c max_connections=200" start >/dev/null
  run_backend postgresql
fi
