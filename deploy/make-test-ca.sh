#!/usr/bin/env bash
# Makes a test certificate authority and the certificates of a TLS setup of astrocal-server (issue 12), with the
# openssl command line. Writes into DIR (created when missing; files already there are overwritten):
#   ca.pem, ca.key          the CA (it signs both certificates below: give ca.pem to clients as --ca, and to the
#                           server as its client CA, tls.client_ca / --tls-client-ca)
#   server.pem, server.key  the server's certificate for DNS:localhost and IP:127.0.0.1 (serverAuth):
#                           tls.cert / --tls-cert and tls.key / --tls-key
#   client.pem, client.key  a client certificate (clientAuth), CN = CLIENT_CN (default station-1): a station's
#                           --cert and --key for mutual TLS
# EC P-256 keys, valid 10 years. For tests and trials only: a production CA keeps its key elsewhere.
# Usage: deploy/make-test-ca.sh DIR [CLIENT_CN]
set -euo pipefail

if [[ $# -lt 1 || $# -gt 2 || -z "$1" ]]; then
  echo "usage: $0 DIR [CLIENT_CN]" >&2
  echo "  writes DIR/ca.pem ca.key server.pem server.key client.pem client.key (client CN default: station-1)" >&2
  exit 2
fi
dir=$1
cn=${2:-station-1}
if [[ ! "$cn" =~ ^[A-Za-z0-9._@\ -]{1,64}$ ]]; then
  echo "make-test-ca: CLIENT_CN must be 1 to 64 of A-Z a-z 0-9 . _ @ - and space, not \"$cn\"" >&2
  exit 2
fi
command -v openssl >/dev/null || { echo "make-test-ca: openssl is not installed (deploy/install-deps.sh)" >&2; exit 1; }

mkdir -p "$dir"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
umask 077  # the keys are readable by their owner only; the certificates are made readable below

# Runs openssl quietly; on failure its messages are shown and the script stops.
run() {
  local out
  if ! out=$("$@" 2>&1); then
    echo "make-test-ca: failed: $*" >&2
    echo "$out" >&2
    exit 1
  fi
}
days=3650
serial() { echo "0x$(openssl rand -hex 16)"; }

cat >"$work/ca.cnf" <<'EOF'
[req]
distinguished_name = dn
x509_extensions = ca
[dn]
[ca]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
EOF
cat >"$work/server.ext" <<'EOF'
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth
subjectAltName = DNS:localhost, IP:127.0.0.1
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
EOF
cat >"$work/client.ext" <<'EOF'
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = clientAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
EOF

# Everything is made in the work folder and moved into DIR at the end, so DIR never holds a mixed set.
run openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$work/ca.key"
run openssl req -new -x509 -config "$work/ca.cnf" -key "$work/ca.key" -subj "/O=astrocal test/CN=astrocal test CA" \
  -days "$days" -set_serial "$(serial)" -out "$work/ca.pem"
for who in server client; do
  if [[ $who == server ]]; then subject="/O=astrocal test/CN=localhost"; else subject="/O=astrocal test/CN=$cn"; fi
  run openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$work/$who.key"
  run openssl req -new -key "$work/$who.key" -subj "$subject" -out "$work/$who.csr"
  run openssl x509 -req -in "$work/$who.csr" -CA "$work/ca.pem" -CAkey "$work/ca.key" -set_serial "$(serial)" \
    -days "$days" -extfile "$work/$who.ext" -out "$work/$who.pem"
done
run openssl verify -CAfile "$work/ca.pem" -purpose sslserver "$work/server.pem"
run openssl verify -CAfile "$work/ca.pem" -purpose sslclient "$work/client.pem"

chmod 0644 "$work/ca.pem" "$work/server.pem" "$work/client.pem"
chmod 0600 "$work/ca.key" "$work/server.key" "$work/client.key"
for f in ca.pem ca.key server.pem server.key client.pem client.key; do
  mv -f "$work/$f" "$dir/$f"
done
echo "make-test-ca: wrote $dir/{ca,server,client}.{pem,key} (server: localhost, 127.0.0.1; client: CN=$cn)"
