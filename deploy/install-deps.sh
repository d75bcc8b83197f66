#!/usr/bin/env bash
# Installs every Debian 12 package that building, testing and running astrocal need.
# Idempotent: packages already present are left alone; apt-get runs only when something is missing.
# Usage (as root): deploy/install-deps.sh [--runtime-only]
set -euo pipefail

BUILD_PACKAGES=(
  build-essential cmake ninja-build pkg-config git ca-certificates
  libeigen3-dev libceres-dev liberfa-dev
  libcli11-dev nlohmann-json3-dev libsimdjson-dev zlib1g-dev
  libspdlog-dev libfmt-dev
  libgrpc++-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc golang-github-gogo-googleapis-dev
  grpc-proto
  libsqlite3-dev libcpp-httplib-dev libssl-dev libpqxx-dev postgresql
  libgtest-dev libgmock-dev libbenchmark-dev clang-format
  clang-14 libclang-rt-14-dev
  curl python3-grpcio python3-protobuf
  chromium fonts-dejavu-core
  openssl help2man dpkg-dev
)
# help2man, dpkg-dev: the man pages and the .deb's dependencies (cmake/Packaging.cmake: help2man, dpkg-shlibdeps).
# golang-github-gogo-googleapis-dev: the standard google/rpc/status.proto and error_details.proto (the typed
# reasons of the service's errors), compiled to C++ at build time (nothing of Go is used); grpc-proto: gRPC's own
# grpc/health/v1/health.proto and grpc/reflection/v1/reflection.proto, likewise (proto/CMakeLists.txt).
# openssl: deploy/make-token.sh (and make-test-ca.sh); curl: the container's health check over TLS;
# postgresql: the PostgreSQL storage's tests start a cluster of their own (initdb, pg_ctl) as an unprivileged user.
RUNTIME_PACKAGES=(
  libceres3 liberfa1 libsimdjson14 zlib1g libspdlog1.10 libfmt9
  libgrpc++1.51 libprotobuf32 libsqlite3-0 libcpp-httplib0.11 libssl3 libpqxx-6.4
  openssl curl
)

packages=("${BUILD_PACKAGES[@]}")
if [[ "${1:-}" == "--runtime-only" ]]; then
  packages=("${RUNTIME_PACKAGES[@]}")
fi

# The OpenAPI description's validator (tests/tools/validate_openapi.py): python3's openapi-spec-validator when
# it has one (the CI image's does); else the npm package @seriousme/openapi-schema-validator (pinned), under
# /usr/local/lib/astrocal-tools, with Debian's nodejs and npm. Only a build machine needs it.
TOOLS_DIR=/usr/local/lib/astrocal-tools
NODE_VALIDATOR="@seriousme/openapi-schema-validator@2.11.0"
needs_node_validator() {
  [[ "${1:-}" != "--runtime-only" ]] && ! python3 -c 'from openapi_spec_validator import validate' 2>/dev/null &&
    [[ ! -f "$TOOLS_DIR/node_modules/@seriousme/openapi-schema-validator/index.js" ]]
}
if needs_node_validator "${1:-}"; then
  command -v node >/dev/null || packages+=(nodejs)
  command -v npm >/dev/null || packages+=(npm)
fi

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [[ ${#missing[@]} -eq 0 ]] && ! needs_node_validator "${1:-}"; then
  echo "install-deps: all ${#packages[@]} packages are already installed"
  exit 0
fi

if [[ $(id -u) -ne 0 ]]; then
  echo "install-deps: missing: ${missing[*]}${missing[*]:+ }$(needs_node_validator "${1:-}" && echo "$NODE_VALIDATOR (npm)")" >&2
  echo "install-deps: run this script as root (or with sudo) to install them" >&2
  exit 1
fi

if [[ ${#missing[@]} -gt 0 ]]; then
  echo "install-deps: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${missing[@]}"
fi
if needs_node_validator "${1:-}"; then
  echo "install-deps: installing $NODE_VALIDATOR under $TOOLS_DIR (the OpenAPI test's validator)"
  npm install --no-audit --no-fund --prefix "$TOOLS_DIR" "$NODE_VALIDATOR"
fi
