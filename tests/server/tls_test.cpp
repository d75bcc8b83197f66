// TLS of issue 12 against a real astrocal-server with certificates made by deploy/make-test-ca.sh: gRPC and
// REST with the right CA and a client certificate work and name the certificate's subject in the audit trail;
// plaintext to a TLS port, a wrong CA, and no client certificate under mutual TLS all fail.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <csignal>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "auth.h"
#include "model_sessions.h"
#include "server_process.h"
#include "service_client.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::string Read(const fs::path& p) {
  std::ifstream in(p);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

class TlsServer : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    // The failing clients below write to connections the server closed: an error of the write, not the end
    // of this test.
    signal(SIGPIPE, SIG_IGN);
    dir_ = new fs::path(TestTempDir() / "tls");
    for (const char* ca : {"right", "wrong"}) {
      const std::string cmd = fmt::format("{}/deploy/make-test-ca.sh {} station-1 > /dev/null 2>&1",
                                          ASTROCAL_SOURCE_DIR, (*dir_ / ca).string());
      ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
    }
  }
  static void TearDownTestSuite() { delete dir_; }

  void SetUp() override {
    const fs::path right = *dir_ / "right";
    const std::string tokens = (*dir_ / "tokens.json").string();
    std::ofstream(tokens)
        << json{{"tokens",
                 {{{"name", "station-a"}, {"role", "station"}, {"sha256", server::Sha256Hex("tok-a")}}}}}
               .dump();
    ServerOptions o;
    o.db = (*dir_ / fmt::format("tls-{}.db", ::testing::UnitTest::GetInstance()->current_test_info()->name()))
               .string();
    o.extra_args = {
        "--tls-cert",      (right / "server.pem").string(), "--tls-key",     (right / "server.key").string(),
        "--tls-client-ca", (right / "ca.pem").string(),     "--auth-tokens", tokens};
    server_ = std::make_unique<ServerProcess>(o);
    ASSERT_TRUE(server_->ok()) << server_->Log();
  }

  // A channel with the CA of `ca` ("right" or "wrong"), with or without the client certificate.
  std::unique_ptr<v1::CalibrationService::Stub> Stub(const std::string& ca, bool client_certificate) {
    grpc::SslCredentialsOptions o;
    o.pem_root_certs = Read(*dir_ / ca / "ca.pem");
    if (client_certificate) {
      o.pem_cert_chain = Read(*dir_ / "right" / "client.pem");
      o.pem_private_key = Read(*dir_ / "right" / "client.key");
    }
    return v1::CalibrationService::NewStub(
        grpc::CreateChannel(server_->grpc_address(), grpc::SslCredentials(o)));
  }
  static grpc::Status Open(v1::CalibrationService::Stub& stub, const std::string& key,
                           v1::OpenSessionResponse* out) {
    static const ScriptedSession script = MakeScriptedSession("TLS-1", "tls", true, 5);
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer tok-a");
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    v1::OpenSessionRequest r;
    *r.mutable_header() = script.header;
    r.set_session_key(key);
    return stub.OpenSession(&ctx, r, out);
  }
  std::unique_ptr<httplib::SSLClient> Rest(const std::string& ca, bool client_certificate) {
    const fs::path right = *dir_ / "right";
    auto c = client_certificate ? std::make_unique<httplib::SSLClient>("127.0.0.1", server_->http_port(),
                                                                       (right / "client.pem").string(),
                                                                       (right / "client.key").string())
                                : std::make_unique<httplib::SSLClient>("127.0.0.1", server_->http_port());
    c->set_ca_cert_path((*dir_ / ca / "ca.pem").string());
    c->enable_server_certificate_verification(true);
    c->set_connection_timeout(5, 0);
    c->set_read_timeout(5, 0);
    return c;
  }

  static fs::path* dir_;
  std::unique_ptr<ServerProcess> server_;
};
fs::path* TlsServer::dir_ = nullptr;

TEST_F(TlsServer, TheRightCaAndAClientCertificateServeAndTheSubjectIsAudited) {
  auto stub = Stub("right", true);
  v1::OpenSessionResponse opened;
  const grpc::Status st = Open(*stub, "tls-key-1", &opened);
  ASSERT_TRUE(st.ok()) << st.error_message() << "\n" << server_->Log();
  grpc::ClientContext ctx;
  ctx.AddMetadata("authorization", "Bearer tok-a");
  v1::GetSessionRequest get;
  get.set_session_id(opened.session_id());
  v1::Progress p;
  ASSERT_TRUE(stub->GetSession(&ctx, get, &p).ok());
  EXPECT_EQ(p.audit().opened_by().token(), "station-a");
  EXPECT_NE(p.audit().opened_by().certificate_subject().find("CN=station-1"), std::string::npos)
      << p.audit().opened_by().certificate_subject();

  auto rest = Rest("right", true);
  const auto health = rest->Get("/healthz");
  ASSERT_TRUE(health) << httplib::to_string(health.error());
  EXPECT_EQ(health->status, 200);
  const auto session = rest->Get("/v1/sessions/" + opened.session_id(), {{"Authorization", "Bearer tok-a"}});
  ASSERT_TRUE(session);
  EXPECT_EQ(session->status, 200) << session->body;
  const json body = json::parse(session->body);
  EXPECT_EQ(body["audit"]["opened_by"]["token"], "station-a");
  // Over REST the same subject, as OpenSSL's RFC 2253 form names it.
  const auto again = rest->Post("/v1/sessions/" + opened.session_id() + ":cancel",
                                {{"Authorization", "Bearer tok-a"}}, "{}", "application/json");
  ASSERT_TRUE(again);
  ASSERT_EQ(again->status, 200) << again->body;
  EXPECT_NE(json::parse(again->body)["audit"]["cancelled_by"]["certificate_subject"].get<std::string>().find(
                "CN=station-1"),
            std::string::npos)
      << again->body;
}

TEST_F(TlsServer, PlaintextAWrongCaAndNoClientCertificateAllFail) {
  v1::OpenSessionResponse opened;
  auto plain = v1::CalibrationService::NewStub(
      grpc::CreateChannel(server_->grpc_address(), grpc::InsecureChannelCredentials()));
  EXPECT_EQ(Open(*plain, "k1", &opened).error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(Open(*Stub("wrong", true), "k2", &opened).error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(Open(*Stub("right", false), "k3", &opened).error_code(), grpc::StatusCode::UNAVAILABLE);

  httplib::Client plain_rest("127.0.0.1", server_->http_port());
  plain_rest.set_read_timeout(5, 0);
  EXPECT_FALSE(plain_rest.Get("/healthz")) << "plaintext HTTP to the TLS port";
  EXPECT_FALSE(Rest("wrong", true)->Get("/healthz")) << "a CA that did not sign the server's certificate";
  EXPECT_FALSE(Rest("right", false)->Get("/healthz")) << "mutual TLS without a client certificate";
  // And the server still serves the right client after all that.
  const auto ok = Rest("right", true)->Get("/healthz");
  ASSERT_TRUE(ok);
  EXPECT_EQ(ok->status, 200);
  EXPECT_TRUE(Open(*Stub("right", true), "k4", &opened).ok());
}

}  // namespace
}  // namespace astrocal::testing
