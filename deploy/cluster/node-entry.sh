#!/bin/sh
# The entry point of a cluster node's container (deploy/cluster/compose.yaml): starts as root only to hand the
# database's passfile to the server in the form libpq takes, then becomes the server as its own user.
# libpq reads a passfile only when no group or other may read it (0600 or less) and its user can; compose
# (outside swarm) mounts a file secret with the host file's owner and mode and ignores `uid` and `mode`, so the
# mounted secret is copied to a file of the server's user, mode 0600, and the server runs with setpriv
# (util-linux) as that user, with no supplementary groups, no capabilities and no new privileges.
# Usage: node-entry.sh PROGRAM [ARGS…]   (the server's command line; its --db names ASTROCAL_PASSFILE)
# Environment (defaults for the image): ASTROCAL_PG_SECRET=/run/secrets/pgpass (the mounted secret),
# ASTROCAL_PASSFILE=/run/astrocal/pgpass (the copy), ASTROCAL_UID=10001, ASTROCAL_GID=10001;
# ASTROCAL_ENTRY_DRY_RUN=1 prints what it would run instead of running it (tests/package/cluster_entry_test.sh).
set -eu
secret=${ASTROCAL_PG_SECRET:-/run/secrets/pgpass}
passfile=${ASTROCAL_PASSFILE:-/run/astrocal/pgpass}
uid=${ASTROCAL_UID:-10001}
gid=${ASTROCAL_GID:-10001}
if [ "$(id -u)" != 0 ]; then
  echo "astrocal-node-entry: must start as root (compose: user \"0:0\") to give the passfile to uid $uid" >&2
  exit 3
fi
if [ ! -r "$secret" ]; then
  echo "astrocal-node-entry: the database's passfile secret $secret cannot be read: give compose's secret" \
    "pgpass (a libpq passfile line, HOST:PORT:DBNAME:USER:PASSWORD)" >&2
  exit 3
fi
umask 077
# The passfile's folder stays root's (made 0755 when missing, never changed): the server's user can read its
# file but not put another in its place.
dir=$(dirname "$passfile")
[ -d "$dir" ] || install -d -o 0 -g 0 -m 0755 "$dir"
rm -f "$passfile"
install -o "$uid" -g "$gid" -m 0600 "$secret" "$passfile"
set -- setpriv --reuid="$uid" --regid="$gid" --clear-groups --no-new-privs --inh-caps=-all --bounding-set=-all \
  -- "$@"
if [ "${ASTROCAL_ENTRY_DRY_RUN:-0}" = 1 ]; then
  echo "$*"
  exit 0
fi
exec env HOME=/var/lib/astrocal "$@"
