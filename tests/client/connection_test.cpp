// The connection options every server command shares (issue 12) as far as the client alone decides them: the
// TLS files read and checked before connecting (exit 3 naming the flag and the file), a TLS client against a
// plaintext server told at once (exit 4, not a hang), the token sent harmlessly to a server without tokens,
// --session-key for what `stream --key` was, and who stored a calibration printed from its document.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "calibration_text.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

// A test CA and certificates from deploy/make-test-ca.sh (once per test process); empty when openssl is
// missing.
fs::path TestCa() {
  static const fs::path dir = [] {
    const fs::path d = TestTempDir() / "ca";
    const std::string cmd = std::string("bash ") + ASTROCAL_SOURCE_DIR + "/deploy/make-test-ca.sh " +
                            d.string() + " station-7 >/dev/null 2>&1";
    return std::system(cmd.c_str()) == 0 ? d : fs::path();
  }();
  return dir;
}

TEST(StoredBy, PrintsWhoFinishedAndWhoOpenedOrFedWhenTheyDiffer) {
  const auto doc = nlohmann::json::parse(R"({"serial": "U", "stored_by": {
      "opened_by": {"token": "line-3-station-1", "certificate_subject": "CN=station-1"},
      "fed_by": [{"token": "line-3-station-1", "certificate_subject": "CN=station-1"}],
      "finished_by": {"token": "line-3-station-1", "certificate_subject": "CN=station-1"}}})");
  EXPECT_EQ(cli::StoredByText(doc), "stored by: line-3-station-1 (CN=station-1)\n");

  const auto mixed = nlohmann::json::parse(R"({"stored_by": {
      "opened_by": {"token": "st-a", "certificate_subject": ""},
      "fed_by": [{"token": "st-a"}, {"token": "st-b", "certificate_subject": "CN=b"}],
      "finished_by": {"token": "admin-1"}}})");
  EXPECT_EQ(cli::StoredByText(mixed), "stored by: admin-1\nopened by: st-a\nfed by: st-a, st-b (CN=b)\n");
}

TEST(ModelCheckText, TheVerdictEveryTestAndTheAdvice) {
  v1::ModelCheck m;
  m.set_consistent(false);
  m.set_widened(true);
  m.set_advice("the stage-one errors of camera 2 look 21.0× larger than the header's σ_α");
  v1::ModelCheckTest* t = m.add_tests();
  t->set_group("camera_2");
  t->set_chi2(512.25);
  t->set_dof(3);
  t->set_p_value(1e-12);
  t->set_scale(441.5);
  t->set_scale_upper(600.25);
  t->set_failed(true);
  EXPECT_EQ(cli::ModelCheckText(m),
            "model check (SPEC §15) NOT consistent (σ widened)\n"
            "  camera_2           χ²    512.25 /    3.00 dof  p 1e-12     scale  441.50 (≤ 600.25)  FAILS\n"
            "  the stage-one errors of camera 2 look 21.0× larger than the header's σ_α\n");
  v1::ModelCheck fine;
  fine.set_consistent(true);
  EXPECT_EQ(cli::ModelCheckText(fine), "model check (SPEC §15) consistent\n");
}

