// When the ground moves under a running astrocal-server on SQLite (issue 23): its database deleted, moved or
// replaced, its lock file removed, its disk full and then free again, a damaged database or body, a session
// whose packets no longer replay, twenty opens of one key at once, and a line of ten thousand sessions.
// Everything acknowledged stays stored (or, when the operator deleted it, recoverable as the server says),
// nothing is acknowledged that is not in the file at the path, and every refusal says what and what to do.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/mount.h>
#include <sys/resource.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include "astrocal/adapter/status_details.h"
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
using Clock = std::chrono::steady_clock;

std::string Reason(const grpc::Status& st) {
  return adapter::ReasonOf(st.error_details());
}

// Waits up to `seconds` for `done`.
bool WaitFor(const std::function<bool()>& done, double seconds = 10.0) {
  const auto until = Clock::now() + std::chrono::milliseconds(static_cast<int64_t>(seconds * 1000));
  while (Clock::now() < until) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return done();
}

json Healthz(int http_port, int* status) {
  httplib::Client http("127.0.0.1", http_port);
  auto r = http.Get("/healthz");
  *status = r ? r->status : -1;
  return r ? json::parse(r->body, nullptr, false) : json();
}

// A fresh folder for one test's database.
fs::path Folder(const std::string& name) {
  const fs::path dir = TestTempDir() / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

v1::OpenSessionRequest Open(const ScriptedSession& s) {
  v1::OpenSessionRequest req;
  *req.mutable_header() = s.header;
  req.set_session_key(s.key);
  return req;
}

std::string OpenedId(Stub& stub, const ScriptedSession& s, v1::OpenSessionResponse* out = nullptr) {
  v1::OpenSessionResponse r;
  const grpc::Status st = OpenSession(stub, Open(s), &r);
  EXPECT_TRUE(st.ok()) << st.error_message();
  if (out) *out = r;
  return r.session_id();
}

void Exec(const std::string& db, const std::string& sql) {
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db.c_str(), &raw), SQLITE_OK);
  char* err = nullptr;
  EXPECT_EQ(sqlite3_exec(raw, sql.c_str(), nullptr, nullptr, &err), SQLITE_OK) << (err ? err : "");
  sqlite3_free(err);
  sqlite3_close(raw);
}

// Deleting the database's files under the server (the tester's `rm -f a.db*` and `rm -rf` of the folder):
// health says so at once, nothing more is acknowledged, a second server cannot start on the path, and what
// was acknowledged is recovered from the descriptor the refusal names.
void DeleteUnderTheServer(bool whole_folder) {
  const fs::path dir = Folder(whole_folder ? "deleted-folder" : "deleted-files");
  const std::string db = (dir / "a.db").string();
  ServerProcess server({.db = db});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  const ScriptedSession s =
      MakeScriptedSession("UNIT-DEL", whole_folder ? "del-folder" : "del-files", true, 1);
  const std::string id = OpenedId(*stub, s);
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, 6, &acked).ok());
  ASSERT_EQ(acked, 6);
  if (whole_folder) {
    fs::remove_all(dir);
  } else {
    for (const char* suffix : {"", "-wal", "-shm", ".lock"}) fs::remove(db + suffix);
  }
  // Seen within the server's check (each second, and before any acknowledgement).
  ASSERT_TRUE(WaitFor([&] { return HealthCheck(server.grpc_address(), "") == 2; }, 5.0));
  int status = 0;
  const json health = Healthz(server.http_port(), &status);
  EXPECT_EQ(status, 503);
  const std::string why = health.value("reason", "");
  EXPECT_NE(why.find("was deleted or moved while astrocal-server ran"), std::string::npos) << why;
  // Nothing more is acknowledged, and the station is told why.
  const grpc::Status refused = SendPackets(*stub, id, s.packets, 6, 7, &acked);
  EXPECT_EQ(refused.error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(Reason(refused), "DATABASE_LOST") << refused.error_message();
  EXPECT_EQ(acked, 6);
  v1::OpenSessionResponse other;
  v1::OpenSessionRequest another = Open(MakeScriptedSession("UNIT-DEL2", "del-other", true, 2));
  EXPECT_EQ(OpenSession(*stub, another, &other).error_code(), grpc::StatusCode::UNAVAILABLE);
  // No second server on the same path while the first runs, whatever files are gone.
  if (whole_folder) fs::create_directories(dir);
  {
    ServerProcess second({.db = db});
    EXPECT_FALSE(second.ok());
    EXPECT_EQ(second.WaitForExit(), 3);
    EXPECT_NE(second.Log().find(fmt::format("pid {}", server.pid())), std::string::npos) << second.Log();
  }
  // The operator follows the message: copies the file back from the descriptor it names, then restarts.
  const size_t at = why.find("cp /proc/");
  ASSERT_NE(at, std::string::npos) << why;
  const std::string descriptor = why.substr(at + 3, why.find(' ', at + 3) - at - 3);
  fs::copy_file(descriptor, db, fs::copy_options::overwrite_existing);
  EXPECT_EQ(server.Stop(SIGTERM), 0);
  ServerProcess restarted({.db = db});
  ASSERT_TRUE(restarted.ok()) << restarted.Log();
  auto again = restarted.Stub();
  v1::OpenSessionResponse reopened;
  EXPECT_EQ(OpenedId(*again, s, &reopened), id);
  EXPECT_EQ(reopened.last_acknowledged_sequence(), 6);  // every acknowledged packet, and no other
  ASSERT_TRUE(SendPackets(*again, id, s.packets, 6, s.packets.size(), &acked).ok());
  EXPECT_EQ(acked, static_cast<int64_t>(s.packets.size()));
}

