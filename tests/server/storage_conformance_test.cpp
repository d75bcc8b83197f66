// The Storage interface's promises, checked in process against each backend: every committed write visible
// to the next read whatever was read before, versions assigned 1, 2, … per serial inside the transaction, a
// session's packets in order, nothing left active between calls, and one process per SQLite database.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <functional>
#include <memory>
#include <thread>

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
  return {{"sqlite", [](const std::string& tag) -> std::unique_ptr<Storage> {
             const fs::path db = testing::TestTempDir() / ("conformance-" + tag + ".db");
             fs::remove(db);
             auto s = SqliteStorage::Open(db.string());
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
    r.document = R"({"serial":")" + serial + R"(","version":null,"session_id":")" + session + "\"}";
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
  ASSERT_TRUE(storage->AppendPacket("s-1", 1, "p1").ok());
  ASSERT_TRUE(storage->AppendPacket("s-1", 2, "p2").ok());
  int version = 0;
  for (const auto& [name, read] : reads) {
    for (int round = 0; round < 2; ++round) {
      SCOPED_TRACE(name);
      read(*storage, "UNIT");
      const std::string session = fmt::format("s-cal-{}", version + 1);
      ASSERT_TRUE(storage->CreateOrGetSession(Proposed(session, session, "UNIT"), &created).ok());
      auto stored = storage->StoreCalibration(Calibration("UNIT", session));
      ASSERT_TRUE(stored.ok()) << stored.status().message();
      EXPECT_EQ(*stored, ++version);
      auto latest = storage->GetCalibration("UNIT", 0);
      ASSERT_TRUE(latest.ok()) << latest.status().message();
      EXPECT_EQ(latest->version, version);
      EXPECT_EQ(latest->session_id, session);
      EXPECT_NE(latest->document.find(fmt::format("\"version\":{}", version)), std::string::npos)
          << latest->document;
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
    ASSERT_TRUE(storage->AppendPacket("s-a", q, fmt::format("payload {}", q)).ok());
  EXPECT_FALSE(storage->AppendPacket("s-a", 3, "again").ok());  // a sequence is stored once
  EXPECT_EQ(storage->GetSession("s-a")->last_sequence, 5);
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
      auto v = storage->StoreCalibration(Calibration("U2", fmt::format("s-{}", i)));
      versions[static_cast<size_t>(i)] = v.ok() ? *v : -1;
    });
  for (auto& t : threads) t.join();
  std::sort(versions.begin(), versions.end());
  for (int i = 0; i < n; ++i) EXPECT_EQ(versions[static_cast<size_t>(i)], i + 1);
  EXPECT_EQ(storage->GetCalibration("U2", 0)->version, n);
  EXPECT_TRUE(storage->ListCalibrations("U1")->empty());  // per serial
  EXPECT_TRUE(storage->Health().writable);
}

INSTANTIATE_TEST_SUITE_P(Backends, StorageConformance, ::testing::ValuesIn(Backends()),
                         [](const auto& backend) { return backend.param.name; });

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
