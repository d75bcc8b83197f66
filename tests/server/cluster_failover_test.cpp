// Several nodes on one PostgreSQL database (issue 15, part 4): three astrocal-servers share a database of the
// test's own cluster; stations stream through them; one node is killed with SIGKILL mid-stream and its
// stations fail over to the others, which take the sessions over from the stored packets. Then the killed
// node is started again while the others hold its old sessions, and must leave them alone. Afterwards:
// every acknowledged packet is stored with the content sent, no packet was acknowledged twice, every
// calibration is bit for bit the core's solve of the uninterrupted session, and the versions of each unit
// are 1, 2, … although different nodes stored them.
#include <fmt/format.h>
#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <atomic>
#include <fstream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <pqxx/pqxx>
#include <set>
#include <thread>

#include "model_sessions.h"
#include "postgres_cluster.h"
#include "server_process.h"
#include "service_client.h"
#include "storage.h"

namespace astrocal::testing {
namespace {

using nlohmann::json;
constexpr int kNodes = 3;
constexpr int kStations = 6;

// What one station saw.
struct Streamed {
  std::string key, id, serial;
  size_t script = 0;
  std::map<int64_t, int> acked_by;  // sequence → the node that acknowledged it
  std::set<int> nodes;              // the nodes it streamed through
  int64_t highest_ack = 0;
  std::optional<json> calibration;
  std::vector<std::string> problems;
};

class Cluster {
 public:
  explicit Cluster(const std::string& url) {
    options_.db = url;
    for (int i = 0; i < kNodes; ++i) {
      ports_[i] = FreeLoopbackPort();
      Start(i);
    }
  }
  bool Start(int i) {
    ServerOptions o = options_;
    o.grpc_port = ports_[i];
    for (int attempt = 0; attempt < 20; ++attempt) {
      auto node = std::make_shared<ServerProcess>(o);
      if (node->ok()) {
        std::lock_guard<std::mutex> lock(mutex_);
        nodes_[i] = node;
        return true;
      }
      last_log_ = node->Log();
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return false;
  }
  void Kill(int i) {
    std::shared_ptr<ServerProcess> node;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      node = std::move(nodes_[i]);
    }
    if (node) node->Stop(SIGKILL);
  }
  std::string Address(int i) const { return fmt::format("127.0.0.1:{}", ports_[i]); }
  std::shared_ptr<ServerProcess> Node(int i) {
    std::lock_guard<std::mutex> lock(mutex_);
    return nodes_[i];
  }
  std::string last_log_;