TEST(GroundMoves, DatabaseFilesDeletedUnderTheServerAreSeenAndNothingMoreIsAcknowledged) {
  DeleteUnderTheServer(false);
}

TEST(GroundMoves, TheDatabaseFolderRemovedWholeIsSeenAndWhatWasAcknowledgedIsRecovered) {
  DeleteUnderTheServer(true);
}

TEST(GroundMoves, ADatabaseReplacedByAnotherFileIsNotWrittenTo) {
  const fs::path dir = Folder("replaced");
  const std::string db = (dir / "a.db").string();
  ServerProcess server({.db = db});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  const ScriptedSession s = MakeScriptedSession("UNIT-REP", "replaced", true, 3);
  const std::string id = OpenedId(*stub, s);
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, 3, &acked).ok());
  // Another database moved over the path (a restore gone wrong, a deploy script).
  const std::string other = (dir / "other.db").string();
  Exec(other, "CREATE TABLE t (x)");
  fs::rename(other, db);
  ASSERT_TRUE(WaitFor([&] { return HealthCheck(server.grpc_address(), "") == 2; }, 5.0));
  int status = 0;
  EXPECT_NE(Healthz(server.http_port(), &status).value("reason", "").find("replaced by another file"),
            std::string::npos);
  const grpc::Status refused = SendPackets(*stub, id, s.packets, 3, 4, &acked);
  EXPECT_EQ(Reason(refused), "DATABASE_LOST") << refused.error_message();
  EXPECT_EQ(acked, 3);
}

TEST(GroundMoves, ALockFileRemovedIsMadeAgainAndStillKeepsASecondServerOut) {
  const fs::path dir = Folder("lockfile");
  const std::string db = (dir / "a.db").string();
  ServerProcess server({.db = db});
  ASSERT_TRUE(server.ok());
  fs::remove(db + ".lock");
  ASSERT_TRUE(WaitFor([&] { return fs::exists(db + ".lock"); }, 5.0));
  std::ifstream in(db + ".lock");
  long pid = 0;
  in >> pid;
  EXPECT_EQ(pid, server.pid());
  {
    ServerProcess second({.db = db});
    EXPECT_EQ(second.WaitForExit(), 3);
  }
  // The first one serves on: its database is where it was.
  EXPECT_EQ(HealthCheck(server.grpc_address(), ""), 1);
  auto stub = server.Stub();
  const ScriptedSession s = MakeScriptedSession("UNIT-LOCK", "lockfile", true, 4);
  int64_t acked = 0;
  EXPECT_TRUE(SendPackets(*stub, OpenedId(*stub, s), s.packets, 0, 2, &acked).ok());
  EXPECT_EQ(acked, 2);
}

