#include "auth.h"

#include <fmt/format.h>
#include <openssl/crypto.h>
#include <openssl/evp.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "reasons.h"

namespace astrocal::server {

namespace {

Status Unauthenticated(std::string message) {
  return {StatusCode::kUnauthenticated, std::move(message)};
}

std::array<unsigned char, 32> Sha256(std::string_view text) {
  std::array<unsigned char, 32> d{};
  unsigned int n = 0;
  EVP_Digest(text.data(), text.size(), d.data(), &n, EVP_sha256(), nullptr);
  return d;
}

bool FromHex(std::string_view hex, std::array<unsigned char, 32>* out) {
  if (hex.size() != 64) return false;
  const auto nibble = [](char c) -> int {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
  };
  for (size_t i = 0; i < 32; ++i) {
    const int hi = nibble(hex[2 * i]), lo = nibble(hex[2 * i + 1]);
    if (hi < 0 || lo < 0) return false;
    (*out)[i] = static_cast<unsigned char>(hi * 16 + lo);
  }
  return true;
}

bool IsOwner(const Caller& caller, const std::string* owner) {
  return owner != nullptr && !owner->empty() && *owner == caller.token;
}

}  // namespace

const char* RoleName(Role role) {
  switch (role) {
    case Role::kStation:
      return "station";
    case Role::kOperator:
      return "operator";
    case Role::kAdmin:
      return "admin";
  }
  return "?";
}

const char* ActionName(Action action) {
  switch (action) {
    case Action::kOpenSession:
      return "open sessions";
    case Action::kIngest:
      return "send packets to";
    case Action::kFinish:
      return "finish";
    case Action::kCancel:
      return "cancel";
    case Action::kReadSession:
      return "read";
    case Action::kListSessions:
      return "list sessions";
    case Action::kReadCalibrations:
      return "read stored calibrations";
    case Action::kReadMetrics:
      return "read the metrics";
  }
  return "?";
}

std::string Caller::ToString() const {
  const std::string name = Quoted(token);
  return certificate_subject.empty() ? name : fmt::format("{} ({})", name, Quoted(certificate_subject, 200));
}

Caller AnonymousCaller(std::string certificate_subject) {
  return Caller{"anonymous", std::move(certificate_subject), Role::kAdmin};
}

Status Permit(const Caller& caller, Action action, const std::string* owner) {
  if (caller.role == Role::kAdmin) return Status::Ok();
  const bool on_session = action == Action::kIngest || action == Action::kFinish ||
                          action == Action::kCancel || action == Action::kReadSession ||
                          (action == Action::kOpenSession && owner);
  bool allowed = false;
  if (caller.role == Role::kStation)
    allowed = action == Action::kListSessions || (action == Action::kOpenSession && !owner) ||
              (on_session && IsOwner(caller, owner));
  else  // operator: reads everything, writes nothing
    allowed = action == Action::kReadSession || action == Action::kListSessions ||
              action == Action::kReadCalibrations || action == Action::kReadMetrics;
  if (allowed) return Status::Ok();
  std::string why;
  if (caller.role == Role::kOperator)
    why = "an operator reads sessions and calibrations and writes nothing; a station token or an admin may";
  else if (on_session)
    why = owner->empty() ? "the session was opened without a token: only an admin may"
                         : fmt::format("the session was opened by {}: only that station or an admin may",
                                       Quoted(*owner));
  else
    why = "a station reads only its own sessions: an operator or admin token may";
  const std::string what = !on_session ? ActionName(action)
                           : action == Action::kOpenSession
                               ? "open this session again"
                               : std::string(ActionName(action)) + " this session";
  return {StatusCode::kPermissionDenied, fmt::format("token {} (role {}) may not {}: {}",
                                                     Quoted(caller.token), RoleName(caller.role), what, why)};
}

bool MaySee(const Caller& caller, const std::string& owner) {
  return caller.role != Role::kStation || (!owner.empty() && owner == caller.token);
}

std::string Sha256Hex(std::string_view text) {
  std::string out;
  for (unsigned char c : Sha256(text)) out += fmt::format("{:02x}", c);
  return out;
}

Result<std::shared_ptr<TokenRegistry>> TokenRegistry::Load(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return InvalidArgument(fmt::format("cannot read the tokens file {}", Quoted(path, 256)));
  std::ostringstream text;
  text << in.rdbuf();
  return Parse(text.str(), path);
}

Result<std::shared_ptr<TokenRegistry>> TokenRegistry::Parse(std::string_view text,
                                                            const std::string& source) {
  const auto where = [&](const std::string& what) {
    return InvalidArgument(fmt::format("tokens file {}: {}", Quoted(source, 256), what));
  };
  const nlohmann::json doc = nlohmann::json::parse(text, nullptr, false);
  if (doc.is_discarded()) return where("not JSON");
  if (!doc.is_object() || !doc.contains("tokens") || !doc["tokens"].is_array())
    return where("wants an object {\"tokens\": [{\"name\", \"role\", \"sha256\"}, …]}");
  auto registry = std::make_shared<TokenRegistry>();
  for (size_t i = 0; i < doc["tokens"].size(); ++i) {
    const nlohmann::json& t = doc["tokens"][i];
    const std::string at = fmt::format("tokens[{}]", i);
    if (!t.is_object()) return where(at + " is not an object");
    for (const auto& [key, value] : t.items())
      if (key != "name" && key != "role" && key != "sha256")
        return where(fmt::format("{}: unknown key {} (name, role, sha256)", at, Quoted(key)));
    for (const char* key : {"name", "role", "sha256"})
      if (!t.contains(key) || !t[key].is_string())
        return where(fmt::format("{}.{} is missing or not a string", at, key));
    Entry e;
    e.name = t["name"].get<std::string>();
    if (e.name.empty() || e.name.size() > 128 || e.name == "anonymous")
      return where(at + ".name must have 1 to 128 characters and not be \"anonymous\"");
    const std::string role = t["role"].get<std::string>();
    if (role == "station")
      e.role = Role::kStation;
    else if (role == "operator")
      e.role = Role::kOperator;
    else if (role == "admin")
      e.role = Role::kAdmin;
    else
      return where(fmt::format("{}.role is {}: station, operator or admin", at, Quoted(role)));
    if (!FromHex(t["sha256"].get<std::string>(), &e.digest))
      return where(at + ".sha256 is not 64 hex digits (the SHA-256 of the token: deploy/make-token.sh)");
    for (const Entry& other : registry->entries_) {
      if (other.name == e.name)
        return where(fmt::format("{}: the name {} is given twice", at, Quoted(e.name)));
      if (other.digest == e.digest)
        return where(fmt::format("{}: the same token as {}", at, Quoted(other.name)));
    }
    registry->entries_.push_back(std::move(e));
  }
  return registry;
}

Result<Caller> TokenRegistry::Authenticate(std::optional<std::string_view> authorization,
                                           const std::string& certificate_subject) const {
  if (!authorization)
    return Unauthenticated(
        "no token: send the header \"authorization: Bearer <token>\" (astrocal --token, or ASTROCAL_TOKEN)");
  constexpr std::string_view kBearer = "Bearer ";
  if (authorization->size() <= kBearer.size() || authorization->substr(0, kBearer.size()) != kBearer)
    return Unauthenticated("the authorization header is not \"Bearer <token>\"");
  const auto digest = Sha256(authorization->substr(kBearer.size()));
  // Every entry is compared, each in constant time: how long this takes says nothing of which matched.
  const Entry* found = nullptr;
  for (const Entry& e : entries_)
    if (CRYPTO_memcmp(e.digest.data(), digest.data(), digest.size()) == 0) found = &e;
  if (found == nullptr) return Unauthenticated("the token is not known to this server (see its tokens file)");
  return Caller{found->name, certificate_subject, found->role};
}

Status Authenticator::Reload() {
  if (tokens_file_.empty()) return Status::Ok();
  auto loaded = TokenRegistry::Load(tokens_file_);
  if (!loaded.ok()) return loaded.status();
  std::lock_guard<std::mutex> lock(mutex_);
  registry_ = std::move(*loaded);
  ++generation_;
  return Status::Ok();
}

StreamCaller::StreamCaller(const Authenticator& authenticator, std::optional<std::string> authorization,
                           std::string certificate_subject, Caller caller)
    : authenticator_(authenticator),
      authorization_(std::move(authorization)),
      certificate_subject_(std::move(certificate_subject)),
      caller_(std::move(caller)),
      generation_(authenticator.generation()) {}

Result<Caller> StreamCaller::Current() {
  const uint64_t now = authenticator_.generation();
  if (now == generation_) return caller_;
  generation_ = now;
  auto again = authenticator_.Authenticate(
      authorization_ ? std::optional<std::string_view>(*authorization_) : std::nullopt, certificate_subject_);
  if (!again.ok())
    return Status(
               StatusCode::kUnauthenticated,
               fmt::format("the token {} is no longer known to this server (its tokens file was reloaded): "
                           "this stream ends; ask the server's administrator for a token",
                           Quoted(caller_.token)))
        .WithReason(reason::kTokenRevoked);
  caller_ = std::move(again).value();  // its role may have changed
  return caller_;
}

Result<Caller> Authenticator::Authenticate(std::optional<std::string_view> authorization,
                                           const std::string& certificate_subject) const {
  if (tokens_file_.empty()) return AnonymousCaller(certificate_subject);
  std::shared_ptr<const TokenRegistry> registry;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    registry = registry_;
  }
  if (!registry) return Status{StatusCode::kUnavailable, "the tokens file is not loaded yet"};
  return registry->Authenticate(authorization, certificate_subject);
}

}  // namespace astrocal::server