 private:
  ServerOptions options_;
  int ports_[kNodes] = {};
  std::mutex mutex_;
  std::shared_ptr<ServerProcess> nodes_[kNodes];
};

// A station as `astrocal stream --server A,B,C` does it: its home node first; when a node cannot be reached
// or cannot serve the session (UNAVAILABLE), the next; OpenSession with its key resumes after what is stored.
// With a Hold, the station stops before packet `after` + 1 (saying so) until it is released.
struct Hold {
  int64_t after = 0;
  std::atomic<bool> reached{false}, released{false};
};

void StreamThrough(Cluster& cluster, const ScriptedSession& script, int home, Streamed& s,
                   Hold* hold = nullptr) {
  int node = home;
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::minutes(2);
  while (std::chrono::steady_clock::now() < give_up) {
    auto stub = v1::CalibrationService::NewStub(
        grpc::CreateChannel(cluster.Address(node), grpc::InsecureChannelCredentials()));
    const auto next_node = [&] {
      node = (node + 1) % kNodes;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    };
    v1::OpenSessionRequest open;
    *open.mutable_header() = script.header;
    open.set_session_key(s.key);
    v1::OpenSessionResponse opened;
    grpc::Status st = OpenSession(*stub, open, &opened);
    if (!st.ok()) {
      if (st.error_code() != grpc::StatusCode::UNAVAILABLE)
        s.problems.push_back(fmt::format("OpenSession through node {}: {}", node, st.error_message()));
      next_node();
      continue;
    }
    if (!s.id.empty() && opened.session_id() != s.id)
      s.problems.push_back(fmt::format("reopened as {} instead of {}", opened.session_id(), s.id));
    s.id = opened.session_id();
    if (opened.last_acknowledged_sequence() < s.highest_ack)
      s.problems.push_back(fmt::format("acknowledged {} was lost: node {} resumes after {}", s.highest_ack,
                                       node, opened.last_acknowledged_sequence()));
    s.nodes.insert(node);
    int64_t acked = opened.last_acknowledged_sequence();
    // A node killed after storing a packet but before its answer left: the station never saw that
    // acknowledgement, and the open tells it instead. Those packets are acknowledged here, once (all earlier
    // ones are at most highest_ack, and an open below it was reported above).
    for (int64_t seq = s.highest_ack + 1; seq <= acked; ++seq) s.acked_by.emplace(seq, node);
    s.highest_ack = std::max(s.highest_ack, acked);
    const auto total = static_cast<int64_t>(script.packets.size());
    if (opened.state() == v1::OPEN && acked < total) {
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
      auto stream = stub->Ingest(&ctx);
      v1::IngestResponse ack;
      for (int64_t i = acked; i < total; ++i) {
        if (hold && i == hold->after) {
          hold->reached = true;
          while (!hold->released) std::this_thread::sleep_for(std::chrono::milliseconds(5));
        }
        v1::IngestRequest p = script.packets[static_cast<size_t>(i)];
        p.set_session_id(s.id);
        if (!stream->Write(p) || !stream->Read(&ack)) break;
        acked = ack.acknowledged_sequence();
        if (acked != i + 1) s.problems.push_back(fmt::format("packet {} acknowledged as {}", i + 1, acked));
        if (!s.acked_by.emplace(acked, node).second)
          s.problems.push_back(fmt::format("packet {} acknowledged by node {} and again by node {}", acked,
                                           s.acked_by[acked], node));
        s.highest_ack = std::max(s.highest_ack, acked);
        std::this_thread::sleep_for(std::chrono::milliseconds(40));  // a station's pace
      }
      stream->WritesDone();
      st = stream->Finish();
      if (!st.ok() && st.error_code() != grpc::StatusCode::UNAVAILABLE &&
          st.error_code() != grpc::StatusCode::CANCELLED)
        s.problems.push_back(fmt::format("Ingest through node {}: {}", node, st.error_message()));
      if (acked < total) {  // the node went away, or lost the session: the next one
        next_node();
        continue;
      }
    }
    v1::Calibration cal;
    st = Finish(*stub, s.id, &cal);
    if (st.ok()) {
      s.calibration = json::parse(cal.calibration_json(), nullptr, false);
      return;
    }
    if (st.error_code() != grpc::StatusCode::UNAVAILABLE)
      s.problems.push_back(fmt::format("Finish through node {}: {}", node, st.error_message()));
    next_node();
  }
  s.problems.push_back("gave up after 2 minutes");
}

TEST(ClusterFailover, ANodeKilledMidStreamLosesNothingAndItsStationsGoOnThroughTheOthers) {
  std::string error;
  const std::string url = FreshPostgresDatabase("cluster_failover", &error);
  ASSERT_FALSE(url.empty()) << error;
  // Stations 0 and 3 calibrate one unit (versions across nodes), the others a unit each.
  std::vector<ScriptedSession> scripts;
  for (int i = 0; i < kStations; ++i)
    scripts.push_back(MakeScriptedSession(fmt::format("CLUSTER-{}", i % 3 == 0 ? 0 : i),
                                          fmt::format("cluster-{}", i), true, static_cast<unsigned>(60 + i),
                                          1000, 300.0));
  Cluster cluster(url);
  for (int i = 0; i < kNodes; ++i) ASSERT_TRUE(cluster.Node(i)) << cluster.last_log_;

  std::vector<Streamed> results(kStations);
  Hold hold;
  hold.after = 8;
  std::vector<std::thread> stations;
  for (int i = 0; i < kStations; ++i) {
    results[static_cast<size_t>(i)].key = scripts[static_cast<size_t>(i)].key;
    results[static_cast<size_t>(i)].serial = scripts[static_cast<size_t>(i)].serial;
    results[static_cast<size_t>(i)].script = static_cast<size_t>(i);
    // Station 1 streams through node 1 and waits after packet 8 until the restarted node 0 has been checked.
    stations.emplace_back([&, i] {
      StreamThrough(cluster, scripts[static_cast<size_t>(i)], i % kNodes, results[static_cast<size_t>(i)],
                    i == 1 ? &hold : nullptr);
    });
  }
  // Node 0 dies once each of its stations (0 and 3) has been acknowledged a few packets.
  const auto latest = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  const auto both_fed = [&] {  // node 0 is the home of stations 0 and 3 only
    auto stub = cluster.Node(0)->Stub();
    grpc::ClientContext ctx;
    v1::ListSessionsResponse list;
    if (!stub->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok() || list.sessions_size() < 2)
      return false;
    for (const auto& p : list.sessions())
      if (p.last_acknowledged_sequence() < 4) return false;
    return true;
  };
  while (!both_fed() && std::chrono::steady_clock::now() < latest)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  cluster.Kill(0);

  // Node 0 again, while node 1 holds station 1's session (held at packet 8): it shows the session but
  // neither opens nor feeds it.
  while (!hold.reached && std::chrono::steady_clock::now() < latest)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  ASSERT_TRUE(hold.reached);
  ASSERT_TRUE(cluster.Start(0)) << cluster.last_log_;
  {
    auto stub = cluster.Node(0)->Stub();
    v1::OpenSessionRequest open;
    *open.mutable_header() = scripts[1].header;
    open.set_session_key(scripts[1].key);
    v1::OpenSessionResponse opened;
    const grpc::Status st = OpenSession(*stub, open, &opened);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::UNAVAILABLE) << st.error_message();
    EXPECT_EQ(st.error_message().rfind(server::kHeldElsewhere, 0), 0u) << st.error_message();
    int64_t acked = 0;
    const grpc::Status fed = SendPackets(*stub, results[1].id, scripts[1].packets, 8, 9, &acked);
    EXPECT_EQ(fed.error_code(), grpc::StatusCode::UNAVAILABLE) << fed.error_message();
    EXPECT_EQ(fed.error_message().rfind(server::kHeldElsewhere, 0), 0u) << fed.error_message();
    grpc::ClientContext ctx;
    v1::GetSessionRequest get;
    get.set_session_id(results[1].id);
    v1::Progress shown;
    ASSERT_TRUE(stub->GetSession(&ctx, get, &shown).ok());
    EXPECT_EQ(shown.state(), v1::OPEN);
    EXPECT_EQ(shown.last_acknowledged_sequence(), 8);
  }
  hold.released = true;
  for (auto& t : stations) t.join();

