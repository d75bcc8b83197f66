#include "tls_files.h"

#include <fmt/format.h>
#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/x509.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <memory>
#include <sstream>
#include <vector>

namespace astrocal::cli {

namespace {

constexpr size_t kMaxPemBytes = 1 << 20;

template <typename T, void (*Free)(T*)>
struct Deleter {
  void operator()(T* p) const { Free(p); }
};
using Bio = std::unique_ptr<BIO, Deleter<BIO, BIO_free_all>>;
using Cert = std::unique_ptr<X509, Deleter<X509, X509_free>>;
using Key = std::unique_ptr<EVP_PKEY, Deleter<EVP_PKEY, EVP_PKEY_free>>;

bool ReadFile(const std::string& flag, const std::string& path, std::string* out, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    *error = fmt::format("{} {}: cannot read it ({})", flag, path, std::strerror(errno));
    return false;
  }
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) {
    *error = fmt::format("{} {}: cannot read it", flag, path);
    return false;
  }
  *out = text.str();
  if (out->size() > kMaxPemBytes) {
    *error = fmt::format("{} {}: {} bytes, more than a PEM file of certificates or a key has", flag, path,
                         out->size());
    return false;
  }
  return true;
}

Bio MemoryBio(const std::string& text) {
  return Bio(BIO_new_mem_buf(text.data(), static_cast<int>(text.size())));
}

// The certificates of a PEM text, in order (none when it holds no certificate).
std::vector<Cert> Certificates(const std::string& pem) {
  std::vector<Cert> out;
  Bio bio = MemoryBio(pem);
  while (bio) {
    Cert c(PEM_read_bio_X509(bio.get(), nullptr, nullptr, nullptr));
    if (!c) break;
    out.push_back(std::move(c));
  }
  ERR_clear_error();  // the end of the text reads as an error
  return out;
}

// A key's passphrase is never asked for: gRPC takes unencrypted keys only.
int NoPassphrase(char*, int, int, void* asked) {
  *static_cast<bool*>(asked) = true;
  return -1;
}

}  // namespace

bool ReadTlsFiles(const TlsFiles& f, grpc::SslCredentialsOptions* out, std::string* error) {
  if (!f.ca_file.empty()) {
    if (!ReadFile("--ca", f.ca_file, &out->pem_root_certs, error)) return false;
    if (Certificates(out->pem_root_certs).empty()) {
      *error = fmt::format("--ca {}: holds no PEM certificate (\"-----BEGIN CERTIFICATE-----\")", f.ca_file);
      return false;
    }
  }
  if (f.cert_file.empty()) return true;
  if (!ReadFile("--cert", f.cert_file, &out->pem_cert_chain, error)) return false;
  if (!ReadFile("--key", f.key_file, &out->pem_private_key, error)) return false;
  const std::vector<Cert> chain = Certificates(out->pem_cert_chain);
  if (chain.empty()) {
    *error =
        fmt::format("--cert {}: holds no PEM certificate (\"-----BEGIN CERTIFICATE-----\")", f.cert_file);
    return false;
  }
  bool asked = false;
  Bio bio = MemoryBio(out->pem_private_key);
  const Key key(bio ? PEM_read_bio_PrivateKey(bio.get(), nullptr, NoPassphrase, &asked) : nullptr);
  ERR_clear_error();
  if (!key) {
    *error = asked ? fmt::format(
                         "--key {}: the key is encrypted; give it unencrypted (openssl pkey -in {} -out "
                         "FILE), readable by this user only",
                         f.key_file, f.key_file)
                   : fmt::format("--key {}: holds no PEM private key (\"-----BEGIN PRIVATE KEY-----\")",
                                 f.key_file);
    return false;
  }
  if (X509_check_private_key(chain.front().get(), key.get()) != 1) {
    ERR_clear_error();
    *error = fmt::format("--key {} is not the key of the certificate in --cert {}", f.key_file, f.cert_file);
    return false;
  }
  if (X509_cmp_current_time(X509_get0_notAfter(chain.front().get())) < 0) {
    *error = fmt::format("--cert {}: the certificate has expired", f.cert_file);
    return false;
  }
  if (X509_cmp_current_time(X509_get0_notBefore(chain.front().get())) > 0) {
    *error = fmt::format("--cert {}: the certificate is not valid yet (is this machine's clock right?)",
                         f.cert_file);
    return false;
  }
  return true;
}

}  // namespace astrocal::cli
