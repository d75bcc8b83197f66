// The Storage interface's promises, checked in process against each backend: every committed write visible
// to the next read whatever was read before, versions assigned 1, 2, … per serial inside the transaction, a
// session's packets in order, nothing left active between calls, and one process per SQLite database.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <functional>
#include <memory>
#include <pqxx/pqxx>
#include <thread>

#include "memory_storage.h"
#include "postgres_cluster.h"
#include "postgres_storage.h"
#include "server_process.h"
#include "sqlite_storage.h"

namespace astrocal::server {
namespace {

namespace fs = std::filesystem;

struct Backend {
  std::string name;
  std::function<std::unique_ptr<Storage>(const std::string& tag)> make;
};

std::vector<Backend> Backends() {
  return {{"memory",
           [](const std::string&) -> std::unique_ptr<Storage> { return std::make_unique<MemoryStorage>(); }},
          {"sqlite",
           [](const std::string& tag) -> std::unique_ptr<Storage> {
             const fs::path db = testing::TestTempDir() / ("conformance-" + tag + ".db");
             fs::remove(db);
             auto s = SqliteStorage::Open(db.string());
             EXPECT_TRUE(s.ok()) << s.status().message();
             return s.ok() ? std::move(s).value() : nullptr;
           }},
          {"postgresql", [](const std::string& tag) -> std::unique_ptr<Storage> {
             std::string error;
             std::string name = "conformance_" + tag;
             std::transform(name.begin(), name.end(), name.begin(),
                            [](unsigned char c) { return std::tolower(c); });
             const std::string url = testing::FreshPostgresDatabase(name, &error);
             EXPECT_FALSE(url.empty()) << error;
             if (url.empty()) return nullptr;
             auto s = PostgresStorage::Open(url);
             EXPECT_TRUE(s.ok()) << s.status().message();
             return s.ok() ? std::move(s).value() : nullptr;
           }}};
}

class StorageConformance : public ::testing::TestWithParam<Backend> {
 protected:
  std::unique_ptr<Storage> Make() {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    return GetParam().make(std::string(info->name()).substr(0, std::string(info->name()).find('/')));
  }
  static SessionRecord Proposed(const std::string& id, const std::string& key, const std::string& serial) {
    SessionRecord r;
    r.id = id;
    r.session_key = key;
    r.serial = serial;
    r.header = "header of " + key;
    return r;
  }
  static CalibrationRecord Calibration(const std::string& serial, const std::string& session) {
    CalibrationRecord r;
    r.serial = serial;
    r.created_utc = "2026-12-15T00:00:00Z";
    r.session_id = session;
    r.estimator = "batch";
    r.estimator_version = "test";
    r.summary = "summary of " + session;
    r.body = R"({"made_by":")" + session + "\"}";
    return r;
  }
};

TEST_P(StorageConformance, ReadsOfAnyKindNeverHideALaterStore) {
  auto storage = Make();
  ASSERT_TRUE(storage);
  // Every read, each of which once could leave its statement (and a snapshot) active.
  const std::vector<std::pair<std::string, std::function<void(Storage&, const std::string&)>>> reads = {
      {"latest", [](Storage& s, const std::string& serial) { (void)s.GetCalibration(serial, 0); }},
      {"version 1", [](Storage& s, const std::string& serial) { (void)s.GetCalibration(serial, 1); }},
      {"versions", [](Storage& s, const std::string& serial) { (void)s.ListCalibrations(serial); }},
      {"sessions", [](Storage& s, const std::string&) { (void)s.ListSessions(); }},
      {"session", [](Storage& s, const std::string&) { (void)s.GetSession("s-1"); }},
      {"packets, stopped early",
       [](Storage& s, const std::string&) {
         (void)s.ForEachPacket(
             "s-1", [](int64_t, const std::string&) { return Status(StatusCode::kInternal, "stop"); });
       }},
  };
  bool created = false;
  ASSERT_TRUE(storage->CreateOrGetSession(Proposed("s-1", "k-1", "UNIT"), &created).ok());
  ASSERT_TRUE(storage->AppendPacket("s-1", 1, "p1", 10, 1).ok());
  ASSERT_TRUE(storage->AppendPacket("s-1", 2, "p2", 20, std::nullopt).ok());
  int version = 0;
  for (const auto& [name, read] : reads) {
    for (int round = 0; round < 2; ++round) {
      SCOPED_TRACE(name);
      read(*storage, "UNIT");
      const std::string session = fmt::format("s-cal-{}", version + 1);
      ASSERT_TRUE(storage->CreateOrGetSession(Proposed(session, session, "UNIT"), &created).ok());
      auto stored = storage->StoreCalibration(Calibration("UNIT", session), "final progress");
      ASSERT_TRUE(stored.ok()) << stored.status().message();
      EXPECT_EQ(*stored, ++version);
      auto latest = storage->GetCalibration("UNIT", 0);
      ASSERT_TRUE(latest.ok()) << latest.status().message();
      EXPECT_EQ(latest->version, version);
      EXPECT_EQ(latest->session_id, session);
      EXPECT_EQ(latest->body, R"({"made_by":")" + session + "\"}");
      EXPECT_EQ(latest->summary, "summary of " + session);
      auto list = storage->ListCalibrations("UNIT");
      ASSERT_TRUE(list.ok());
      EXPECT_EQ(list->size(), static_cast<size_t>(version));
      auto s = storage->GetSession(session);
      ASSERT_TRUE(s.ok());
      EXPECT_EQ(s->state, kStateCalibrated);
    }
  }
  if (auto* sqlite = dynamic_cast<SqliteStorage*>(storage.get())) {
    EXPECT_EQ(sqlite->ActiveReadStatements(), 0);
  }
}

