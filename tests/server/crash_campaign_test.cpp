// Crash campaign (issue 10): stations stream sessions while the server is killed with SIGKILL at random
// moments and restarted on the same database and ports; the stations reconnect and resume from the server's
// last acknowledgement. Afterwards: every acknowledged packet is stored with its content, the database passes
// PRAGMA integrity_check, each session has exactly one calibration, versions per unit are 1, 2, …, and every
// calibration is bit for bit the core's solve of the uninterrupted session.
//
//   crash_campaign_test [--kills N] [--seed N]      (CI: 20 kills; the long form: --kills 100)
#include <fmt/format.h>
#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>

#include <atomic>
#include <filesystem>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <set>
#include <thread>

#include "model_sessions.h"
#include "sanitizer.h"
#include "server_process.h"
#include "service_client.h"
#include "test_flags.h"

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

struct Flags {
  int kills = FullOrUnderSanitizer(20, 8);  // ROBUSTNESS.md: fewer under a sanitizer
  uint64_t seed = 7;
} g_flags;

// What one station saw of one session.
struct Streamed {
  size_t script = 0;
  std::string key, id, serial;
  int64_t highest_ack = 0;
  int resumes = 0;
  std::optional<json> calibration;  // the document FinishSession answered
  std::vector<std::string> problems;
};

class Campaign {
 public:
  Campaign(std::vector<ScriptedSession> scripts, fs::path dir)
      : scripts_(std::move(scripts)), dir_(std::move(dir)) {
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    options_.db = (dir_ / "crash.db").string();
    options_.grpc_port = FreeLoopbackPort();
    options_.http_port = FreeLoopbackPort();
    address_ = fmt::format("127.0.0.1:{}", options_.grpc_port);
  }

  bool StartServer() {
    std::lock_guard<std::mutex> lock(server_mutex_);
    for (int attempt = 0; attempt < 20; ++attempt) {
      server_ = std::make_unique<ServerProcess>(options_);
      if (server_->ok()) return true;
      last_log_ = server_->Log();
      server_.reset();
      std::this_thread::sleep_for(std::chrono::milliseconds(50));  // the port may still be held a moment
    }
    return false;
  }
  void Kill(int signal) {
    std::lock_guard<std::mutex> lock(server_mutex_);
    if (server_) server_->Stop(signal);
    server_.reset();
  }

  // One station: sessions one after the other (cycling its scripts with new keys) until the campaign is over.
  void Station(int station, std::vector<size_t> scripts) {
    for (int round = 0;; ++round) {
      const size_t script = scripts[static_cast<size_t>(round) % scripts.size()];
      Streamed s;
      s.script = script;
      s.serial = scripts_[script].serial;
      s.key = fmt::format("crash-station{}-round{}", station, round);
      StreamOne(s);
      std::lock_guard<std::mutex> lock(results_mutex_);
      results_.push_back(std::move(s));
      if (kills_done_) return;
    }
  }

