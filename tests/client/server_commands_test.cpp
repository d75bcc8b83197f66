// The command line against a live server: stream, get, list and their exit codes, watch piped, and stream
// reconnecting across a server restart; and (issue 23) two streams of one file at once, a full disk (exit 7),
// a server killed and back 8 s later, a frozen server.
#include <arpa/inet.h>
#include <fcntl.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/calibration.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "postgres_cluster.h"
#include "server_process.h"
#include "service_client.h"
#include "session_key.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

// The station's session written to the test folder as `name`, and (in *offline_beta) β as the core solves the
// file; empty when either fails.
std::string WriteStationFile(const Station& s, const std::string& name, Vector3d* offline_beta) {
  const std::string file = (TestTempDir() / name).string();
  if (!format::WriteSessionFile(s.file, file).ok()) return {};
  auto written = format::ReadSessionFile(file);
  if (!written.ok()) return {};
  auto cal = IncrementalCalibration::Create(written->device);
  if (!cal.ok() || !ReplaySession(written->epochs, written->imu, *cal).ok()) return {};
  auto solved = cal->Solve();
  if (!solved.ok()) return {};
  *offline_beta = solved->estimate.beta_rad;
  return file;
}

// Until the node has acknowledged a packet of its first session (at most 30 s).
void WaitUntilAcknowledged(const ServerProcess& node) {
  for (int i = 0; i < 1500; ++i) {
    grpc::ClientContext ctx;
    v1::ListSessionsResponse list;
    if (node.Stub()->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok() && list.sessions_size() > 0 &&
        list.sessions(0).last_acknowledged_sequence() > 0)
      return;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

TEST(ServerCommands, TheCommandLineStreamsAndFetchesWithItsExitCodes) {
  ServerProcess server({.db = (TestTempDir() / "cli.db").string()});
  ASSERT_TRUE(server.ok());
  Station s = MakeStation(sim::Scenario::kPaper, 9, "UNIT-CLI");
  s.file.device.unit_type = "CLI type";  // (the type's statistics below)
  const std::string file = (TestTempDir() / "cli.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --json", &out), 0) << out;
  const auto doc = nlohmann::json::parse(out.substr(out.find('{')));
  // Through a file the inputs pass decimal text (SPEC §12's deg and arcsec): the batch then converges to
  // the same β within its parameter tolerance (a few 1e-12 rad), not bit for bit.
  EXPECT_LT((BetaRadOf(out) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-10);
  EXPECT_EQ(doc["version"], 1);
  // Streaming the same file again is the same session (same key): it answers with the stored calibration.
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --json", &out), 0) << out;
  EXPECT_EQ(nlohmann::json::parse(out.substr(out.find('{')))["version"], 1);
  ASSERT_EQ(RunCli("get UNIT-CLI --server " + server.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-CLI version 1"), std::string::npos) << out;
  EXPECT_NE(out.find("σ total (SPEC §13)"), std::string::npos) << out;
  EXPECT_NE(out.find("paper's estimate"), std::string::npos) << out;
  // SPEC §19: the unit against its type, here the type's first unit.
  EXPECT_NE(out.find("type: not judged: no other unit of type “CLI type”"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get UNIT-NONE --server " + server.grpc_address(), &out), 3);
  // SPEC §20: the type's statistics (one unit: no chart yet), as text and as JSON; a type nobody named is 3.
  ASSERT_EQ(RunCli("type 'CLI type' --server " + server.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("unit type CLI type: 1 unit ("), std::string::npos) << out;
  EXPECT_NE(out.find("no control chart: one unit only"), std::string::npos) << out;
  ASSERT_EQ(RunCli("type 'CLI type' --json --server " + server.grpc_address(), &out), 0) << out;
  const auto stats = nlohmann::json::parse(out.substr(out.find('{')));
  EXPECT_EQ(stats["serials"], nlohmann::json::array({"UNIT-CLI"}));
  EXPECT_NEAR(stats["beta_mean_deg"][0].get<double>(), doc["beta_deg"][0].get<double>(), 1e-9);
  EXPECT_EQ(RunCli("type 'SNS-9' --server " + server.grpc_address(), &out), 3) << out;
  EXPECT_EQ(RunCli("type 'CLI type' --baseline 1 --server " + server.grpc_address(), &out), 3) << out;
  EXPECT_EQ(RunCli("type 'SNS/4' --server " + server.grpc_address(), &out), 3) << out;
  EXPECT_NE(out.find("must not contain '/'"), std::string::npos) << out;
  EXPECT_EQ(RunCli("report --baseline 5 UNIT-CLI --server " + server.grpc_address(), &out), 3) << out;
  EXPECT_EQ(RunCli("report --type '' --server " + server.grpc_address(), &out), 3) << out;
  EXPECT_NE(out.find("--type is empty"), std::string::npos) << out;
  const Station single = MakeStation(sim::Scenario::kSingleAxis, 9, "UNIT-CLI-1AX");
  const std::string single_file = (TestTempDir() / "single.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(single.file, single_file).ok());
  EXPECT_EQ(RunCli("stream " + single_file + " --server " + server.grpc_address(), &out), 2);
  EXPECT_NE(out.find("missing axis"), std::string::npos) << out;
  ASSERT_EQ(RunCli("list UNIT-CLI --server " + server.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-CLI version   1"), std::string::npos) << out;
  EXPECT_EQ(RunCli("list UNIT-NONE --server " + server.grpc_address(), &out), 3);
  ASSERT_EQ(RunCli("list --server " + server.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-CLI"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get UNIT-CLI --server 127.0.0.1:1 --connect-timeout-s 0.5", &out), 4);
  EXPECT_EQ(RunCli("stream " + file + " --server 127.0.0.1:1 --retries 0 --connect-timeout-s 0.5", &out), 4);
}

// The shape of a document: its keys, and for each value its kind, an array's length and its items' shapes
// (numbers, strings and their values left out).
nlohmann::json ShapeOf(const nlohmann::json& j) {
  if (j.is_object()) {
    nlohmann::json out = nlohmann::json::object();
    for (const auto& [key, value] : j.items()) out[key] = ShapeOf(value);
    return out;
  }
  if (j.is_array()) {
    nlohmann::json out = nlohmann::json::array();
    for (const auto& value : j) out.push_back(ShapeOf(value));
    return out;
  }
  return j.is_null() ? "null" : j.is_boolean() ? "boolean" : j.is_number() ? "number" : "string";
}

// Where two documents first differ ("" when they do not): a key only one has, or a value.
std::string FirstDifference(const nlohmann::json& a, const nlohmann::json& b, const std::string& path = "$") {
  if (a.is_object() && b.is_object()) {
    for (const auto& [key, value] : a.items()) {
      if (!b.contains(key)) return path + "." + key + " only in the first";
      if (std::string d = FirstDifference(value, b[key], path + "." + key); !d.empty()) return d;
    }
    for (const auto& [key, value] : b.items())
      if (!a.contains(key)) return path + "." + key + " only in the second";
    return "";
  }
  if (a.is_array() && b.is_array()) {
    if (a.size() != b.size())
      return path + ": " + std::to_string(a.size()) + " and " + std::to_string(b.size()) + " items";
    for (size_t i = 0; i < a.size(); ++i)
      if (std::string d = FirstDifference(a[i], b[i], path + "[" + std::to_string(i) + "]"); !d.empty())
        return d;
    return "";
  }
  return a == b ? "" : path + ": " + a.dump().substr(0, 80) + " and " + b.dump().substr(0, 80);
}

// Issue 26: one calibration, one schema. `solve --json` of a file, the stored calibration over REST (the
// finish and its repeat, the latest, its version, the versions list) and `get --json` have the same keys and
// the same shapes (a matrix 3 rows of 3 everywhere); the stored one adds only who stored it, the artefacts
// and the history, which an offline solve does not have.
TEST(ServerCommands, OneCalibrationHasTheSameKeysAndShapesInEveryAnswer) {
  ServerProcess server({.db = (TestTempDir() / "one-schema.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 11, "UNIT-ONE");
  const std::string file = (TestTempDir() / "one-schema.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  ASSERT_EQ(RunCli("solve " + file + " --json", &out), 0) << out;
  const nlohmann::json solved = nlohmann::json::parse(out.substr(out.find('{')));
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --json", &out), 0) << out;
  const nlohmann::json streamed = nlohmann::json::parse(out.substr(out.find('{')));
  ASSERT_EQ(RunCli("get UNIT-ONE --json --server " + server.grpc_address(), &out), 0) << out;
  const nlohmann::json got = nlohmann::json::parse(out.substr(out.find('{')));

  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(30, 0);
  const auto body = [&](const std::string& path, bool post = false) {
    auto res = post ? http.Post(path, "", "application/json") : http.Get(path);
    EXPECT_TRUE(res && res->status == 200) << path << ": " << (res ? res->body : "no answer");
    return res ? nlohmann::json::parse(res->body, nullptr, false) : nlohmann::json();
  };
  const nlohmann::json latest = body("/v1/calibrations/UNIT-ONE");
  const nlohmann::json version = body("/v1/calibrations/UNIT-ONE/versions/1");
  const nlohmann::json list = body("/v1/calibrations/UNIT-ONE/versions");
  const std::string session_id = latest.value("session_id", "");
  const nlohmann::json finished = body("/v1/sessions/" + session_id + ":finish", true);  // a repeat
  ASSERT_EQ(list["calibrations"].size(), 1u);

  const nlohmann::json shape = ShapeOf(latest);
  EXPECT_EQ(FirstDifference(ShapeOf(version), shape), "");
  // The versions list leaves out the per-epoch parts (GetCalibration has them), and only them.
  nlohmann::json listed = latest;
  for (const char* key : {"artefacts", "history"}) {
    EXPECT_TRUE(listed.contains(key)) << key;
    listed.erase(key);
  }
  EXPECT_EQ(FirstDifference(ShapeOf(list["calibrations"][0]), ShapeOf(listed)), "");
  EXPECT_EQ(FirstDifference(ShapeOf(finished), shape), "");
  EXPECT_EQ(FirstDifference(ShapeOf(streamed), shape), "");
  EXPECT_EQ(FirstDifference(ShapeOf(got), shape), "");
  EXPECT_EQ(FirstDifference(version, latest), "");  // the same numbers too
  EXPECT_EQ(FirstDifference(list["calibrations"][0], listed), "");
  EXPECT_EQ(FirstDifference(finished, latest), "");
  EXPECT_EQ(FirstDifference(got, latest), "");
  // The offline solve: the same keys and shapes but for what only a stored calibration has, and the truth's
  // error that only a simulated file has (a key of solve --json since issue 6).
  nlohmann::json stored_only = shape;
  for (const char* key : {"stored_by", "artefacts", "history"}) {
    EXPECT_TRUE(stored_only.contains(key)) << key;
    stored_only.erase(key);
  }
  nlohmann::json offline = ShapeOf(solved);
  EXPECT_TRUE(offline.contains("truth_error_arcsec"));
  offline.erase("truth_error_arcsec");
  // The line's memory (SPEC §19) is the server's: offline the key is there, null.
  EXPECT_TRUE(solved.contains("type_check") && solved["type_check"].is_null());
  EXPECT_TRUE(latest["type_check"].is_object());
  offline.erase("type_check");
  stored_only.erase("type_check");
  EXPECT_EQ(FirstDifference(offline, stored_only), "");
  // Matrices are 3 rows of 3 in every one of them, vectors 3 numbers.
  for (const nlohmann::json* doc : {&solved, &latest, &list["calibrations"][0]}) {
    ASSERT_EQ((*doc)["P_beta_rad2"].size(), 3u);
    EXPECT_EQ((*doc)["P_beta_rad2"][2].size(), 3u);
    EXPECT_EQ((*doc)["beta_deg"].size(), 3u);
    EXPECT_EQ((*doc)["schema_version"], 3);
  }
  EXPECT_EQ(latest["version"], 1);
  EXPECT_EQ(solved["version"], 0);  // not stored
  // The stored β is the file's, solved offline, to the batch's tolerance (the file passes decimal text).
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(latest["beta_deg"][i].get<double>(), solved["beta_deg"][i].get<double>(), 1e-8);
}

TEST(ServerCommands, WatchCommandPrintsOneLinePerEventWhenPiped) {
  ServerProcess server({.db = (TestTempDir() / "watchcli.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 12, "UNIT-WATCHCLI");
  const std::string file = (TestTempDir() / "watchcli.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  // Open the session as `astrocal stream` will (same header from the file, same key), so the watcher finds
  // it.
  auto from_file = format::ReadSessionFile(file);
  ASSERT_TRUE(from_file.ok());
  Station read_back{*from_file, {}, Vector3d::Zero()};
  auto stub = server.Stub();
  OpenId(*stub, OpenRequest(read_back, cli::DefaultSessionKey(*from_file)));
  std::string watched;
  // Bounded: the watch ends with the session, or after 60 s whatever happens.
  std::thread watcher([&] {
    RunCli("watch --serial UNIT-WATCHCLI --server " + server.grpc_address(), &watched, "timeout 60 ");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  std::string out;
  const int streamed = RunCli("stream " + file + " --server " + server.grpc_address() + " --rate 2000", &out);
  watcher.join();
  ASSERT_EQ(streamed, 0) << out;
  EXPECT_NE(watched.find("holds=no"), std::string::npos) << watched.substr(0, 2000);
  EXPECT_NE(watched.find("holds=yes"), std::string::npos);
  EXPECT_NE(watched.find("state=CALIBRATED"), std::string::npos);
  EXPECT_NE(watched.find("beta_deg=["), std::string::npos);
  EXPECT_GT(std::count(watched.begin(), watched.end(), '\n'), 5);
}

TEST(ServerCommands, StreamReconnectsAndResumesWhenTheServerRestarts) {
  // A free port, fixed for both server lives.
  int port = 0;
  {
    const int fd = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT_EQ(bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
    socklen_t len = sizeof addr;
    getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
    port = ntohs(addr.sin_port);
    close(fd);
  }
  const std::string db = (TestTempDir() / "reconnect.db").string();
  const Station s = MakeStation(sim::Scenario::kPaper, 16, "UNIT-RECONNECT");
  Vector3d offline;
  const std::string file = WriteStationFile(s, "reconnect.jsonl.gz", &offline);
  ASSERT_FALSE(file.empty());
  auto first = std::make_unique<ServerProcess>(ServerOptions{.db = db, .grpc_port = port});
  ASSERT_TRUE(first->ok());
  std::string out;
  int code = -1;
  // 36 minutes at 600× real time: ≈ 3.6 s of streaming; the server dies after 1 s and is back 1 s later.
  std::thread station([&] {
    code = RunCli("stream " + file + " --server 127.0.0.1:" + std::to_string(port) + " --rate 600 --json",
                  &out, "timeout 90 ");
  });
  // The kill comes once the server has acknowledged a packet (however long the command takes to start: under
  // a sanitizer that is seconds), and 1 s later at the earliest.
  std::this_thread::sleep_for(std::chrono::seconds(1));
  for (int i = 0; i < 600; ++i) {
    grpc::ClientContext ctx;
    v1::ListSessionsResponse list;
    if (first->Stub()->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok() &&
        list.sessions_size() > 0 && list.sessions(0).last_acknowledged_sequence() > 0)
      break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  first->Stop(SIGKILL);
  std::this_thread::sleep_for(std::chrono::seconds(1));
  ServerProcess second({.db = db, .grpc_port = port});
  station.join();
  ASSERT_TRUE(second.ok());
  ASSERT_EQ(code, 0) << out;
  EXPECT_NE(out.find("resuming"), std::string::npos) << out.substr(0, 1000);
  EXPECT_LT((BetaRadOf(out.substr(out.find('{'))) - offline).cwiseAbs().maxCoeff(), 1e-12);
}

// Issue 15, part 3: several --server addresses. Here the nodes have databases of their own (SQLite), so a
// station that fails over opens its session anew on the next node and sends it all; the calibration is the
// same. (On one shared PostgreSQL database it resumes instead: the next test.)
TEST(ServerCommands, SeveralServersAreTriedInTurnAndAStationFailsOverWhenItsNodeDies) {
  const std::string nobody = "127.0.0.1:" + std::to_string(FreeLoopbackPort());
  auto a = std::make_unique<ServerProcess>(ServerOptions{.db = (TestTempDir() / "failover-a.db").string()});
  ServerProcess b({.db = (TestTempDir() / "failover-b.db").string()});
  ASSERT_TRUE(a->ok() && b.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 31, "UNIT-FAILOVER");
  Vector3d offline;
  const std::string file = WriteStationFile(s, "failover.jsonl", &offline);
  ASSERT_FALSE(file.empty());
  std::string out;
  // A node that nobody answers is passed over.
  ASSERT_EQ(RunCli("stream " + file + " --server " + nobody + "," + b.grpc_address() + " --json", &out), 0)
      << out;
  EXPECT_NE(out.find("connected to " + b.grpc_address()), std::string::npos) << out.substr(0, 2000);
  EXPECT_LT((BetaRadOf(out.substr(out.find('{'))) - offline).cwiseAbs().maxCoeff(), 1e-10);
  ASSERT_EQ(RunCli("get UNIT-FAILOVER --server " + nobody + "," + b.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-FAILOVER version 1"), std::string::npos) << out;
  // None answering: exit 4, naming each.
  const std::string also_nobody = "127.0.0.1:" + std::to_string(FreeLoopbackPort());
  EXPECT_EQ(RunCli("get UNIT-FAILOVER --connect-timeout-s 2 --server " + nobody + "," + also_nobody, &out),
            4);
  EXPECT_NE(out.find("none of the 2 servers could be reached"), std::string::npos) << out;
  EXPECT_NE(out.find(also_nobody), std::string::npos) << out;
  EXPECT_EQ(RunCli("get UNIT-FAILOVER --server " + nobody + ",," + b.grpc_address(), &out), 3);
  EXPECT_NE(out.find("is not HOST:PORT (several addresses are separated by commas)"), std::string::npos)
      << out;

  // Node A dies mid-stream: the station goes on with node B.
  int code = -1;
  std::thread station([&] {
    code = RunCli("stream " + file + " --session-key failover-2 --server " + a->grpc_address() + "," +
                      b.grpc_address() + " --rate 100 --json",
                  &out, "timeout 90 ");
  });
  WaitUntilAcknowledged(*a);
  a->Stop(SIGKILL);
  station.join();
  ASSERT_EQ(code, 0) << out;
  EXPECT_NE(out.find("connected to " + a->grpc_address()), std::string::npos) << out.substr(0, 2000);
  EXPECT_NE(out.find("connected to " + b.grpc_address()), std::string::npos) << out.substr(0, 2000);
  EXPECT_LT((BetaRadOf(out.substr(out.find('{'))) - offline).cwiseAbs().maxCoeff(), 1e-10);
  grpc::ClientContext ctx;
  v1::ListCalibrationsRequest req;
  req.set_serial("UNIT-FAILOVER");
  v1::ListCalibrationsResponse versions;
  ASSERT_TRUE(b.Stub()->ListCalibrations(&ctx, req, &versions).ok());
  EXPECT_EQ(versions.calibrations_size(), 2);  // the first stream's, and the failed-over one's
}

// Issue 15, parts 2 and 3: two nodes on one PostgreSQL database. Node A dies mid-stream; `astrocal stream
// --server A,B` goes on through B, which takes the session over and answers the last acknowledged packet: the
// station resumes the same session, and its calibration is the uninterrupted one.
TEST(ServerCommands, AStationResumesItsSessionThroughAnotherNodeOfTheSameDatabase) {
  std::string error;
  const std::string url = FreshPostgresDatabase("cli_failover", &error);
  ASSERT_FALSE(url.empty()) << error;
  auto a = std::make_unique<ServerProcess>(ServerOptions{.db = url});
  ServerProcess b({.db = url});
  ASSERT_TRUE(a->ok() && b.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 32, "UNIT-SHARED");
  Vector3d offline;
  const std::string file = WriteStationFile(s, "shared.jsonl", &offline);
  ASSERT_FALSE(file.empty());
  int code = -1;
  std::string out;
  std::thread station([&] {
    code = RunCli(
        "stream " + file + " --server " + a->grpc_address() + "," + b.grpc_address() + " --rate 100 --json",
        &out, "timeout 90 ");
  });
  WaitUntilAcknowledged(*a);
  a->Stop(SIGKILL);
  station.join();
  ASSERT_EQ(code, 0) << out;
  EXPECT_NE(out.find("connected to " + b.grpc_address()), std::string::npos) << out.substr(0, 2000);
  EXPECT_NE(out.find("resuming session"), std::string::npos) << out.substr(0, 2000);
  EXPECT_LT((BetaRadOf(out.substr(out.find('{'))) - offline).cwiseAbs().maxCoeff(), 1e-10);
  EXPECT_EQ(nlohmann::json::parse(out.substr(out.find('{')))["version"], 1);  // one session, one version
  // The node that died comes back: the calibration is there, whichever node is asked.
  a = std::make_unique<ServerProcess>(ServerOptions{.db = url});
  ASSERT_TRUE(a->ok());
  ASSERT_EQ(RunCli("get UNIT-SHARED --server " + a->grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-SHARED version 1"), std::string::npos) << out;
}

// Issue 23, item 9: the slower of two identical streams (the same file, the same key, at once) found the
// session calibrated and exited 2; now both print the one calibration. Twice: both as fast as the server
// acknowledges (they send the same packets side by side and both finish), then one at 150× real time (≈ 4 s)
// beside a fast one (the session is calibrated under the slow one's stream, which then prints it).
TEST(ServerCommands, TwoStreamsOfOneFileAtOnceBothPrintTheSameCalibration) {
  ServerProcess server({.db = (TestTempDir() / "twice.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 33, "UNIT-TWICE");
  Vector3d offline;
  const std::string file = WriteStationFile(s, "twice.jsonl", &offline);
  ASSERT_FALSE(file.empty());
  const std::pair<std::string, std::string> rounds[] = {{"", ""}, {" --rate 150", ""}};
  for (int round = 1; round <= 2; ++round) {
    // Named copies, not a structured binding: clang 14 (the asan preset) does not let a lambda capture one.
    const std::string pace_0 = rounds[round - 1].first, pace_1 = rounds[round - 1].second;
    const std::string args = "stream " + file + " --session-key twice-" + std::to_string(round) +
                             " --server " + server.grpc_address() + " --json";
    std::string out[2];
    int code[2] = {-1, -1};
    {
      std::jthread first([&] { code[0] = RunCli(args + pace_0, &out[0], "timeout 90 "); });
      std::jthread second([&] { code[1] = RunCli(args + pace_1, &out[1], "timeout 90 "); });
    }
    for (int i = 0; i < 2; ++i) {
      ASSERT_EQ(code[i], 0) << "round " << round << ", stream " << i << ":\n" << out[i].substr(0, 3000);
      const std::string doc = out[i].substr(out[i].find('{'));
      EXPECT_EQ(nlohmann::json::parse(doc)["version"], round) << "one session per key, one version each";
      EXPECT_LT((BetaRadOf(doc) - offline).cwiseAbs().maxCoeff(), 1e-12);
    }
    if (round == 2) {  // the slow one: calibrated under its stream (or before its open), it prints that
      EXPECT_NE(out[0].find("is calibrated already (version 2 of UNIT-TWICE)"), std::string::npos)
          << out[0].substr(0, 3000);
    }
  }
  grpc::ClientContext ctx;
  v1::ListCalibrationsRequest req;
  req.set_serial("UNIT-TWICE");
  v1::ListCalibrationsResponse versions;
  ASSERT_TRUE(server.Stub()->ListCalibrations(&ctx, req, &versions).ok());
  EXPECT_EQ(versions.calibrations_size(), 2) << "one version per session, not one per stream";
}

// Issue 23, item 9: a server whose disk fills mid-stream (a file size limit, as far as it knows) refuses with
// STORAGE_UNAVAILABLE; `astrocal stream` says so in the server's words and exits 7, not 4 "cannot be
// reached". What was acknowledged stays stored: the session is open at the last acknowledgement the stream
// reported. (Room again and the stream resuming is ground_moves_test's: raising the hard file size limit of a
// running server needs CAP_SYS_RESOURCE.)
TEST(ServerCommands, StreamExitsSevenWithTheServersWordsWhenItsDiskIsFull) {
  ServerProcess server({.db = (TestTempDir() / "disk-full.db").string(), .file_size_limit_bytes = 1l << 20});
  ASSERT_TRUE(server.ok()) << server.Log();
  const Station s = MakeStation(sim::Scenario::kShort, 34, "UNIT-DISKFULL");
  const std::string file = (TestTempDir() / "disk-full.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  EXPECT_EQ(
      RunCli("stream " + file + " --server " + server.grpc_address() + " --retries 1", &out, "timeout 120 "),
      7)
      << out.substr(0, 4000);
  // The server's words: "packet N could not be stored (SQL failed (COMMIT): …); it is not acknowledged: send
  // it again".
  const size_t refused = out.find("could not be stored");
  EXPECT_NE(refused, std::string::npos) << out.substr(0, 4000);
  EXPECT_NE(out.find("send it again", refused), std::string::npos) << out.substr(0, 4000);
  for (const char* transport : {"cannot reach", "cannot be reached", "connection lost"})
    EXPECT_EQ(out.find(transport), std::string::npos) << transport << "\n" << out.substr(0, 4000);
  const size_t after = out.rfind("(after packet ");
  ASSERT_NE(after, std::string::npos) << out.substr(0, 4000);
  const int64_t reported = std::stoll(out.substr(after + 14));
  grpc::ClientContext ctx;
  v1::ListSessionsResponse list;
  ASSERT_TRUE(server.Stub()->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok());
  ASSERT_EQ(list.sessions_size(), 1);
  EXPECT_EQ(list.sessions(0).state(), v1::OPEN);
  EXPECT_EQ(list.sessions(0).last_acknowledged_sequence(), reported);
  EXPECT_GT(reported, 0);
}

// Issue 23, item 9: the server killed mid-stream and back on the same database and ports 8 s later; a stream
// with the default --retries (back-off 0.2 s doubling to 5 s, 12 attempts without progress) rides it out and
// its calibration is the uninterrupted one.
TEST(ServerCommands, TheDefaultRetriesRideOutAServerKilledAndBackEightSecondsLater) {
  const int grpc_port = FreeLoopbackPort(), http_port = FreeLoopbackPort();
  ASSERT_TRUE(grpc_port > 0 && http_port > 0 && grpc_port != http_port);
  const ServerOptions options{
      .db = (TestTempDir() / "killed.db").string(), .grpc_port = grpc_port, .http_port = http_port};
  const Station s = MakeStation(sim::Scenario::kShort, 35, "UNIT-KILLED");
  Vector3d offline;
  const std::string file = WriteStationFile(s, "killed.jsonl", &offline);
  ASSERT_FALSE(file.empty());
  auto first = std::make_unique<ServerProcess>(options);
  ASSERT_TRUE(first->ok()) << first->Log();
  std::string out;
  int code = -1;
  // ≈ 10 minutes at 400× real time: ≈ 1.5 s of streaming, cut after its first acknowledgement by the 8 s
  // outage.
  std::jthread station([&] {
    code =
        RunCli("stream " + file + " --server 127.0.0.1:" + std::to_string(grpc_port) + " --rate 400 --json",
               &out, "timeout 90 ");
  });
  WaitUntilAcknowledged(*first);
  first->Stop(SIGKILL);
  std::this_thread::sleep_for(std::chrono::seconds(8));
  ServerProcess second(options);
  ASSERT_TRUE(second.ok()) << second.Log();
  station.join();
  ASSERT_EQ(code, 0) << out.substr(0, 4000);
  EXPECT_NE(out.find("resuming session"), std::string::npos) << out.substr(0, 4000);
  EXPECT_LT((BetaRadOf(out.substr(out.find('{'))) - offline).cwiseAbs().maxCoeff(), 1e-12);
  v1::Calibration stored;
  ASSERT_TRUE(GetCalibration(*second.Stub(), "UNIT-KILLED", 0, &stored).ok());
  EXPECT_EQ(stored.version(), 1);
  EXPECT_LT((BetaRadOf(stored.calibration_json()) - offline).cwiseAbs().maxCoeff(), 1e-12);
}

// Issue 23, item 9: a frozen server (SIGSTOP: its connections stay open, nothing answers) mid-stream. The
// acknowledgement deadline notices, the stream tries again --retries times (each connect given 1 s, which a
// frozen server does not complete) and exits 4. (Going on through another node is the cluster tests'.)
TEST(ServerCommands, AFrozenServerIsNoticedByTheAcknowledgementDeadline) {
  ServerProcess server({.db = (TestTempDir() / "frozen.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 36, "UNIT-FROZEN");
  const std::string file = (TestTempDir() / "frozen.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  int code = -1;
  std::jthread station([&] {
    code = RunCli("stream " + file + " --server " + server.grpc_address() +
                      " --rate 100 --ack-timeout-s 1 --retries 2 --connect-timeout-s 1",
                  &out, "timeout 90 ");
  });
  WaitUntilAcknowledged(server);
  ASSERT_EQ(kill(server.pid(), SIGSTOP), 0);
  const auto frozen = std::chrono::steady_clock::now();
  station.join();
  const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - frozen).count();
  ASSERT_EQ(kill(server.pid(), SIGCONT), 0);
  RecordProperty("exit_after_freeze_ms", static_cast<int>(took_s * 1000));
  EXPECT_EQ(code, 4) << out.substr(0, 4000);
  EXPECT_NE(out.find("no acknowledgement"), std::string::npos) << out.substr(0, 4000);
  EXPECT_NE(out.find("--ack-timeout-s"), std::string::npos) << out.substr(0, 4000);
  EXPECT_EQ(server.Stop(SIGTERM), 0) << server.Log();
}

}  // namespace
}  // namespace astrocal::testing