// The tester's 20 callers opening one key at once, 30 rounds: one session, one `created`, never INTERNAL.
TEST(GroundMoves, TwentyOpensOfOneKeyAtOnceAllGetTheSameSession) {
  ServerProcess server({.db = (Folder("opens") / "a.db").string()});
  ASSERT_TRUE(server.ok());
  const ScriptedSession base = MakeScriptedSession("UNIT-OPENS", "opens", true, 5);
  for (int round = 0; round < 30; ++round) {
    v1::OpenSessionRequest req = Open(base);
    req.set_session_key(fmt::format("opens-{}", round));
    const std::string body = ProtoJson(req);
    std::vector<std::thread> callers;
    std::vector<int> status(20);
    std::vector<json> answers(20);
    std::atomic<int> ready{0};
    for (int i = 0; i < 20; ++i)
      callers.emplace_back([&, i] {
        httplib::Client http("127.0.0.1", server.http_port());
        ++ready;
        while (ready < 20) std::this_thread::yield();
        auto r = http.Post("/v1/sessions", body, "application/json");
        status[static_cast<size_t>(i)] = r ? r->status : -1;
        if (r) answers[static_cast<size_t>(i)] = json::parse(r->body, nullptr, false);
      });
    for (auto& t : callers) t.join();
    std::set<std::string> ids;
    int created = 0;
    for (int i = 0; i < 20; ++i) {
      ASSERT_EQ(status[static_cast<size_t>(i)], 200)
          << "round " << round << ": " << answers[static_cast<size_t>(i)].dump();
      ids.insert(answers[static_cast<size_t>(i)].value("session_id", ""));
      created += answers[static_cast<size_t>(i)].value("created", false) ? 1 : 0;
    }
    EXPECT_EQ(ids.size(), 1u) << "round " << round;
    EXPECT_EQ(created, 1) << "round " << round;
  }
}

// A small tmpfs stands for a disk that fills up and is freed again (root only; else the file size limit is
// raised on the running server with prlimit). No client writes meanwhile: the server finds its own way back.
TEST(GroundMoves, HealthComesBackByItselfOnceTheDiskHasRoomAgain) {
  const fs::path dir = Folder("fulldisk");
  const bool tmpfs = ::mount("astrocal-test", dir.c_str(), "tmpfs", 0, "size=3m") == 0;
  const std::string db = (dir / "a.db").string();
  std::optional<ServerProcess> server;
  if (tmpfs)
    server.emplace(ServerOptions{.db = db});
  else
    server.emplace(ServerOptions{.db = db, .file_size_limit_bytes = 1 << 20});
  ASSERT_TRUE(server->ok());
  auto stub = server->Stub();
  const ScriptedSession s = MakeScriptedSession("UNIT-FULL", "fulldisk", true, 6);
  const std::string id = OpenedId(*stub, s);
  if (tmpfs) {  // the disk fills up with something else
    std::ofstream filler(dir / "filler", std::ios::binary);
    const std::string block(1 << 16, 'x');
    for (int i = 0; i < 64 && filler; ++i) filler.write(block.data(), block.size());
  }
  int64_t acked = 0;
  grpc::Status st;
  for (size_t i = 0; i < s.packets.size() && st.ok(); ++i)
    st = SendPackets(*stub, id, s.packets, i, i + 1, &acked);
  ASSERT_EQ(st.error_code(), grpc::StatusCode::UNAVAILABLE) << "the disk never filled";
  EXPECT_EQ(Reason(st), "STORAGE_UNAVAILABLE") << st.error_message();
  ASSERT_TRUE(WaitFor([&] { return HealthCheck(server->grpc_address(), "") == 2; }, 5.0));
  // Room again, and nothing else: the server's own probe makes it SERVING.
  if (tmpfs) {
    fs::remove(dir / "filler");
  } else {
    const rlimit unlimited{RLIM_INFINITY, RLIM_INFINITY};
    ASSERT_EQ(prlimit(server->pid(), RLIMIT_FSIZE, &unlimited, nullptr), 0);
  }
  EXPECT_TRUE(WaitFor([&] { return HealthCheck(server->grpc_address(), "") == 1; }, 10.0));
  int status = 0;
  Healthz(server->http_port(), &status);
  EXPECT_EQ(status, 200);
  // And the station goes on from its last acknowledgement.
  v1::OpenSessionResponse reopened;
  OpenedId(*stub, s, &reopened);
  EXPECT_EQ(reopened.last_acknowledged_sequence(), acked);
  EXPECT_TRUE(
      SendPackets(*stub, id, s.packets, static_cast<size_t>(acked), static_cast<size_t>(acked) + 1, &acked)
          .ok());
  server.reset();
  if (tmpfs) ::umount2(dir.c_str(), MNT_DETACH);
}