  void StreamOne(Streamed& s) {
    const ScriptedSession& script = scripts_[s.script];
    const auto give_up = std::chrono::steady_clock::now() + std::chrono::minutes(3);
    while (std::chrono::steady_clock::now() < give_up) {
      // A new channel each attempt, so no reconnect back-off stands between a restart and the station.
      auto stub =
          v1::CalibrationService::NewStub(grpc::CreateChannel(address_, grpc::InsecureChannelCredentials()));
      v1::OpenSessionRequest open;
      *open.mutable_header() = script.header;
      open.set_session_key(s.key);
      v1::OpenSessionResponse opened;
      grpc::Status st = OpenSession(*stub, open, &opened);
      if (!st.ok()) {
        if (st.error_code() != grpc::StatusCode::UNAVAILABLE)
          s.problems.push_back("OpenSession: " + st.error_message());
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
        continue;
      }
      if (!s.id.empty() && opened.session_id() != s.id)
        s.problems.push_back(fmt::format("reopened as {} instead of {}", opened.session_id(), s.id));
      s.id = opened.session_id();
      if (opened.last_acknowledged_sequence() < s.highest_ack)
        s.problems.push_back(fmt::format("acknowledged {} was lost: the server resumes after {}",
                                         s.highest_ack, opened.last_acknowledged_sequence()));
      ++s.resumes;
      int64_t acked = opened.last_acknowledged_sequence();
      if (opened.state() == v1::OPEN && acked < static_cast<int64_t>(script.packets.size())) {
        grpc::ClientContext ctx;
        ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
        auto stream = stub->Ingest(&ctx);
        v1::IngestResponse ack;
        for (size_t i = static_cast<size_t>(acked); i < script.packets.size(); ++i) {
          v1::IngestRequest p = script.packets[i];
          p.set_session_id(s.id);
          if (!stream->Write(p) || !stream->Read(&ack)) break;
          if (ack.acknowledged_sequence() != static_cast<int64_t>(i) + 1)
            s.problems.push_back(
                fmt::format("packet {} acknowledged as {}", i + 1, ack.acknowledged_sequence()));
          if (acked == opened.last_acknowledged_sequence()) ++streaming_;  // the first ack of this stream
          acked = ack.acknowledged_sequence();
          s.highest_ack = std::max(s.highest_ack, acked);
          std::this_thread::sleep_for(std::chrono::milliseconds(2));  // a station's pace, not a flood
        }
        if (acked > opened.last_acknowledged_sequence()) --streaming_;
        stream->WritesDone();
        st = stream->Finish();
        if (!st.ok() && st.error_code() != grpc::StatusCode::UNAVAILABLE &&
            st.error_code() != grpc::StatusCode::CANCELLED)
          s.problems.push_back("Ingest: " + st.error_message());
        if (acked < static_cast<int64_t>(script.packets.size())) continue;  // the server went away: resume
      }
      v1::Calibration cal;
      st = Finish(*stub, s.id, &cal);
      if (st.ok()) {
        s.calibration = json::parse(cal.calibration_json(), nullptr, false);
        return;
      }
      if (st.error_code() != grpc::StatusCode::UNAVAILABLE)
        s.problems.push_back("Finish: " + st.error_message());
    }
    s.problems.push_back("gave up after 3 minutes");
  }

  void Killer(uint64_t seed, int kills) {
    std::mt19937_64 rng(seed);
    std::uniform_int_distribution<int> wait_ms(80, 400);
    for (int k = 0; k < kills; ++k) {
      std::this_thread::sleep_for(std::chrono::milliseconds(wait_ms(rng)));
      // Each kill is meant to hit a station mid-stream, not a server still recovering from the last one: wait
      // (at most 10 s) until some station has been acknowledged in its current stream.
      const auto latest = std::chrono::steady_clock::now() + std::chrono::seconds(10);
      while (streaming_.load() == 0 && std::chrono::steady_clock::now() < latest)
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      Kill(SIGKILL);
      ++kills_;
      if (!StartServer()) {
        start_failure_ =
            "the server did not start again after kill " + std::to_string(k + 1) + ": " + last_log_;
        break;
      }
    }
    kills_done_ = true;
  }

  std::vector<ScriptedSession> scripts_;
  fs::path dir_;
  ServerOptions options_;
  std::string address_;
  std::mutex server_mutex_;
  std::unique_ptr<ServerProcess> server_;
  std::string last_log_, start_failure_;
  std::atomic<bool> kills_done_{false};
  std::atomic<int> kills_{0};
  std::atomic<int> streaming_{0};  // stations acknowledged at least once in their current stream
  std::mutex results_mutex_;
  std::vector<Streamed> results_;
};

