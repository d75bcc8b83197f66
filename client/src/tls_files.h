// The TLS files of the connection options (--ca, --cert, --key), read and checked before any connection: a
// file that cannot be read, is not PEM of the right kind, a key that does not match its certificate, an
// encrypted key or an expired client certificate is said here, naming the flag and the file, instead of as a
// failed handshake.
#pragma once

#include <grpcpp/security/credentials.h>

#include <string>

namespace astrocal::cli {

struct TlsFiles {
  std::string ca_file, cert_file, key_file;  // any may be empty; cert_file and key_file go together
};

// Fills the PEM fields of *out (pem_root_certs, pem_cert_chain, pem_private_key) from the files; false with
// *error ("--key FILE: …") when one is wrong.
bool ReadTlsFiles(const TlsFiles& files, grpc::SslCredentialsOptions* out, std::string* error);

}  // namespace astrocal::cli