// Sessions as a line leaves them, written straight into a database (as ten thousand opened and cancelled ones
// would be): `n` sessions of `units` serials, every 7th ABANDONED, the rest CANCELLED.
void SeedSessions(const std::string& db, int n, int units, const std::string& header) {
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db.c_str(), &raw), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(raw, "BEGIN", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_stmt* ins = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(raw,
                               "INSERT INTO sessions (id, session_key, serial, header, state, state_reason, "
                               "created_utc, updated_utc, owner) VALUES (?, ?, ?, ?, ?, 'seeded', "
                               "'2026-12-20T00:00:00Z', '2026-12-20T00:00:00Z', 'anonymous')",
                               -1, &ins, nullptr),
            SQLITE_OK);
  for (int i = 0; i < n; ++i) {
    const std::string id = fmt::format("s-seed{:06d}", i), key = fmt::format("seed-{}", i),
                      serial = fmt::format("LINE-{:03d}", i % units);
    sqlite3_bind_text(ins, 1, id.c_str(), -1, SQLITE_TRANSIENT);
    sqlite3_bind_text(ins, 2, key.c_str(), -1, SQLITE_TRANSIENT);
    sqlite3_bind_text(ins, 3, serial.c_str(), -1, SQLITE_TRANSIENT);
    sqlite3_bind_blob(ins, 4, header.data(), static_cast<int>(header.size()), SQLITE_TRANSIENT);
    sqlite3_bind_text(ins, 5, i % 7 == 0 ? "ABANDONED" : "CANCELLED", -1, SQLITE_STATIC);
    ASSERT_EQ(sqlite3_step(ins), SQLITE_DONE);
    sqlite3_reset(ins);
  }
  sqlite3_finalize(ins);
  ASSERT_EQ(sqlite3_exec(raw, "COMMIT", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(raw);
}

int64_t Metric(int http_port, const std::string& name) {
  httplib::Client http("127.0.0.1", http_port);
  auto r = http.Get("/metrics");
  if (!r) return -1;
  const size_t at = r->body.find("\n" + name + " ");
  return at == std::string::npos ? -1 : std::stoll(r->body.substr(at + name.size() + 2));
}

// The tester's 10 000 ended sessions: the list comes in pages of at most page_size (each far below gRPC's 4
// MiB), in the order of creation, every session once, filtered by state and serial; and the server does not
// keep them in memory.
TEST(GroundMoves, TenThousandSessionsAreListedInPagesFilteredAndNotKeptInMemory) {
  const fs::path dir = Folder("lists");
  const std::string db = (dir / "a.db").string();
  const ScriptedSession s = MakeScriptedSession("LINE-000", "lists", true, 7);
  {
    ServerProcess make({.db = db});
    ASSERT_TRUE(make.ok());
  }  // the schema
  SeedSessions(db, 10000, 50, s.header.SerializeAsString());
  ServerProcess server({.db = db});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  const auto list = [&](v1::ListSessionsRequest req, int* pages, size_t* largest) {
    std::vector<std::string> ids;
    for (*pages = 0;; ++*pages) {
      grpc::ClientContext ctx;
      v1::ListSessionsResponse page;
      const grpc::Status st = stub->ListSessions(&ctx, req, &page);
      EXPECT_TRUE(st.ok()) << st.error_message();
      if (!st.ok()) break;
      *largest = std::max(*largest, page.ByteSizeLong());
      for (const v1::Progress& p : page.sessions()) ids.push_back(p.session_id());
      if (page.next_page_token().empty()) break;
      req.set_page_token(page.next_page_token());
    }
    return ids;
  };
  v1::ListSessionsRequest all;
  all.set_page_size(1000);
  int pages = 0;
  size_t largest = 0;
  const std::vector<std::string> ids = list(all, &pages, &largest);
  ASSERT_EQ(ids.size(), 10000u);
  EXPECT_EQ(pages, 9);  // ten pages: 0 … 9
  EXPECT_LT(largest, 4u << 20);
  for (int i = 0; i < 10000; ++i) EXPECT_EQ(ids[static_cast<size_t>(i)], fmt::format("s-seed{:06d}", i));
  // The default page, the filters, and what is refused.
  {
    grpc::ClientContext ctx;
    v1::ListSessionsResponse page;
    ASSERT_TRUE(stub->ListSessions(&ctx, v1::ListSessionsRequest(), &page).ok());
    EXPECT_EQ(page.sessions_size(), 100);
    EXPECT_FALSE(page.next_page_token().empty());
  }
  v1::ListSessionsRequest filtered;
  filtered.set_state(v1::ABANDONED);
  filtered.set_serial("LINE-007");
  filtered.set_page_size(7);
  const std::vector<std::string> abandoned = list(filtered, &pages, &largest);
  std::vector<std::string> expected;
  for (int i = 0; i < 10000; ++i)
    if (i % 7 == 0 && i % 50 == 7) expected.push_back(fmt::format("s-seed{:06d}", i));
  EXPECT_EQ(abandoned, expected);
  for (const auto& [size, token] : {std::pair<int, std::string>{1001, ""}, {-1, ""}, {10, "bogus"}}) {
    grpc::ClientContext ctx;
    v1::ListSessionsRequest bad;
    bad.set_page_size(size);
    bad.set_page_token(token);
    v1::ListSessionsResponse page;
    EXPECT_EQ(stub->ListSessions(&ctx, bad, &page).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  }
  // REST: the same pages, by query parameters.
  httplib::Client http("127.0.0.1", server.http_port());
  std::vector<std::string> rest_ids;
  std::string token;
  for (int page = 0; page < 20; ++page) {
    auto r = http.Get("/v1/sessions?page_size=1000" + (token.empty() ? "" : "&page_token=" + token));
    ASSERT_TRUE(r && r->status == 200) << (r ? r->body : "no answer");
    const json j = json::parse(r->body);
    for (const json& p : j["sessions"]) rest_ids.push_back(p["session_id"]);
    token = j.value("next_page_token", "");
    if (token.empty()) break;
  }
  EXPECT_EQ(rest_ids, ids);
  auto bad = http.Get("/v1/sessions?state=SLEEPING");
  ASSERT_TRUE(bad);
  EXPECT_EQ(bad->status, 400);
  EXPECT_NE(bad->body.find("SLEEPING"), std::string::npos);
  EXPECT_EQ(http.Get("/v1/sessions?colour=red")->status, 400);
  // What was listed is not kept: the sessions in memory stay within the bound.
  EXPECT_TRUE(WaitFor(
      [&] {
        const int64_t n = Metric(server.http_port(), "astrocal_sessions_in_memory");
        return n >= 0 && n <= 256;
      },
      5.0));
}

// Sessions opened and cancelled one after another leave memory: the server keeps at most a few hundred ended
// ones (and reads the others from storage when asked).
TEST(GroundMoves, EndedSessionsLeaveMemoryAndAreStillRead) {
  ServerProcess server({.db = (Folder("ended") / "a.db").string()});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  const ScriptedSession s = MakeScriptedSession("UNIT-ENDED", "ended", true, 8);
  std::vector<std::string> ids(800);
  std::vector<std::thread> stations;
  for (int t = 0; t < 4; ++t)
    stations.emplace_back([&, t] {
      for (size_t i = static_cast<size_t>(t); i < ids.size(); i += 4) {
        v1::OpenSessionRequest req = Open(s);
        req.set_session_key(fmt::format("ended-{}", i));
        v1::OpenSessionResponse opened;
        if (!OpenSession(*stub, req, &opened).ok()) continue;
        ids[i] = opened.session_id();
        grpc::ClientContext ctx;
        v1::CancelSessionRequest cancel;
        cancel.set_session_id(ids[i]);
        v1::Progress p;
        (void)stub->CancelSession(&ctx, cancel, &p);
      }
    });
  for (auto& t : stations) t.join();
  EXPECT_TRUE(WaitFor(
      [&] {
        const int64_t n = Metric(server.http_port(), "astrocal_sessions_in_memory");
        return n >= 0 && n <= 256;
      },
      5.0));
  EXPECT_EQ(Metric(server.http_port(), "astrocal_open_sessions"), 0);
  // The first one (long gone from memory) is read from storage, cancelled as it was.
  v1::Progress first;
  grpc::ClientContext ctx;
  v1::GetSessionRequest get;
  get.set_session_id(ids[0]);
  ASSERT_TRUE(stub->GetSession(&ctx, get, &first).ok());
  EXPECT_EQ(first.state(), v1::CANCELLED);
  // Opening its key again answers it too (a station's retry), as CANCELLED.
  v1::OpenSessionRequest again = Open(s);
  again.set_session_key("ended-0");
  v1::OpenSessionResponse reopened;
  ASSERT_TRUE(OpenSession(*stub, again, &reopened).ok());
  EXPECT_EQ(reopened.session_id(), ids[0]);
  EXPECT_EQ(reopened.state(), v1::CANCELLED);
}

TEST(GroundMoves, ADamagedCalibrationBodyIsAnsweredWithAClearError) {
  const std::string db = (Folder("damaged-body") / "a.db").string();
  const ScriptedSession s = MakeScriptedSession("UNIT-BODY", "damaged-body", true, 9);
  {
    ServerProcess server({.db = db});
    ASSERT_TRUE(server.ok());
    auto stub = server.Stub();
    const std::string id = OpenedId(*stub, s);
    int64_t acked = 0;
    ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
    v1::Calibration cal;
    ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  }
  // Bytes that are not a v1::Calibration (a field 7 of wire type 7, which does not exist).
  Exec(db, "UPDATE calibrations SET calibration = x'3f0102' WHERE serial = 'UNIT-BODY'");
  ServerProcess server({.db = db});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  auto r = http.Get("/v1/calibrations/UNIT-BODY");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 500);
  const json j = json::parse(r->body, nullptr, false);
  ASSERT_TRUE(j.is_object()) << r->body;
  EXPECT_NE(j["error"].value("message", "").find("the database may be damaged"), std::string::npos)
      << r->body;
  EXPECT_NE(j["error"].value("message", "").find("\"UNIT-BODY\" version 1"), std::string::npos) << r->body;
  v1::Calibration cal;
  EXPECT_EQ(GetCalibration(*server.Stub(), "UNIT-BODY", 0, &cal).error_code(), grpc::StatusCode::INTERNAL);
  // The versions list says the same of it, rather than leave it out.
  grpc::ClientContext ctx;
  v1::ListCalibrationsRequest req;
  req.set_serial("UNIT-BODY");
  v1::ListCalibrationsResponse versions;
  const grpc::Status listed = server.Stub()->ListCalibrations(&ctx, req, &versions);
  EXPECT_EQ(listed.error_code(), grpc::StatusCode::INTERNAL);
  EXPECT_NE(listed.error_message().find("\"UNIT-BODY\" version 1"), std::string::npos)
      << listed.error_message();
}

TEST(GroundMoves, ADamagedDatabaseOrAWrongSchemaIsRefusedAtStart) {
  const fs::path dir = Folder("damaged-db");
  const std::string db = (dir / "a.db").string();
  {
    ServerProcess server({.db = db});
    ASSERT_TRUE(server.ok());
  }
  // Pages of the database overwritten (a disk or a copy gone wrong).
  Exec(db,
       "CREATE TABLE filler (x); WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n WHERE i < "
       "2000) INSERT INTO filler SELECT randomblob(200) FROM n; PRAGMA wal_checkpoint(TRUNCATE);");
  {
    std::fstream f(db, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(5 * 4096);  // the whole of page 6, its b-tree header first
    const std::string junk(4096, '\x5a');
    f.write(junk.data(), junk.size());
  }
  ServerProcess damaged({.db = db});
  EXPECT_FALSE(damaged.ok());
  EXPECT_EQ(damaged.WaitForExit(), 3);
  EXPECT_NE(damaged.Log().find("is damaged (PRAGMA quick_check"), std::string::npos) << damaged.Log();
  // A database that says it has this schema but lacks a table of it.
  const std::string wrong = (dir / "wrong.db").string();
  {
    ServerProcess server({.db = wrong});
    ASSERT_TRUE(server.ok());
  }
  Exec(wrong, "DROP TABLE server_probe");
  ServerProcess refused({.db = wrong});
  EXPECT_EQ(refused.WaitForExit(), 3);
  EXPECT_NE(refused.Log().find("has no table server_probe"), std::string::npos) << refused.Log();
}

// A session whose stored packets no longer replay is kept for repair, not ended: NEEDS_REPAIR with why; once
// its packets are whole again it opens again where it stopped and calibrates as if nothing had happened.
TEST(GroundMoves, ASessionThatCannotBeReplayedIsKeptForRepairAndResumesOnceRepaired) {
  const std::string db = (Folder("repair") / "a.db").string();
  const ScriptedSession s = MakeScriptedSession("UNIT-REPAIR", "repair", true, 10);
  std::string id;
  {
    ServerProcess server({.db = db});
    ASSERT_TRUE(server.ok());
    auto stub = server.Stub();
    id = OpenedId(*stub, s);
    int64_t acked = 0;
    ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, 3, &acked).ok());
    server.Stop(SIGKILL);
  }
  Exec(db,
       "CREATE TABLE saved AS SELECT * FROM packets WHERE sequence = 2; UPDATE packets SET payload = "
       "x'ffffffff' WHERE sequence = 2");
  {
    ServerProcess server({.db = db});
    ASSERT_TRUE(server.ok()) << server.Log();
    auto stub = server.Stub();
    grpc::ClientContext ctx;
    v1::GetSessionRequest get;
    get.set_session_id(id);
    v1::Progress p;
    ASSERT_TRUE(stub->GetSession(&ctx, get, &p).ok());
    EXPECT_EQ(p.state(), v1::NEEDS_REPAIR);
    EXPECT_NE(p.state_reason().find("could not be replayed"), std::string::npos) << p.state_reason();
    EXPECT_EQ(p.last_acknowledged_sequence(), 3);
    v1::OpenSessionResponse opened;
    const grpc::Status st = OpenSession(*stub, Open(s), &opened);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
    EXPECT_EQ(Reason(st), "NEEDS_REPAIR") << st.error_message();
  }
  Exec(db, "UPDATE packets SET payload = (SELECT payload FROM saved) WHERE sequence = 2; DROP TABLE saved");
  ServerProcess server({.db = db});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  v1::OpenSessionResponse reopened;
  EXPECT_EQ(OpenedId(*stub, s, &reopened), id);
  EXPECT_EQ(reopened.state(), v1::OPEN);
  EXPECT_EQ(reopened.last_acknowledged_sequence(), 3);
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 3, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  Oracle oracle;
  const PrefixResult& truth = oracle.At({s}, 0, static_cast<int64_t>(s.packets.size()));
  ASSERT_TRUE(truth.calibration.has_value());
  EXPECT_EQ(BitsDiffer(json::parse(cal.calibration_json()), *truth.calibration), "");
}

