#!/usr/bin/env bash
# The package a plant installs (issue 27): `cpack -G DEB` makes astrocal_<version>_amd64.deb from this build;
# unpacked into a throw-away root (dpkg-deb -x: no chroot, nothing of this machine changed), its two programs run
# and say their version and commit; its control names the shared libraries' packages and the conffile; its
# postinst makes the system user and leaves the unit disabled; the unit names the packaged program; the man
# pages, the example config, the Python station example and its stubs are where README says.
# Usage: deb_test.sh BUILD_DIR VERSION
set -euo pipefail
build=$1
version=$2
work=$(mktemp -d -t astrocal-deb.XXXXXX)
trap 'rm -rf "$work"' EXIT
failed=0
check() {  # check DESCRIPTION COMMAND…
  local what=$1
  shift
  if ! "$@" >/dev/null 2>&1; then
    echo "FAILED: $what ($*)"
    failed=1
  fi
}

(cd "$build" && cpack -G DEB -B "$work/out") >"$work/cpack.log" 2>&1 || {
  cat "$work/cpack.log"
  exit 1
}
deb="$work/out/astrocal_${version}_$(dpkg --print-architecture).deb"
if [[ ! -f "$deb" ]]; then
  echo "FAILED: cpack made no $deb:"
  ls -la "$work/out"
  exit 1
fi
dpkg-deb -x "$deb" "$work/root"
dpkg-deb -e "$deb" "$work/control"
root=$work/root
echo "package: $(basename "$deb"), $(du -k "$deb" | cut -f1) kB"
dpkg-deb -f "$deb" Package Version Architecture Depends Recommends

shown=$("$root/usr/bin/astrocal-server" --version)
echo "unpacked: $shown"
check "astrocal-server --version names the version and the commit" \
  grep -qE "^astrocal-server ${version} \(commit ([0-9a-f]{12,}|unknown)(, dirty)?, built [0-9]{4}-[0-9]{2}-[0-9]{2}\)$" <<<"$shown"
check "astrocal --version" grep -qE "^astrocal ${version} \(commit " <<<"$("$root/usr/bin/astrocal" --version)"
depends=$(dpkg-deb -f "$deb" Depends)
for p in libgrpc++1.51 libprotobuf32 liberfa1 libsqlite3-0 libpqxx-6.4 adduser; do  # Ceres is linked statically
  check "Depends names $p" grep -q "$p" <<<"$depends"
done
check "the config is a conffile" grep -qx /etc/astrocal-server.json "$work/control/conffiles"
check "the example config" test -f "$root/etc/astrocal-server.json"
unit=$root/usr/lib/systemd/system/astrocal-server.service
check "the unit" test -f "$unit"
check "the unit runs the packaged program" grep -q "^ExecStart=/usr/bin/astrocal-server " "$unit"
check "the cluster's unit runs the packaged program" grep -q "^ExecStart=/usr/bin/astrocal-server " \
  "$root/usr/lib/systemd/system/astrocal-server@.service"
check "postinst makes the system user" grep -q "adduser --system" "$work/control/postinst"
check "postinst leaves the unit disabled" bash -c "! grep -q 'systemctl enable' '$work/control/postinst'"
for page in astrocal astrocal-server; do
  check "man page $page.1" grep -q "^\.TH" "$root/usr/share/man/man1/$page.1"
done
check "the man page has the options" grep -qF -- '\fB\-\-db\fR' "$root/usr/share/man/man1/astrocal-server.1"
check "the Python station example" test -x "$root/usr/share/astrocal/python/station.py"
check "its stubs import" env PYTHONPATH="$root/usr/share/astrocal/python" /usr/bin/python3 -c \
  "import astrocal.v1.calibration_pb2_grpc"
check "the station example runs" /usr/bin/python3 "$root/usr/share/astrocal/python/station.py" --help
check "make-token" test -x "$root/usr/share/astrocal/astrocal-make-token"
check "the OpenAPI description is the one its server prints" bash -c '"$0" --openapi | cmp - "$1"' \
  "$root/usr/bin/astrocal-server" "$root/usr/share/astrocal/openapi.json"
exit "$failed"
