// Several nodes on one PostgreSQL database when the ground moves (issue 23): a node frozen by SIGSTOP
// mid-stream (its connections alive, its advisory lock held: only its lease's deadline can free its
// sessions), the sessions' list seen from every node, and a password that is never shown.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <filesystem>
#include <fstream>
#include <future>
#include <nlohmann/json.hpp>
#include <pqxx/pqxx>
#include <set>
#include <thread>

#include "astrocal/format/session_file.h"
#include "model_sessions.h"
#include "postgres_cluster.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

std::string LeaseConfig(const std::string& name, double lease_s) {
  const std::string path = (TestTempDir() / (name + ".json")).string();
  std::ofstream(path) << fmt::format(R"({{"cluster": {{"lease_s": {}}}}})", lease_s);
  return path;
}

int64_t LastAcknowledged(ServerProcess& node, const std::string& id) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  v1::GetSessionRequest get;
  get.set_session_id(id);
  v1::Progress p;
  return node.Stub()->GetSession(&ctx, get, &p).ok() ? p.last_acknowledged_sequence() : -1;
}

// The tester's case: node A is stopped (SIGSTOP) while a station streams through it. The station notices
// (no acknowledgement within --ack-timeout-s), goes on through B once A's lease has expired, and the unit is
// calibrated bit for bit as if nothing had happened; A, woken, takes nothing back and acknowledges nothing.
TEST(ClusterGround, AFrozenNodesStationsMoveOnOnceItsLeaseExpiresAndNothingIsLostOrDoubled) {
  std::string error;
  const std::string url = FreshPostgresDatabase("cluster_frozen", &error);
  ASSERT_FALSE(url.empty()) << error;
  const std::string config = LeaseConfig("frozen", 2.0);
  ServerProcess a({.db = url, .config = config});
  ServerProcess b({.db = url, .config = config});
  ASSERT_TRUE(a.ok() && b.ok()) << a.Log() << b.Log();
  const Station s = MakeStation(sim::Scenario::kShort, 21, "UNIT-FROZEN", 1000);
  const std::string file = (TestTempDir() / "frozen.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  // About 10 s of station time at 60× real time (the short schedule is ≈ 10 min).
  auto stream = std::async(std::launch::async, [&] {
    std::string out;
    const int code = RunCli(fmt::format("stream {} --session-key frozen-1 --server {},{} --rate 60 "
                                        "--ack-timeout-s 1 --connect-timeout-s 2 --json",
                                        file, a.grpc_address(), b.grpc_address()),
                            &out, "timeout 180 ");
    return std::make_pair(code, out);
  });
  // Once A has acknowledged a few packets, it freezes.
  std::string id;
  for (int i = 0; i < 400 && id.empty(); ++i) {
    grpc::ClientContext ctx;
    v1::ListSessionsResponse list;
    if (b.Stub()->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok() && list.sessions_size() == 1 &&
        list.sessions(0).last_acknowledged_sequence() >= 5)
      id = list.sessions(0).session_id();
    else
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_FALSE(id.empty()) << "the station never got going";
  ASSERT_EQ(kill(a.pid(), SIGSTOP), 0);
  const auto frozen = std::chrono::steady_clock::now();
  const int64_t frozen_at = LastAcknowledged(b, id);
  // B takes over once A's lease (2 s) has expired: the station's next acknowledgement comes from B.
  int64_t moved = frozen_at;
  for (int i = 0; i < 600 && moved <= frozen_at + 1; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    moved = LastAcknowledged(b, id);
  }
  fmt::print("frozen node: packet {} when A froze; the station went on through B {:.1f} s later\n", frozen_at,
             std::chrono::duration<double>(std::chrono::steady_clock::now() - frozen).count());
  const auto [code, out] = stream.get();
  ASSERT_EQ(kill(a.pid(), SIGCONT), 0);
  EXPECT_EQ(code, 0) << out;
  EXPECT_NE(out.find("no acknowledgement from " + a.grpc_address()), std::string::npos) << out;
  const size_t brace = out.find('{');
  ASSERT_NE(brace, std::string::npos) << out;
  const nlohmann::json cal = nlohmann::json::parse(out.substr(brace), nullptr, false);
  ASSERT_TRUE(cal.is_object()) << out;
  EXPECT_LT((BetaRadOf(cal.dump()) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
  // Every packet is stored once, in order, and the session was calibrated once (by B).
  pqxx::connection c(url);
  pqxx::read_transaction r(c);
  const pqxx::row stored =
      r.exec_params1("SELECT count(*), min(sequence), max(sequence) FROM packets WHERE session_id = $1", id);
  EXPECT_EQ(stored[0].as<int64_t>(), stored[2].as<int64_t>());
  EXPECT_EQ(stored[1].as<int64_t>(), 1);
  EXPECT_GT(stored[2].as<int64_t>(), frozen_at);
  EXPECT_EQ(r.exec_params1("SELECT count(*) FROM calibrations WHERE session_id = $1", id)[0].as<int>(), 1);
  // A wakes: its lease is renewed (it serves again), and the session is B's finished one as stored.
  bool serving = false;
  for (int i = 0; i < 100 && !serving; ++i) {
    serving = HealthCheck(a.grpc_address(), "") == 1;
    if (!serving) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_TRUE(serving) << a.Log();
  grpc::ClientContext ctx;
  v1::GetSessionRequest get;
  get.set_session_id(id);
  v1::Progress seen;
  ASSERT_TRUE(a.Stub()->GetSession(&ctx, get, &seen).ok());
  EXPECT_EQ(seen.state(), v1::CALIBRATED);
}

// Every node lists every session, also those other nodes opened after it started (read from the database,
// page by page), with the live progress of its own.
TEST(ClusterGround, EveryNodeListsEverySessionWhereverItWasOpened) {
  std::string error;
  const std::string url = FreshPostgresDatabase("cluster_lists", &error);
  ASSERT_FALSE(url.empty()) << error;
  ServerProcess a({.db = url});
  ServerProcess b({.db = url});
  ASSERT_TRUE(a.ok() && b.ok());
  std::set<std::string> opened;
  for (int i = 0; i < 12; ++i) {
    ServerProcess& node = i % 2 == 0 ? a : b;
    const ScriptedSession s =
        MakeScriptedSession(fmt::format("LISTS-{}", i % 3), fmt::format("lists-{}", i), true, 100 + i);
    v1::OpenSessionRequest open;
    *open.mutable_header() = s.header;
    open.set_session_key(s.key);
    v1::OpenSessionResponse r;
    ASSERT_TRUE(OpenSession(*node.Stub(), open, &r).ok());
    int64_t acked = 0;
    ASSERT_TRUE(SendPackets(*node.Stub(), r.session_id(), s.packets, 0, 1 + i % 3, &acked).ok());
    opened.insert(r.session_id());
  }
  for (ServerProcess* node : {&a, &b}) {
    std::set<std::string> seen;
    v1::ListSessionsRequest req;
    req.set_page_size(5);
    for (int page = 0; page < 10; ++page) {
      grpc::ClientContext ctx;
      v1::ListSessionsResponse list;
      ASSERT_TRUE(node->Stub()->ListSessions(&ctx, req, &list).ok());
      for (const v1::Progress& p : list.sessions()) {
        EXPECT_TRUE(seen.insert(p.session_id()).second) << p.session_id() << " twice";
        EXPECT_EQ(p.state(), v1::OPEN);
        EXPECT_GE(p.last_acknowledged_sequence(), 1);
      }
      if (list.next_page_token().empty()) break;
      req.set_page_token(list.next_page_token());
    }
    EXPECT_EQ(seen, opened);
    v1::ListSessionsRequest unit;
    unit.set_serial("LISTS-1");
    grpc::ClientContext ctx;
    v1::ListSessionsResponse list;
    ASSERT_TRUE(node->Stub()->ListSessions(&ctx, unit, &list).ok());
    EXPECT_EQ(list.sessions_size(), 4);
  }
}

// The database's password is never printed: not on the "listening" line, not in the log, not in /healthz.
TEST(ClusterGround, ThePasswordOfTheDatabaseIsOnNoLine) {
  std::string error;
  const std::string url = FreshPostgresDatabase("cluster_password", &error);
  ASSERT_FALSE(url.empty()) << error;
  // The tests' cluster trusts its user; a password in the URL is taken and not needed.
  const std::string with_password = std::string(url).insert(url.find('@'), ":secret-word");
  ServerProcess node({.db = with_password, .log_level = "debug"});
  ASSERT_TRUE(node.ok()) << node.Log();
  EXPECT_EQ(node.listening_line().find("secret-word"), std::string::npos) << node.listening_line();
  EXPECT_NE(node.listening_line().find(":***@"), std::string::npos) << node.listening_line();
  std::string out;
  EXPECT_EQ(RunCli(fmt::format("list --server {}", node.grpc_address()), &out), 0) << out;
  node.Stop(SIGTERM);
  const std::string log = node.Log();
  EXPECT_EQ(log.find("secret-word"), std::string::npos) << log;
  EXPECT_NE(log.find(":***@"), std::string::npos) << log;
  // A server that cannot reach its database says where, without the password.
  ServerProcess refused({.db = "postgresql://astrocal:secret-word@127.0.0.1:1/nowhere"});
  EXPECT_EQ(refused.WaitForExit(), 3);
  EXPECT_EQ(refused.Log().find("secret-word"), std::string::npos) << refused.Log();
}

}  // namespace
}  // namespace astrocal::testing