TEST_P(StorageConformance, SessionsPacketsAndVersionsBehaveAsDocumented) {
  auto storage = Make();
  ASSERT_TRUE(storage);
  bool created = false;
  auto a = storage->CreateOrGetSession(Proposed("s-a", "key-a", "U1"), &created);
  ASSERT_TRUE(a.ok());
  EXPECT_TRUE(created);
  EXPECT_EQ(a->state, kStateOpen);
  EXPECT_EQ(a->last_sequence, 0);
  // The same key again is the same session, whatever id is proposed.
  auto again = storage->CreateOrGetSession(Proposed("s-other", "key-a", "U1"), &created);
  ASSERT_TRUE(again.ok());
  EXPECT_FALSE(created);
  EXPECT_EQ(again->id, "s-a");
  for (int64_t q = 1; q <= 5; ++q)
    ASSERT_TRUE(storage->AppendPacket("s-a", q, fmt::format("payload {}", q), 100 * q, q).ok());
  EXPECT_FALSE(storage->AppendPacket("s-a", 3, "again", 1, 1).ok());  // a sequence is stored once
  EXPECT_EQ(storage->GetSession("s-a")->last_sequence, 5);
  EXPECT_EQ(storage->GetSession("s-a")->last_sample_k, 500);
  EXPECT_EQ(storage->GetSession("s-a")->last_epoch_n, 5);
  EXPECT_EQ(storage->FindSessionByKey("key-a")->id, "s-a");
  EXPECT_EQ(storage->FindSessionByKey("key-none").status().code(), StatusCode::kNotFound);
  // States, with their reason and final progress.
  ASSERT_TRUE(storage->SetSessionState("s-a", kStateAbandoned, "idle", "progress bytes").ok());
  auto abandoned = storage->GetSession("s-a");
  EXPECT_EQ(abandoned->state, kStateAbandoned);
  EXPECT_EQ(abandoned->state_reason, "idle");
  EXPECT_EQ(abandoned->progress, "progress bytes");
  ASSERT_TRUE(storage->SetSessionState("s-a", kStateOpen, "", "").ok());
  EXPECT_EQ(storage->GetSession("s-a")->state, kStateOpen);
  EXPECT_EQ(storage->SetSessionState("s-nobody", kStateCancelled, "", "").code(), StatusCode::kNotFound);
  std::vector<int64_t> seen;
  ASSERT_TRUE(storage
                  ->ForEachPacket("s-a",
                                  [&](int64_t q, const std::string& p) {
                                    EXPECT_EQ(p, fmt::format("payload {}", q));
                                    seen.push_back(q);
                                    return Status::Ok();
                                  })
                  .ok());
  EXPECT_EQ(seen, (std::vector<int64_t>{1, 2, 3, 4, 5}));
  EXPECT_EQ(storage->GetSession("nobody").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(storage->GetCalibration("U1", 0).status().code(), StatusCode::kNotFound);
  EXPECT_EQ(storage->GetCalibration("U1", 3).status().code(), StatusCode::kNotFound);
  EXPECT_TRUE(storage->ListCalibrations("U1")->empty());
  // Versions per serial, concurrently stored: 1 … n, each once.
  const int n = 12;
  for (int i = 0; i < n; ++i)
    ASSERT_TRUE(
        storage->CreateOrGetSession(Proposed(fmt::format("s-{}", i), fmt::format("k-{}", i), "U2"), &created)
            .ok());
  std::vector<std::thread> threads;
  std::vector<int> versions(n, 0);
  for (int i = 0; i < n; ++i)
    threads.emplace_back([&, i] {
      auto v = storage->StoreCalibration(Calibration("U2", fmt::format("s-{}", i)), "");
      versions[static_cast<size_t>(i)] = v.ok() ? *v : -1;
    });
  for (auto& t : threads) t.join();
  std::sort(versions.begin(), versions.end());
  for (int i = 0; i < n; ++i) EXPECT_EQ(versions[static_cast<size_t>(i)], i + 1);
  EXPECT_EQ(storage->GetCalibration("U2", 0)->version, n);
  // A session's own calibration, and the list without bodies.
  auto own = storage->GetCalibrationOfSession("s-3");
  ASSERT_TRUE(own.ok());
  EXPECT_EQ(own->session_id, "s-3");
  EXPECT_EQ(own->body, R"({"made_by":"s-3"})");
  EXPECT_EQ(storage->GetSession("s-3")->state, kStateCalibrated);
  EXPECT_EQ(storage->GetCalibrationOfSession("s-a").status().code(), StatusCode::kNotFound);
  const auto listed = storage->ListCalibrations("U2");
  ASSERT_TRUE(listed.ok());
  for (const CalibrationRecord& r : *listed) {
    EXPECT_TRUE(r.body.empty());
    EXPECT_EQ(r.summary, "summary of " + r.session_id);
  }
  EXPECT_TRUE(storage->ListCalibrations("U1")->empty());  // per serial
  EXPECT_TRUE(storage->Health().writable);
}

INSTANTIATE_TEST_SUITE_P(Backends, StorageConformance, ::testing::ValuesIn(Backends()),
                         [](const auto& backend) { return backend.param.name; });

TEST(PostgresStorage, OneServerPerDatabaseAndMigratedOnce) {
  std::string error;
  const std::string url = testing::FreshPostgresDatabase("conformance_one_server", &error);
  ASSERT_FALSE(url.empty()) << error;
  auto first = PostgresStorage::Open(url);
  ASSERT_TRUE(first.ok()) << first.status().message();
  auto second = PostgresStorage::Open(url);
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(second.status().message().find("another astrocal-server uses the database"), std::string::npos)
      << second.status().message();
  first = Status(StatusCode::kInternal, "closed");  // the holder's connection closes: the lock is free
  auto again = PostgresStorage::Open(url);
  ASSERT_TRUE(again.ok()) << again.status().message();
  // Its schema is this build's, recorded once.
  pqxx::connection c(url);
  pqxx::read_transaction r(c);
  const pqxx::result v = r.exec("SELECT version FROM astrocal_schema");
  ASSERT_EQ(v.size(), 1u);
  EXPECT_EQ(v[0][0].as<int>(), PostgresStorage::SchemaVersion());
  // A password in the URL is never shown.
  auto wrong = PostgresStorage::Open("postgresql://astrocal:secret-word@127.0.0.1:1/nowhere");
  ASSERT_FALSE(wrong.ok());
  EXPECT_EQ(wrong.status().message().find("secret-word"), std::string::npos) << wrong.status().message();
  EXPECT_NE(wrong.status().message().find("astrocal:***@127.0.0.1:1/nowhere"), std::string::npos)
      << wrong.status().message();
}

TEST(SqliteStorage, OneProcessPerDatabaseAndTheLockNamesTheHolder) {
  const fs::path db = testing::TestTempDir() / "locked.db";
  auto first = SqliteStorage::Open(db.string());
  ASSERT_TRUE(first.ok()) << first.status().message();
  auto second = SqliteStorage::Open(db.string());
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.status().code(), StatusCode::kUnavailable);
  EXPECT_NE(second.status().message().find(fmt::format("pid {}", ::getpid())), std::string::npos)
      << second.status().message();
  first = Status(StatusCode::kInternal, "closed");  // the holder closes: the lock is free
  EXPECT_TRUE(SqliteStorage::Open(db.string()).ok());
}

