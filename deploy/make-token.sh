#!/usr/bin/env bash
# Makes a new bearer token for astrocal-server (issue 12). Prints two lines on standard output:
#   1. the token (64 hex digits): give it to its holder, who passes it as ASTROCAL_TOKEN (or --token);
#   2. the entry for the server's tokens file, {"name": NAME, "role": ROLE, "sha256": "<SHA-256 of the token>"}:
#      add it to the file's "tokens" array, then reload the server (systemctl reload astrocal-server, or
#      kill -HUP its pid). The server keeps only the digest; the token itself is shown once, here.
# The tokens file: {"tokens": [{"name": "line-3-station-1", "role": "station", "sha256": "<hex>"}, …]}.
# Roles: station (its own sessions: open, stream, finish, cancel, watch), operator (reads every session and
# calibration, the metrics; opens none), admin (everything).
# Usage: deploy/make-token.sh NAME ROLE
#   e.g. { read -r token; read -r entry; } < <(deploy/make-token.sh line-3-station-1 station)
set -euo pipefail

if [[ $# -ne 2 ]]; then
  echo "usage: $0 NAME ROLE   (ROLE: station, operator or admin)" >&2
  exit 2
fi
name=$1
role=$2
if [[ ! "$name" =~ ^[A-Za-z0-9._@-]{1,128}$ || "$name" == anonymous ]]; then
  echo "make-token: NAME must be 1 to 128 of A-Z a-z 0-9 . _ @ - (and not \"anonymous\"), not \"$name\"" >&2
  exit 2
fi
case "$role" in
  station | operator | admin) ;;
  *)
    echo "make-token: ROLE must be station, operator or admin, not \"$role\"" >&2
    exit 2
    ;;
esac
command -v openssl >/dev/null || { echo "make-token: openssl is not installed (deploy/install-deps.sh)" >&2; exit 1; }

token=$(openssl rand -hex 32)
digest=$(printf '%s' "$token" | openssl dgst -sha256 -r | cut -d' ' -f1)
if [[ ! "$digest" =~ ^[0-9a-f]{64}$ ]]; then
  echo "make-token: openssl dgst gave an unexpected digest" >&2
  exit 1
fi
printf '%s\n' "$token"
printf '{"name": "%s", "role": "%s", "sha256": "%s"}\n' "$name" "$role" "$digest"
if [[ -t 1 ]]; then
  echo "make-token: line 1 is the token (for its holder: ASTROCAL_TOKEN); line 2 goes into the tokens file's" \
    "\"tokens\" array; then reload the server (SIGHUP)" >&2
fi