  Oracle oracle;
  std::map<std::string, std::vector<int>> versions_by_serial;
  int failed_over = 0;
  for (const Streamed& s : results) {
    SCOPED_TRACE(s.key);
    for (const std::string& p : s.problems) ADD_FAILURE() << p;
    ASSERT_TRUE(s.calibration && s.calibration->is_object());
    const ScriptedSession& script = scripts[s.script];
    EXPECT_EQ(s.acked_by.size(), script.packets.size());  // each packet acknowledged once, by one node
    failed_over += s.nodes.size() > 1 ? 1 : 0;
    const PrefixResult& truth = oracle.At(scripts, s.script, static_cast<int64_t>(script.packets.size()));
    ASSERT_TRUE(truth.calibration);
    const json& doc = *s.calibration;
    EXPECT_EQ(BitsDiffer(doc, *truth.calibration), "");
    versions_by_serial[s.serial].push_back(doc["version"].get<int>());
  }
  // Stations 0 and 3 were on node 0 when it died.
  EXPECT_GT(results[0].nodes.size(), 1u);
  EXPECT_GT(results[3].nodes.size(), 1u);
  for (auto& [serial, versions] : versions_by_serial) {
    std::sort(versions.begin(), versions.end());
    for (size_t i = 0; i < versions.size(); ++i) EXPECT_EQ(versions[i], static_cast<int>(i) + 1) << serial;
  }
  EXPECT_EQ(versions_by_serial["CLUSTER-0"].size(), 2u);

  // The database itself.
  pqxx::connection c(url);
  pqxx::read_transaction r(c);
  int64_t packets_checked = 0;
  for (const Streamed& s : results) {
    int64_t expected = 1;
    for (const pqxx::row& row : r.exec_params(
             "SELECT sequence, payload FROM packets WHERE session_id = $1 ORDER BY sequence", s.id)) {
      EXPECT_EQ(row[0].as<int64_t>(), expected) << s.key;
      v1::IngestRequest stored;
      ASSERT_TRUE(stored.ParseFromString(pqxx::binarystring(row[1]).str()));
      v1::IngestRequest sent = scripts[s.script].packets[static_cast<size_t>(expected - 1)];
      sent.clear_session_id();
      EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(stored, sent))
          << s.key << " packet " << expected;
      ++expected;
      ++packets_checked;
    }
    EXPECT_EQ(expected - 1, static_cast<int64_t>(scripts[s.script].packets.size())) << s.key;
    EXPECT_EQ(r.exec_params1("SELECT count(*) FROM calibrations WHERE session_id = $1", s.id)[0].as<int>(), 1)
        << s.key;
  }
  fmt::print(
      "cluster failover: {} nodes, {} stations, {} failed over from the killed node, {} stored packets "
      "compared\n",
      kNodes, kStations, failed_over, packets_checked);
}