// Input the math cannot carry is refused at the edge with the field named (issue 23, item 6): the tester's
// star of σ = 1e-15 rad, in the header and in a packet, and a t0_utc that is no instant.
TEST(GroundMoves, AStarSigmaBelowThePhysicalFloorIsRefusedNamingTheField) {
  ServerProcess server({.db = (Folder("tiny-sigma") / "a.db").string()});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  ScriptedSession s = MakeScriptedSession("UNIT-TINY", "tiny", true, 12);
  v1::OpenSessionRequest bad = Open(s);
  bad.mutable_header()->mutable_cameras(0)->set_sigma_star_rad(1e-15);
  v1::OpenSessionResponse r;
  grpc::Status st = OpenSession(*stub, bad, &r);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(st.error_message().find("\"sigma_star_rad\""), std::string::npos) << st.error_message();
  bad = Open(s);
  bad.mutable_header()->set_t0_utc("2026-02-30T00:00:00Z");
  st = OpenSession(*stub, bad, &r);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(st.error_message().find("February 2026 has 28 days"), std::string::npos) << st.error_message();
  const std::string id = OpenedId(*stub, s);
  size_t with_epoch = 0;
  while (with_epoch < s.packets.size() && s.packets[with_epoch].epochs_size() == 0) ++with_epoch;
  ASSERT_LT(with_epoch, s.packets.size());
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, with_epoch, &acked).ok());
  std::vector<v1::IngestRequest> packets = s.packets;
  packets[with_epoch].mutable_epochs(0)->mutable_stars(0)->set_sigma_rad(1e-15);
  st = SendPackets(*stub, id, packets, with_epoch, with_epoch + 1, &acked);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(st.error_message().find("star 0: \"sigma_rad\" is 1e-15"), std::string::npos)
      << st.error_message();
  EXPECT_EQ(acked, static_cast<int64_t>(with_epoch));  // nothing of it stored
}

}  // namespace
}  // namespace astrocal::testing