TEST(CrashCampaign, KilledAtRandomTheServerLosesNothingAcknowledgedAndCalibratesBitForBit) {
  std::vector<ScriptedSession> scripts;
  for (int i = 0; i < 4; ++i)
    scripts.push_back(MakeScriptedSession(fmt::format("CRASH-{}", i), fmt::format("crash-{}", i), true,
                                          static_cast<unsigned>(40 + i), 1000, 300.0));
  Campaign c(scripts, TestTempDir() / "crash");
  ASSERT_TRUE(c.StartServer()) << c.last_log_;
  std::vector<std::thread> stations;
  for (int i = 0; i < 4; ++i) stations.emplace_back([&c, i] { c.Station(i, {static_cast<size_t>(i)}); });
  std::thread killer([&] { c.Killer(g_flags.seed, g_flags.kills); });
  killer.join();
  for (auto& t : stations) t.join();
  ASSERT_TRUE(c.start_failure_.empty()) << c.start_failure_;
  c.Kill(SIGTERM);

  // Every station's session: no problem seen while streaming, a calibration at the end.
  Oracle oracle;
  int resumes = 0, calibrated = 0;
  std::map<std::string, std::vector<int>> versions_by_serial;
  for (const Streamed& s : c.results_) {
    SCOPED_TRACE(s.key);
    for (const std::string& p : s.problems) ADD_FAILURE() << p;
    resumes += s.resumes - 1;
    ASSERT_TRUE(s.calibration && s.calibration->is_object());
    ++calibrated;
    const PrefixResult& truth =
        oracle.At(scripts, s.script, static_cast<int64_t>(scripts[s.script].packets.size()));
    ASSERT_TRUE(truth.calibration);
    const json& doc = *s.calibration;
    EXPECT_EQ(BitsDiffer(doc, *truth.calibration), "");
    EXPECT_EQ(doc["session_id"], s.id);
    versions_by_serial[s.serial].push_back(doc["version"].get<int>());
  }
  for (auto& [serial, versions] : versions_by_serial) {
    std::sort(versions.begin(), versions.end());
    for (size_t i = 0; i < versions.size(); ++i) EXPECT_EQ(versions[i], static_cast<int>(i) + 1) << serial;
  }

  // The database itself, read directly.
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open_v2(c.options_.db.c_str(), &db, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
  const auto query_text = [&](const std::string& sql) {
    sqlite3_stmt* st = nullptr;
    std::string out;
    if (sqlite3_prepare_v2(db, sql.c_str(), -1, &st, nullptr) == SQLITE_OK && sqlite3_step(st) == SQLITE_ROW)
      out = reinterpret_cast<const char*>(sqlite3_column_text(st, 0));
    sqlite3_finalize(st);
    return out;
  };
  EXPECT_EQ(query_text("PRAGMA integrity_check"), "ok");
  int64_t packets_checked = 0;
  for (const Streamed& s : c.results_) {
    // Every acknowledged packet, with the content the station sent.
    sqlite3_stmt* st = nullptr;
    ASSERT_EQ(
        sqlite3_prepare_v2(db, "SELECT sequence, payload FROM packets WHERE session_id = ? ORDER BY sequence",
                           -1, &st, nullptr),
        SQLITE_OK);
    sqlite3_bind_text(st, 1, s.id.c_str(), -1, SQLITE_TRANSIENT);
    int64_t expected = 1;
    while (sqlite3_step(st) == SQLITE_ROW) {
      const int64_t seq = sqlite3_column_int64(st, 0);
      EXPECT_EQ(seq, expected) << s.key;
      v1::IngestRequest stored;
      ASSERT_TRUE(stored.ParseFromArray(sqlite3_column_blob(st, 1), sqlite3_column_bytes(st, 1)));
      // Stored as sent, without the session id (the row's key).
      v1::IngestRequest sent = scripts[s.script].packets[static_cast<size_t>(seq - 1)];
      sent.clear_session_id();
      EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(stored, sent))
          << s.key << " packet " << seq;
      ++expected;
      ++packets_checked;
    }
    sqlite3_finalize(st);
    EXPECT_GE(expected - 1, s.highest_ack) << s.key << ": acknowledged packets are missing";
    EXPECT_EQ(query_text("SELECT COUNT(*) FROM calibrations WHERE session_id = '" + s.id + "'"), "1")
        << s.key;
  }
  sqlite3_close(db);
  fmt::print(
      "crash campaign: {} SIGKILLs, {} sessions from 4 stations calibrated, {} resumes, {} stored packets "
      "compared, integrity_check ok\n",
      c.kills_.load(), calibrated, resumes, packets_checked);
  EXPECT_GE(c.kills_.load(), g_flags.kills);
  EXPECT_GE(resumes, g_flags.kills / 2);  // the kills did hit the stations mid-session
}

}  // namespace
}  // namespace astrocal::testing

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  auto& flags = astrocal::testing::g_flags;
  if (!astrocal::testing::ParseTestFlags(
          argc, argv, "crash_campaign_test",
          {{"--kills", [&](const std::string& v) { flags.kills = std::stoi(v); }},
           {"--seed", [&](const std::string& v) { flags.seed = std::stoull(v); }}}))
    return 2;
  return RUN_ALL_TESTS();
}