TEST(SqliteStorage, ADatabaseOfSchemaOneIsMigratedWithItsCalibrations) {
  // A database as astrocal 0.2 wrote it: the whole document stored, "version" inside it.
  const fs::path db = testing::TestTempDir() / "schema1.db";
  fs::remove(db);
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db.c_str(), &raw), SQLITE_OK);
  const char* v1 = R"SQL(
      PRAGMA journal_mode=WAL;
      CREATE TABLE sessions (id TEXT PRIMARY KEY, session_key TEXT NOT NULL UNIQUE, serial TEXT NOT NULL,
        header BLOB NOT NULL, state TEXT NOT NULL, last_sequence INTEGER NOT NULL DEFAULT 0,
        created_utc TEXT NOT NULL, updated_utc TEXT NOT NULL);
      CREATE TABLE packets (session_id TEXT NOT NULL REFERENCES sessions(id), sequence INTEGER NOT NULL,
        payload BLOB NOT NULL, PRIMARY KEY (session_id, sequence)) WITHOUT ROWID;
      CREATE TABLE calibrations (serial TEXT NOT NULL, version INTEGER NOT NULL, created_utc TEXT NOT NULL,
        session_id TEXT NOT NULL REFERENCES sessions(id), estimator TEXT NOT NULL,
        estimator_version TEXT NOT NULL, document TEXT NOT NULL, PRIMARY KEY (serial, version));
      INSERT INTO sessions VALUES ('s-old', 'k-old', 'OLD-1', x'', 'CALIBRATED', 3, '2026-01-01T00:00:00Z',
        '2026-01-01T00:00:00Z');
      INSERT INTO calibrations VALUES ('OLD-1', 1, '2026-01-01T00:00:00Z', 's-old', 'batch', 'astrocal 0.2.0',
        '{"serial":"OLD-1","version":1,"created_utc":"2026-01-01T00:00:00Z","session_id":"s-old","estimator_version":"astrocal 0.2.0","estimator":"batch","beta_deg":[1.5,2.5,3.5],"sigma_beta_arcsec":[3,2,1]}');
      PRAGMA user_version=1;)SQL";
  ASSERT_EQ(sqlite3_exec(raw, v1, nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(raw);
  sqlite3_close(raw);
  // The converter stands for the service's (calibration_document.cpp): it keeps the body, checks the input.
  auto storage =
      SqliteStorage::Open(db.string(), [](const std::string& doc, std::string* body, std::string* summary) {
        EXPECT_NE(doc.find("\"beta_deg\":[1.5,2.5,3.5]"), std::string::npos);
        *body = R"({"estimator":"batch"})";
        *summary = "converted";
        return Status::Ok();
      });
  ASSERT_TRUE(storage.ok()) << storage.status().message();
  auto cal = (*storage)->GetCalibration("OLD-1", 1);
  ASSERT_TRUE(cal.ok()) << cal.status().message();
  EXPECT_EQ(cal->session_id, "s-old");
  EXPECT_EQ(cal->summary, "converted");
  EXPECT_EQ(cal->body, R"({"estimator":"batch"})");
  auto session = (*storage)->GetSession("s-old");
  ASSERT_TRUE(session.ok());
  EXPECT_EQ(session->last_sequence, 3);
  EXPECT_FALSE(session->last_sample_k.has_value());  // not known for sessions stored before schema 2
  EXPECT_EQ((*storage)->GetCalibrationOfSession("s-old")->version, 1);
}

TEST(SqliteStorage, ANewerSchemaIsRefusedWithAMessage) {
  const fs::path db = testing::TestTempDir() / "newer.db";
  {
    auto s = SqliteStorage::Open(db.string());
    ASSERT_TRUE(s.ok());
  }
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db.c_str(), &raw), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(raw, "PRAGMA user_version=99", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(raw);
  auto s = SqliteStorage::Open(db.string());
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().message().find("newer than this astrocal-server knows"), std::string::npos);
}

}  // namespace
}  // namespace astrocal::server