TEST(StoredBy, NothingForOlderCalibrationsAndNoSurpriseFromOddDocuments) {
  EXPECT_EQ(cli::StoredByText(nlohmann::json::parse(R"({"serial": "U", "version": 1})")), "");
  EXPECT_EQ(cli::StoredByText(nlohmann::json::parse(R"({"stored_by": null})")), "");
  EXPECT_EQ(cli::StoredByText(nlohmann::json::parse(R"({"stored_by": {"finished_by": 3, "fed_by": {}}})")),
            "");
  EXPECT_EQ(cli::StoredByText(nlohmann::json()), "");
  // A name never moves the terminal's cursor.
  const auto hostile = nlohmann::json::parse(R"({"stored_by": {"finished_by": {"token": "x\u001b[2Jy"}}})");
  EXPECT_EQ(cli::StoredByText(hostile), "stored by: x\\x1b[2Jy\n");
}

TEST(ConnectionOptions, BadTlsFilesAreBadOptionsNamingTheFlagAndTheFile) {
  std::string out;
  EXPECT_EQ(RunCli("get U --server 127.0.0.1:1 --ca /nonexistent/ca.pem", &out), 3);
  EXPECT_NE(out.find("--ca /nonexistent/ca.pem: cannot read it"), std::string::npos) << out;
  EXPECT_EQ(RunCli("list --server 127.0.0.1:1 --cert /nonexistent/c.pem", &out), 3);
  EXPECT_NE(out.find("--cert needs --key"), std::string::npos) << out;
  // What `stream --key` meant before issue 12 is --session-key now; --key alone says so.
  EXPECT_EQ(RunCli("stream /nonexistent.jsonl --server 127.0.0.1:1 --key K", &out), 3);
  EXPECT_NE(out.find("--session-key"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get U --server 127.0.0.1:1 --token 'two words'", &out), 3);
  EXPECT_NE(out.find("printable ASCII"), std::string::npos) << out;
  EXPECT_EQ(out.find("two words"), std::string::npos) << "the token is never printed: " << out;

  const fs::path ca = TestCa();
  if (ca.empty()) GTEST_SKIP() << "openssl is not installed: run deploy/install-deps.sh";
  const std::string certs = " --ca " + (ca / "ca.pem").string() + " --cert " + (ca / "client.pem").string();
  EXPECT_EQ(RunCli("get U --server 127.0.0.1:1" + certs + " --key " + (ca / "server.key").string(), &out), 3);
  EXPECT_NE(out.find("is not the key of the certificate in --cert"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get U --server 127.0.0.1:1 --ca " + (ca / "ca.key").string(), &out), 3);
  EXPECT_NE(out.find("holds no PEM certificate"), std::string::npos) << out;
  EXPECT_EQ(RunCli("watch S --server 127.0.0.1:1" + certs + " --key " + (ca / "client.pem").string(), &out),
            3);
  EXPECT_NE(out.find("holds no PEM private key"), std::string::npos) << out;
}

TEST(ConnectionOptions, ATlsClientAgainstAPlaintextServerIsToldAtOnce) {
  const fs::path ca = TestCa();
  if (ca.empty()) GTEST_SKIP() << "openssl is not installed: run deploy/install-deps.sh";
  ServerProcess server({.db = (TestTempDir() / "plain.db").string()});
  ASSERT_TRUE(server.ok());
  std::string out;
  const auto t0 = std::chrono::steady_clock::now();
  // A failed handshake fails again: no waiting out the timeout, no retries.
  const std::string file = std::string(ASTROCAL_SOURCE_DIR) + "/tests/data/golden/single-axis.jsonl.gz";
  EXPECT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --connect-timeout-s 30 --ca " +
                       (ca / "ca.pem").string(),
                   &out),
            4);
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(10)) << out;
  EXPECT_NE(out.find("does not answer TLS"), std::string::npos) << out;
  EXPECT_EQ(out.find("attempt 2"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get U --server " + server.grpc_address() + " --connect-timeout-s 30 --ca " +
                       (ca / "ca.pem").string() + " --cert " + (ca / "client.pem").string() + " --key " +
                       (ca / "client.key").string(),
                   &out),
            4);
  EXPECT_NE(out.find("handshake"), std::string::npos) << out;
}

TEST(ConnectionOptions, TheTokenAndTheSessionKeyReachAServerWithoutTokens) {
  ServerProcess server({.db = (TestTempDir() / "token.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 21, "UNIT-TOKEN");
  const std::string file = (TestTempDir() / "token.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  // A server without a tokens file takes every caller; the token travels in a header it does not read.
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --token t0k3n --json", &out),
            0)
      << out;
  EXPECT_EQ(nlohmann::json::parse(out.substr(out.find('{')))["version"], 1);
  // Another --session-key is another session, so a second calibration of the same file.
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --session-key again --json",
                   &out, "ASTROCAL_TOKEN=t0k3n "),
            0)
      << out;
  EXPECT_EQ(nlohmann::json::parse(out.substr(out.find('{')))["version"], 2);
  ASSERT_EQ(RunCli("get UNIT-TOKEN --server " + server.grpc_address(), &out, "ASTROCAL_TOKEN=t0k3n "), 0)
      << out;
  EXPECT_NE(out.find("UNIT-TOKEN version 2"), std::string::npos) << out;
}

// The output of a shell command (its standard output).
std::string Output(const std::string& command) {
  std::string out;
  if (FILE* p = popen(command.c_str(), "r")) {
    char buf[4096];
    for (size_t n; (n = fread(buf, 1, sizeof buf, p)) > 0;) out.append(buf, n);
    pclose(p);
  }
  return out;
}

// Against a server with TLS, client certificates and tokens (issue 12): deploy/make-test-ca.sh and
// deploy/make-token.sh make its files; the roles decide, and the calibration says who stored it.
TEST(ConnectionOptions, TheCommandLineTalksTlsAndTokensToASecureServer) {
  const fs::path ca = TestCa();
  if (ca.empty()) GTEST_SKIP() << "openssl is not installed: run deploy/install-deps.sh";
  const std::string make_token = std::string("bash ") + ASTROCAL_SOURCE_DIR + "/deploy/make-token.sh ";
  const auto token = [&](const std::string& name, const std::string& role, std::string* entry) {
    const std::string out = Output(make_token + name + " " + role);
    const auto newline = out.find('\n');
    *entry = out.substr(newline + 1, out.find('\n', newline + 1) - newline - 1);
    return out.substr(0, newline);
  };
  std::string station_entry, operator_entry;
  const std::string station = token("line-3-station-1", "station", &station_entry);
  const std::string op = token("operator-1", "operator", &operator_entry);
  ASSERT_EQ(station.size(), 64u) << station;
  const fs::path tokens = TestTempDir() / "tokens.json";
  std::ofstream(tokens) << "{\"tokens\": [" << station_entry << ", " << operator_entry << "]}\n";
  ServerProcess server(
      {.db = (TestTempDir() / "secure.db").string(),
       .extra_args = {"--tls-cert", (ca / "server.pem").string(), "--tls-key", (ca / "server.key").string(),
                      "--tls-client-ca", (ca / "ca.pem").string(), "--auth-tokens", tokens.string()}});
  ASSERT_TRUE(server.ok()) << server.Log();
  const std::string address = "localhost:" + std::to_string(server.grpc_port());
  const std::string tls = " --server " + address + " --ca " + (ca / "ca.pem").string() + " --cert " +
                          (ca / "client.pem").string() + " --key " + (ca / "client.key").string();
  const Station s = MakeStation(sim::Scenario::kShort, 23, "UNIT-SECURE");
  const std::string file = (TestTempDir() / "secure.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  EXPECT_EQ(RunCli("stream " + file + tls, &out), 6);
  EXPECT_NE(out.find("pass --token TOKEN or set ASTROCAL_TOKEN"), std::string::npos) << out;
  EXPECT_EQ(RunCli("stream " + file + tls, &out, "ASTROCAL_TOKEN=" + op + " "), 6);
  EXPECT_NE(out.find("this token's role may not open sessions"), std::string::npos) << out;
  ASSERT_EQ(RunCli("stream " + file + tls + " --json", &out, "ASTROCAL_TOKEN=" + station + " "), 0) << out;
  EXPECT_EQ(RunCli("get UNIT-SECURE" + tls + " --token " + station, &out), 6) << out;
  ASSERT_EQ(RunCli("get UNIT-SECURE" + tls + " --token " + op, &out), 0) << out;
  EXPECT_NE(out.find("stored by: line-3-station-1 (CN=station-7"), std::string::npos) << out;
  EXPECT_EQ(out.find("opened by"), std::string::npos) << out;
  EXPECT_NE(out.find("model check (SPEC §15) consistent"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get UNIT-SECURE" + tls + " --token " + op + " --json", &out), 0) << out;
  const auto doc = nlohmann::json::parse(out.substr(out.find('{')));
  EXPECT_EQ(doc["stored_by"]["finished_by"]["token"], "line-3-station-1") << out;
  ASSERT_EQ(RunCli("list UNIT-SECURE" + tls + " --token " + op, &out), 0) << out;
  EXPECT_NE(out.find("version   1"), std::string::npos) << out;
  EXPECT_NE(out.find("stored by \"line-3-station-1\""), std::string::npos) << out;
  EXPECT_EQ(RunCli("get UNIT-SECURE" + tls + " --token 0123456789abcdef", &out), 6);
  EXPECT_NE(out.find("does not accept the token"), std::string::npos) << out;
  // Without the client certificate, or without TLS, the handshake fails: exit 4 with a reason, in time.
  EXPECT_EQ(
      RunCli("list --server " + address + " --connect-timeout-s 1 --ca " + (ca / "ca.pem").string(), &out),
      4);
  EXPECT_NE(out.find("client certificate"), std::string::npos) << out;
  EXPECT_EQ(RunCli("list --server " + address + " --connect-timeout-s 1", &out), 4);
  EXPECT_NE(out.find("if it uses TLS, give --ca"), std::string::npos) << out;
  // The Python station, with the same options.
  const std::string py = std::string("/usr/bin/python3 ") + ASTROCAL_SOURCE_DIR +
                         "/client/examples/station.py --stubs " + ASTROCAL_PY_STUBS + tls + " --token " +
                         station + " " + file + " 2>&1";
  out = Output(py);
  EXPECT_NE(out.find("\"stored_by\""), std::string::npos) << out;
}

// client/examples/station.py takes the same options (exit codes as astrocal's).
TEST(ConnectionOptions, ThePythonStationTakesTheSameOptions) {
  ServerProcess server({.db = (TestTempDir() / "python-token.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 22, "UNIT-PY-TOKEN");
  const std::string file = (TestTempDir() / "python-token.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  const auto station = [&](const std::string& options, std::string* out) {
    const std::string path = (TestTempDir() / "station.out").string();
    const std::string cmd = std::string("/usr/bin/python3 ") + ASTROCAL_SOURCE_DIR +
                            "/client/examples/station.py --stubs " + ASTROCAL_PY_STUBS + " --server " +
                            server.grpc_address() + " " + options + " " + file + " >" + path +
                            " 2>&1 </dev/null";
    const int status = std::system(cmd.c_str());
    std::ifstream in(path);
    *out = std::string(std::istreambuf_iterator<char>(in), {});
    return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  };
  std::string out;
  EXPECT_EQ(station("--ca /nonexistent/ca.pem", &out), 3);
  EXPECT_NE(out.find("--ca /nonexistent/ca.pem: cannot read it"), std::string::npos) << out;
  EXPECT_EQ(station("--cert /nonexistent/c.pem", &out), 3);
  EXPECT_NE(out.find("--cert and --key go together"), std::string::npos) << out;
  EXPECT_EQ(station("--no-such-option", &out), 3) << out;
  ASSERT_EQ(station("--token t0k3n", &out), 0) << out;
  EXPECT_EQ(nlohmann::json::parse(out.substr(out.find('{')))["version"], 1);
  const fs::path ca = TestCa();
  if (ca.empty()) GTEST_SKIP() << "openssl is not installed: run deploy/install-deps.sh";
  EXPECT_EQ(station("--connect-timeout-s 2 --ca " + (ca / "ca.pem").string(), &out), 4) << out;
}

}  // namespace
}  // namespace astrocal::testing
