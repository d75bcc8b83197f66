#!/usr/bin/env bash
# A cluster node's database password (issue 27): deploy/cluster/node-entry.sh turns a passfile secret mounted
# with the host file's owner and mode (as compose mounts it outside swarm) into the passfile libpq reads, and
# the server's user then logs in with it to a PostgreSQL that asks for a password (scram-sha-256); the mounted
# file as it was, 0644, libpq refuses to read ("group or world access"): the compose file's old failure. The
# entry point then runs the command as that user.
# Usage: cluster_entry_test.sh SOURCE_DIR   (as root: PostgreSQL runs as nobody; exit 77, skipped, otherwise)
set -euo pipefail
src=$1
if [[ "$(id -u)" != 0 ]]; then
  echo "skipped: needs root (the cluster runs as nobody, the entry point starts as root)"
  exit 77
fi
bin=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1)
[[ -x "$bin/initdb" ]] || { echo "FAILED: no PostgreSQL (deploy/install-deps.sh installs it)"; exit 1; }
work=$(mktemp -d -t astrocal-entry.XXXXXX)
chmod 0755 "$work"
cleanup() {
  runuser -u nobody -- "$bin/pg_ctl" -D "$work/data" -m immediate stop >/dev/null 2>&1 || true
  rm -rf "$work"
}
trap cleanup EXIT
uid=$(id -u nobody)
gid=$(id -g nobody)
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
password="astrocal-test-$RANDOM$RANDOM"
install -d -o nobody -m 0700 "$work/data" "$work/pg"  # the cluster's, and its socket and log
printf '%s\n' "$password" >"$work/pg/pw"
chown nobody "$work/pg/pw"
runuser -u nobody -- "$bin/initdb" -D "$work/data" --auth=scram-sha-256 --username=astrocal \
  --pwfile="$work/pg/pw" >"$work/initdb.log" 2>&1 || { cat "$work/initdb.log"; exit 1; }
runuser -u nobody -- "$bin/pg_ctl" -D "$work/data" -l "$work/pg/log" -w \
  -o "-p $port -k $work/pg -c listen_addresses=127.0.0.1" start >/dev/null || { cat "$work/pg/log"; exit 1; }

failed=0
fail() {
  echo "FAILED: $*"
  failed=1
}
# The secret as compose mounts it: the host's owner (root here) and a host's usual mode.
printf '127.0.0.1:%s:postgres:astrocal:%s\n' "$port" "$password" >"$work/secret"
chmod 0644 "$work/secret"
url="postgresql://astrocal@127.0.0.1:$port/postgres?passfile=$work/run/pgpass"
entry() {
  ASTROCAL_PG_SECRET="$work/secret" ASTROCAL_PASSFILE="$work/run/pgpass" ASTROCAL_UID="$uid" \
    ASTROCAL_GID="$gid" sh "$src/deploy/cluster/node-entry.sh" "$@"
}
shown=$(ASTROCAL_ENTRY_DRY_RUN=1 entry astrocal-server --db "$url")
echo "dry run: $shown"
[[ "$shown" == "setpriv --reuid=$uid --regid=$gid --clear-groups --no-new-privs "*" -- astrocal-server --db $url" ]] ||
  fail "the dry run names another command: $shown"
modes=$(stat -c '%a %U' "$work/run/pgpass")
[[ "$modes" == "600 nobody" ]] || fail "the passfile is $modes, not 600 nobody"
folder=$(stat -c '%a %U' "$work/run")
[[ "$folder" == "755 root" ]] || fail "the passfile's folder is $folder, not 755 root"
# libpq, as the server's user, with the copy: logged in.
got=$(runuser -u nobody -- "$bin/psql" "$url" -w -Atc 'select 1' 2>&1) || true
[[ "$got" == 1 ]] || fail "libpq did not log in with the entry point's passfile: $got"
# With the mounted file itself (made the user's, still 0644): libpq will not read it, and the login fails.
install -o nobody -m 0644 "$work/secret" "$work/as-mounted"
got=$(runuser -u nobody -- "$bin/psql" "postgresql://astrocal@127.0.0.1:$port/postgres?passfile=$work/as-mounted" \
  -w -Atc 'select 1' 2>&1) && fail "libpq logged in with a 0644 passfile: $got"
grep -q "group or world access" <<<"$got" || fail "libpq's refusal of a 0644 passfile was not said: $got"
# The command runs as the server's user, without the root's groups.
ran=$(entry sh -c 'id -u; id -G')
[[ "$ran" == "$uid"$'\n'"$gid" ]] || fail "the command ran as $(tr '\n' ' ' <<<"$ran"), not uid $uid gid $gid"
# No secret readable: the entry point refuses at once, saying which.
got=$(ASTROCAL_PG_SECRET="$work/none" sh "$src/deploy/cluster/node-entry.sh" true 2>&1) && fail "no secret passed"
grep -q "cannot be read" <<<"$got" || fail "a missing secret was not named: $got"
exit "$failed"
