// Issue 10, against real astrocal-server processes: every committed write visible to the very next read on
// every read path, the WAL bounded while serving, one server per port and per database, and a health service
// that follows the database.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "model_sessions.h"
#include "sanitizer.h"
#include "server_process.h"
#include "service_client.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::string Open(Stub& stub, const ScriptedSession& s, const std::string& key) {
  v1::OpenSessionRequest req;
  *req.mutable_header() = s.header;
  req.set_session_key(key);
  v1::OpenSessionResponse r;
  const grpc::Status st = OpenSession(stub, req, &r);
  EXPECT_TRUE(st.ok()) << st.error_message();
  return r.session_id();
}

// Stores a new calibration of the session's unit; its session id.
std::string StoreOne(Stub& stub, const ScriptedSession& s, const std::string& key, int expected_version) {
  const std::string id = Open(stub, s, key);
  int64_t acked = 0;
  EXPECT_TRUE(SendPackets(stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  const grpc::Status st = Finish(stub, id, &cal);
  EXPECT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(cal.version(), expected_version);
  return id;
}

TEST(StorageTruth, EveryNewCalibrationIsVisibleToTheVeryNextReadOnEveryPath) {
  ServerProcess server({.db = (TestTempDir() / "visible.db").string()});
  ASSERT_TRUE(server.ok()) << server.Log();
  auto stub = server.Stub();
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(30, 0);
  const std::string serial = "VISIBLE-1";
  const ScriptedSession s = MakeScriptedSession(serial, "visible", true, 3);
  const std::string address = server.grpc_address();

  // Each read path: checks that it sees version v (stored from session `id`) as the newest; reads an older
  // version first where the path can, since a read of a specific version is what used to pin a snapshot.
  struct Path {
    std::string name;
    std::function<void(int v, const std::string& id)> check;
  };
  const auto doc_version = [](const std::string& body) {
    const json j = json::parse(body, nullptr, false);
    return j.is_object() ? j.value("version", -1) : -1;
  };
  std::vector<Path> paths = {
      {"gRPC GetCalibration latest",
       [&](int v, const std::string&) {
         v1::Calibration c;
         ASSERT_TRUE(GetCalibration(*stub, serial, 0, &c).ok());
         EXPECT_EQ(c.version(), v);
       }},
      {"gRPC GetCalibration version",
       [&](int v, const std::string& id) {
         v1::Calibration c;
         if (v > 1) {
           ASSERT_TRUE(GetCalibration(*stub, serial, v - 1, &c).ok());
         }
         ASSERT_TRUE(GetCalibration(*stub, serial, v, &c).ok());
         EXPECT_EQ(c.session_id(), id);
       }},
      {"REST latest",
       [&](int v, const std::string&) {
         EXPECT_EQ(doc_version(http.Get("/v1/calibrations/" + serial)->body), v);
       }},
      {"REST version",
       [&](int v, const std::string&) {
         if (v > 1) {
           EXPECT_EQ(http.Get(fmt::format("/v1/calibrations/{}/versions/{}", serial, v - 1))->status, 200);
         }
         EXPECT_EQ(doc_version(http.Get(fmt::format("/v1/calibrations/{}/versions/{}", serial, v))->body), v);
       }},
      {"gRPC ListCalibrations",
       [&](int v, const std::string&) {
         grpc::ClientContext ctx;
         v1::ListCalibrationsRequest req;
         req.set_serial(serial);
         v1::ListCalibrationsResponse list;
         ASSERT_TRUE(stub->ListCalibrations(&ctx, req, &list).ok());
         EXPECT_EQ(list.calibrations_size(), v);
       }},
      {"REST versions list",
       [&](int v, const std::string&) {
         const json j = json::parse(http.Get("/v1/calibrations/" + serial + "/versions")->body);
         EXPECT_EQ(j["calibrations"].size(), static_cast<size_t>(v));
       }},
      {"gRPC ListSessions",
       [&](int, const std::string& id) {
         grpc::ClientContext ctx;
         v1::ListSessionsResponse list;
         ASSERT_TRUE(stub->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok());
         bool found = false;
         for (const auto& p : list.sessions())
           found = found || (p.session_id() == id && p.state() == v1::CALIBRATED);
         EXPECT_TRUE(found);
       }},
      {"REST sessions list",
       [&](int, const std::string& id) {
         const json j = json::parse(http.Get("/v1/sessions")->body);
         bool found = false;
         for (const auto& p : j["sessions"])
           found = found || (p["session_id"] == id && p["state"] == "CALIBRATED");
         EXPECT_TRUE(found);
       }},
      {"gRPC GetSession and REST session",
       [&](int, const std::string& id) {
         grpc::ClientContext ctx;
         v1::GetSessionRequest req;
         req.set_session_id(id);
         v1::Progress p;
         ASSERT_TRUE(stub->GetSession(&ctx, req, &p).ok());
         EXPECT_EQ(p.state(), v1::CALIBRATED);
         EXPECT_EQ(json::parse(http.Get("/v1/sessions/" + id)->body)["state"], "CALIBRATED");
       }},
      {"WatchSession",
       [&](int, const std::string& id) {
         grpc::ClientContext ctx;
         ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
         v1::WatchSessionRequest req;
         req.set_session_id(id);
         auto reader = stub->WatchSession(&ctx, req);
         v1::Progress p;
         ASSERT_TRUE(reader->Read(&p));
         EXPECT_EQ(p.state(), v1::CALIBRATED);
         ctx.TryCancel();
         (void)reader->Finish();
       }},
      {"re-finish over gRPC and REST",
       [&](int v, const std::string& id) {
         v1::Calibration c;
         const grpc::Status st = Finish(*stub, id, &c);
         ASSERT_TRUE(st.ok()) << st.error_message();
         EXPECT_EQ(c.version(), v);
         const auto res = http.Post("/v1/sessions/" + id + ":finish", "{}", "application/json");
         ASSERT_EQ(res->status, 200) << res->body;
         EXPECT_EQ(doc_version(res->body), v);
       }},
      {"astrocal get and get --version",
       [&](int v, const std::string&) {
         std::string out;
         ASSERT_EQ(RunCli("get " + serial + " --server " + address + " --json", &out), 0) << out;
         EXPECT_EQ(doc_version(out), v);
         if (v > 1) {
           ASSERT_EQ(RunCli(fmt::format("get {} --version {} --server {}", serial, v - 1, address), &out), 0);
         }
         ASSERT_EQ(RunCli(fmt::format("get {} --version {} --server {}", serial, v, address), &out), 0)
             << out;
         EXPECT_NE(out.find(fmt::format("{} version {}", serial, v)), std::string::npos) << out;
       }},
      {"astrocal report and list by serial",
       [&](int v, const std::string&) {
         const std::string html = (TestTempDir() / fmt::format("visible{}.html", v)).string();
         std::string out;
         ASSERT_EQ(RunCli(fmt::format("report {} --server {} -o {}", serial, address, html), &out), 0) << out;
         std::ifstream in(html);
         const std::string page((std::istreambuf_iterator<char>(in)), {});
         EXPECT_NE(page.find(fmt::format("version {}", v)), std::string::npos);
         ASSERT_EQ(RunCli(fmt::format("list {} --server {}", serial, address), &out), 0) << out;
         EXPECT_NE(out.find(fmt::format("version {:3d}", v)), std::string::npos) << out;
       }},
  };
  // A new calibration, then every path; again, with the paths in another order each time.
  const int rounds = 6;
  for (int v = 1; v <= rounds; ++v) {
    const std::string id = StoreOne(*stub, s, fmt::format("visible-{}", v), v);
    std::rotate(paths.begin(), paths.begin() + 1, paths.end());
    for (const Path& p : paths) {
      SCOPED_TRACE(fmt::format("version {}: {}", v, p.name));
      p.check(v, id);
    }
  }
}

// The sizes of the database file and its WAL.
int64_t FileSize(const fs::path& p) {
  std::error_code ec;
  const auto n = fs::file_size(p, ec);
  return ec ? 0 : static_cast<int64_t>(n);
}

TEST(StorageTruth, TheWalStaysBoundedWhileServingAndGoesBackWhenIdle) {
  const fs::path db = TestTempDir() / "wal.db";
  const fs::path wal = db.string() + "-wal";
  ServerProcess server({.db = db.string()});
  ASSERT_TRUE(server.ok()) << server.Log();
  auto stub = server.Stub();
  httplib::Client http("127.0.0.1", server.http_port());
  std::atomic<bool> done{false};
  std::atomic<int64_t> largest_wal{0};
  std::thread watcher([&] {
    while (!done) {
      largest_wal = std::max<int64_t>(largest_wal, FileSize(wal));
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  });
  const int sessions = FullOrUnderSanitizer(10, 4);  // ROBUSTNESS.md: fewer under a sanitizer
  int64_t db_before = FileSize(db);
  for (int i = 0; i < sessions; ++i) {
    // A full `paper` session (36 minutes, 432 000 samples, ≈ 10 MB of packets).
    sim::SimulationOptions o;
    o.scenario = sim::Scenario::kPaper;
    o.seed = 700 + static_cast<uint64_t>(i);
    o.serial = "WAL-" + std::to_string(i % 3);
    auto station = sim::Station::Create(o);
    auto simulated = station->Simulate(sim::BuiltInSky());
    const format::SessionFile file = format::ToSessionFile(*simulated, o);
    const std::vector<v1::IngestRequest> packets =
        adapter::BuildPackets(file.device, file.epochs, file.imu, 20000);
    v1::OpenSessionRequest req;
    *req.mutable_header() = adapter::ToProto(file.device);
    req.set_session_key(fmt::format("wal-{}", i));
    v1::OpenSessionResponse r;
    ASSERT_TRUE(OpenSession(*stub, req, &r).ok());
    int64_t acked = 0;
    ASSERT_TRUE(SendPackets(*stub, r.session_id(), packets, 0, packets.size(), &acked).ok());
    v1::Calibration cal;
    ASSERT_TRUE(Finish(*stub, r.session_id(), &cal).ok());
    // Reads in between, as operators do.
    EXPECT_EQ(http.Get("/v1/calibrations/" + o.serial)->status, 200);
    EXPECT_EQ(http.Get("/v1/sessions")->status, 200);
    v1::Calibration latest;
    EXPECT_TRUE(GetCalibration(*stub, o.serial, cal.version(), &latest).ok());
  }
  done = true;
  watcher.join();
  const int64_t db_after = FileSize(db);
  const int64_t limit = 64ll << 20;
  fmt::print(
      "WAL bound: {} paper sessions, the database grew {:.1f} → {:.1f} MB, the WAL peaked at {:.1f} MB\n",
      sessions, db_before / 1e6, db_after / 1e6, largest_wal / 1e6);
  EXPECT_LE(largest_wal.load(), limit);
  EXPECT_GT(db_after, db_before + sessions * (8ll << 20));  // the packets are in the database file itself
  // Idle, the writer truncates the WAL.
  int64_t idle_wal = FileSize(wal);
  for (int i = 0; i < 50 && idle_wal > 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    idle_wal = FileSize(wal);
  }
  EXPECT_EQ(idle_wal, 0);
}

TEST(StorageTruth, APortInUseStopsTheStartBeforeTheDatabaseIsCreated) {
  ServerProcess first({.db = (TestTempDir() / "port-first.db").string()});
  ASSERT_TRUE(first.ok()) << first.Log();
  for (const bool grpc_taken : {true, false}) {
    const fs::path db = TestTempDir() / (grpc_taken ? "port-grpc.db" : "port-http.db");
    ServerOptions o{.db = db.string()};
    if (grpc_taken)
      o.grpc_port = first.grpc_port();
    else
      o.http_port = first.http_port();
    ServerProcess second(o);
    EXPECT_FALSE(second.ok());
    EXPECT_EQ(second.WaitForExit(), 3);
    const std::string taken = fmt::format("127.0.0.1:{}", grpc_taken ? first.grpc_port() : first.http_port());
    EXPECT_NE(second.Log().find(taken), std::string::npos) << second.Log();
    EXPECT_NE(second.Log().find("in use"), std::string::npos) << second.Log();
    EXPECT_FALSE(fs::exists(db)) << "the database was created although the start failed";
  }
  // The first server still answers every request alone.
  for (int i = 0; i < 20; ++i)
    EXPECT_EQ(HealthCheck(first.grpc_address(), "astrocal.v1.CalibrationService"), 1);
}

TEST(StorageTruth, ASecondServerOnTheSameDatabaseIsRefusedWithTheHoldersPid) {
  const fs::path db = TestTempDir() / "shared.db";
  ServerProcess first({.db = db.string()});
  ASSERT_TRUE(first.ok()) << first.Log();
  ServerProcess second({.db = db.string()});
  EXPECT_FALSE(second.ok());
  EXPECT_EQ(second.WaitForExit(), 3);
  EXPECT_NE(second.Log().find(fmt::format("pid {}", first.pid())), std::string::npos) << second.Log();
  EXPECT_NE(second.Log().find("astrocal-server"), std::string::npos) << second.Log();
  // Another path to the same file is the same database.
  ServerProcess third({.db = (TestTempDir() / "." / "shared.db").string()});
  EXPECT_FALSE(third.ok());
  EXPECT_EQ(third.WaitForExit(), 3);
  // When the holder is gone (even by SIGKILL), the next server takes it.
  first.Stop(SIGKILL);
  ServerProcess next({.db = db.string()});
  EXPECT_TRUE(next.ok()) << next.Log();
}

TEST(StorageTruth, HealthIsServingByNameAndNotServingWhileTheDatabaseCannotBeWritten) {
  // A file size limit stands for a full disk: writes past it fail with EFBIG (the server ignores SIGXFSZ).
  ServerProcess server({.db = (TestTempDir() / "full.db").string(), .file_size_limit_bytes = 6l << 20});
  ASSERT_TRUE(server.ok()) << server.Log();
  EXPECT_EQ(HealthCheck(server.grpc_address(), "astrocal.v1.CalibrationService"), 1);
  EXPECT_EQ(HealthCheck(server.grpc_address(), ""), 1);
  EXPECT_EQ(HealthCheck(server.grpc_address(), "no.such.Service"),
            -static_cast<int>(grpc::StatusCode::NOT_FOUND));
  httplib::Client http("127.0.0.1", server.http_port());
  auto res = http.Get("/healthz");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 200);
  EXPECT_EQ(json::parse(res->body)["status"], "SERVING");

  const ScriptedSession s = MakeScriptedSession("FULL-1", "full", true, 5, 2000, 600.0);
  auto stub = server.Stub();
  const std::string id = Open(*stub, s, "full-1");
  // 600 s at 100 Hz is ≈ 1.5 MB of packets: four sessions' worth fill the 6 MB.
  grpc::Status refused;
  int64_t acked = 0;
  for (int copy = 0; copy < 8 && refused.ok(); ++copy) {
    const std::string cid = copy == 0 ? id : Open(*stub, s, fmt::format("full-{}", copy + 1));
    acked = 0;
    refused = SendPackets(*stub, cid, s.packets, 0, s.packets.size(), &acked);
  }
  ASSERT_FALSE(refused.ok()) << "6 MB never filled";
  EXPECT_EQ(refused.error_code(), grpc::StatusCode::UNAVAILABLE) << refused.error_message();
  EXPECT_NE(refused.error_message().find("send it again"), std::string::npos) << refused.error_message();
  // The health service follows within its poll period.
  int status = 0;
  for (int i = 0;
       i < 50 && (status = HealthCheck(server.grpc_address(), "astrocal.v1.CalibrationService")) != 2; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(status, 2);
  res = http.Get("/healthz");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 503);
  const json body = json::parse(res->body);
  EXPECT_EQ(body["status"], "NOT_SERVING");
  EXPECT_FALSE(body.value("reason", "").empty()) << res->body;
  // Reads still answer.
  EXPECT_EQ(http.Get("/v1/sessions")->status, 200);
}

}  // namespace
}  // namespace astrocal::testing