// The pool of a node (db_connections, --db-connections): checked at start, and the node never has more
// connections to the database than it and its lease.
TEST(ClusterFailover, ANodesConnectionsAreItsPoolAndItsLease) {
  std::string error;
  const std::string url = FreshPostgresDatabase("cluster_pool", &error);
  ASSERT_FALSE(url.empty()) << error;
  for (const char* wrong : {"0", "65"}) {
    ServerProcess refused({.db = url, .extra_args = {"--db-connections", wrong}});
    EXPECT_FALSE(refused.ok());
    EXPECT_EQ(refused.WaitForExit(), 3);
    EXPECT_NE(refused.Log().find("db_connections (--db-connections) must be in [1, 64]"), std::string::npos)
        << refused.Log();
  }
  ServerProcess node({.db = url, .extra_args = {"--db-connections", "2"}});
  ASSERT_TRUE(node.ok()) << node.Log();
  std::vector<ScriptedSession> scripts;
  for (int i = 0; i < 4; ++i)
    scripts.push_back(MakeScriptedSession(fmt::format("POOL-{}", i), fmt::format("pool-{}", i), true,
                                          static_cast<unsigned>(80 + i), 2000, 200.0));
  std::vector<std::thread> stations;
  std::vector<int> calibrated(scripts.size(), 0);
  for (size_t i = 0; i < scripts.size(); ++i)
    stations.emplace_back([&, i] {
      auto stub = node.Stub();
      v1::OpenSessionRequest open;
      *open.mutable_header() = scripts[i].header;
      open.set_session_key(scripts[i].key);
      v1::OpenSessionResponse opened;
      int64_t acked = 0;
      v1::Calibration cal;
      if (OpenSession(*stub, open, &opened).ok() &&
          SendPackets(*stub, opened.session_id(), scripts[i].packets, 0, scripts[i].packets.size(), &acked)
              .ok() &&
          Finish(*stub, opened.session_id(), &cal).ok())
        calibrated[i] = 1;
    });
  int most = 0;
  pqxx::connection c(url);
  for (int k = 0; k < 50; ++k) {
    pqxx::nontransaction n(c);
    // The test's own connection is not the node's.
    most = std::max(most, n.exec("SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
                                 "AND pid <> pg_backend_pid()")[0][0]
                              .as<int>());
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  for (auto& t : stations) t.join();
  EXPECT_EQ(std::count(calibrated.begin(), calibrated.end(), 1), 4);
  EXPECT_LE(most, 3);  // two of the pool, one for the lease
  EXPECT_GE(most, 2);
}

// A node dies with a session open and its station never comes back: another node abandons the session once it
// has been idle for limits.abandon_after_s, as the dead node would have; the station may still open it again.
TEST(ClusterFailover, ASessionWhoseNodeDiedAndWhoseStationNeverCameBackIsAbandonedByAnother) {
  std::string error;
  const std::string url = FreshPostgresDatabase("cluster_orphan", &error);
  ASSERT_FALSE(url.empty()) << error;
  const std::string config = (TestTempDir() / "orphan.json").string();
  {
    std::ofstream out(config);
    out << R"({"limits": {"abandon_after_s": 1}})";
  }
  auto a = std::make_unique<ServerProcess>(ServerOptions{.db = url});
  ServerProcess b({.db = url, .config = config});
  ASSERT_TRUE(a->ok() && b.ok());
  const ScriptedSession script = MakeScriptedSession("ORPHAN-1", "orphan-1", true, 90, 2000, 200.0);
  v1::OpenSessionRequest open;
  *open.mutable_header() = script.header;
  open.set_session_key(script.key);
  v1::OpenSessionResponse opened;
  ASSERT_TRUE(OpenSession(*a->Stub(), open, &opened).ok());
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*a->Stub(), opened.session_id(), script.packets, 0, 2, &acked).ok());
  a->Stop(SIGKILL);
  v1::Progress shown;
  for (int i = 0; i < 300 && shown.state() != v1::ABANDONED; ++i) {  // ≤ 30 s
    grpc::ClientContext ctx;
    v1::GetSessionRequest get;
    get.set_session_id(opened.session_id());
    (void)b.Stub()->GetSession(&ctx, get, &shown);
    if (shown.state() != v1::ABANDONED) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_EQ(shown.state(), v1::ABANDONED);
  EXPECT_NE(shown.state_reason().find("is gone"), std::string::npos) << shown.state_reason();
  EXPECT_EQ(shown.last_acknowledged_sequence(), 2);
  // The station comes back: its session opens again where it stopped.
  v1::OpenSessionResponse again;
  ASSERT_TRUE(OpenSession(*b.Stub(), open, &again).ok());
  EXPECT_EQ(again.session_id(), opened.session_id());
  EXPECT_EQ(again.state(), v1::OPEN);
  EXPECT_EQ(again.last_acknowledged_sequence(), 2);
}

}  // namespace
}  // namespace astrocal::testing
