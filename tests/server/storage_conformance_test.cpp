// The Storage interface's promises, checked in process against each backend: every committed write visible
// to the next read whatever was read before, versions assigned 1, 2, … per serial inside the transaction, a
// session's packets in order, nothing left active between calls, and one process per SQLite database.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <condition_variable>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <pqxx/pqxx>
#include <random>
#include <set>
#include <thread>

#include "memory_storage.h"
#include "postgres_cluster.h"
#include "postgres_storage.h"
#include "reasons.h"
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
    r.calibration = std::string("calibration of \0", 16) + session;  // bytes: a NUL inside them too
    return r;
  }
};

// The group commit (issue 24, item 6): many sessions' packets in flight at once, each answered once and only
// after its commit, read back whole; a packet of no session in the same batches is answered as such and
// stores nothing, and does not take the others with it.
TEST_P(StorageConformance, PacketsOfManySessionsInFlightAtOnceAreEachAnsweredAfterTheirCommit) {
  auto storage = Make();
  ASSERT_TRUE(storage);
  constexpr int kSessions = 40, kPackets = 25;
  bool created = false;
  for (int i = 0; i < kSessions; ++i)
    ASSERT_TRUE(
        storage->CreateOrGetSession(Proposed(fmt::format("s-{}", i), fmt::format("k-{}", i), "U"), &created)
            .ok());
  std::mutex mutex;
  std::condition_variable cv;
  std::vector<int> answered(kSessions + 1, 0);
  std::vector<std::string> errors;
  // One packet of each session in flight at a time (as the session layer sends them), all sessions at once;
  // the next packet of a session goes out from its predecessor's answer.
  std::function<void(int, int)> send = [&](int i, int q) {
    const std::string id = i < kSessions ? fmt::format("s-{}", i) : "s-none";
    storage->AppendPacketAsync(id, q, fmt::format("payload {} {}", i, q), 20 * q, q / 5, std::nullopt,
                               [&, i, q, id](Status st) {
                                 std::unique_lock<std::mutex> lock(mutex);
                                 ++answered[static_cast<size_t>(i)];
                                 if (i < kSessions && !st.ok()) errors.push_back(id + ": " + st.ToString());
                                 if (i == kSessions && st.code() != StatusCode::kNotFound)
                                   errors.push_back("a packet of no session: " + st.ToString());
                                 lock.unlock();
                                 cv.notify_all();
                                 if (q < kPackets) send(i, q + 1);
                               });
  };
  for (int i = 0; i <= kSessions; ++i) send(i, 1);
  {
    std::unique_lock<std::mutex> lock(mutex);
    ASSERT_TRUE(cv.wait_for(lock, std::chrono::seconds(60), [&] {
      return std::all_of(answered.begin(), answered.end(), [](int n) { return n == kPackets; });
    })) << "not every packet was answered";
    EXPECT_TRUE(errors.empty()) << errors.front();
  }
  for (int i = 0; i < kSessions; ++i) {
    const std::string id = fmt::format("s-{}", i);
    auto r = storage->GetSession(id);
    ASSERT_TRUE(r.ok());
    EXPECT_EQ(r->last_sequence, kPackets);
    EXPECT_EQ(r->last_sample_k, 20 * kPackets);
    EXPECT_EQ(r->last_epoch_n, kPackets / 5);
    int64_t next = 1;
    ASSERT_TRUE(storage
                    ->ForEachPacket(id,
                                    [&](int64_t q, const std::string& payload) {
                                      EXPECT_EQ(q, next);
                                      EXPECT_EQ(payload, fmt::format("payload {} {}", i, q));
                                      ++next;
                                      return Status::Ok();
                                    })
                    .ok());
    EXPECT_EQ(next, kPackets + 1);
  }
}

TEST_P(StorageConformance, ReadsOfAnyKindNeverHideALaterStore) {
  auto storage = Make();
  ASSERT_TRUE(storage);
  // Every read, each of which once could leave its statement (and a snapshot) active.
  const std::vector<std::pair<std::string, std::function<void(Storage&, const std::string&)>>> reads = {
      {"latest", [](Storage& s, const std::string& serial) { (void)s.GetCalibration(serial, 0); }},
      {"version 1", [](Storage& s, const std::string& serial) { (void)s.GetCalibration(serial, 1); }},
      {"versions", [](Storage& s, const std::string& serial) { (void)s.ListCalibrations(serial); }},
      {"sessions", [](Storage& s, const std::string&) { (void)s.ListSessions(SessionQuery{}); }},
      {"units of an IMU type",
       [](Storage& s, const std::string&) { (void)s.LatestCalibrationsOfImuType("type A", "OTHER", 5); }},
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
      EXPECT_EQ(latest->calibration, std::string("calibration of \0", 16) + session);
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

TEST_P(StorageConformance, UnitsOfAnImuTypeAreTheLatestOfEachOtherSerialNewestFirst) {
  // Random stores over 5 serials and 2 types (a serial may change type), checked after each against a model
  // (every fifth leaving no serial out, as a type's statistics ask):
  // the stores in order; per serial its latest; the answer: serials whose latest has the type, newest first.
  auto storage = Make();
  ASSERT_TRUE(storage);
  std::mt19937 rng(17);
  std::vector<std::pair<std::string, std::string>> stores;  // (serial, type) in order
  bool created = false;
  for (int n = 1; n <= 40; ++n) {
    const std::string serial = fmt::format("U{}", rng() % 5), type = rng() % 3 == 0 ? "type B" : "type A";
    const std::string session = fmt::format("s-{}", n);
    ASSERT_TRUE(storage->CreateOrGetSession(Proposed(session, session, serial), &created).ok());
    CalibrationRecord r = Calibration(serial, session);
    r.imu_type = type;
    ASSERT_TRUE(storage->StoreCalibration(r, "final progress").ok());
    stores.emplace_back(serial, type);
    // other "" (no serial left out) is what a type's statistics ask (SPEC §20): every unit of the type.
    const std::string asked = rng() % 2 ? "type A" : "type B",
                      other = n % 5 == 0 ? std::string() : fmt::format("U{}", rng() % 6);
    const int limit = 1 + static_cast<int>(rng() % 4);
    std::vector<std::string> want;
    std::set<std::string> seen;
    for (auto it = stores.rbegin(); it != stores.rend() && static_cast<int>(want.size()) < limit; ++it)
      if (seen.insert(it->first).second && it->first != other && it->second == asked)
        want.push_back(it->first);
    auto got = storage->LatestCalibrationsOfImuType(asked, other, limit);
    ASSERT_TRUE(got.ok()) << got.status().message();
    std::vector<std::string> serials;
    for (const CalibrationRecord& c : *got) {
      serials.push_back(c.serial);
      auto latest = storage->GetCalibration(c.serial, 0);
      ASSERT_TRUE(latest.ok());
      EXPECT_EQ(c.version, latest->version) << c.serial;
      EXPECT_EQ(c.calibration, latest->calibration);
    }
    EXPECT_EQ(serials, want) << "after store " << n << ", " << asked << " other than " << other;
  }
  // No type, or no room: nothing (calibrations stored before issue 17 have no type and are never pooled).
  EXPECT_TRUE(storage->LatestCalibrationsOfImuType("", "X", 5)->empty());
  EXPECT_TRUE(storage->LatestCalibrationsOfImuType("type A", "X", 0)->empty());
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
  // A session's own calibration, and the list with every calibration whole.
  auto own = storage->GetCalibrationOfSession("s-3");
  ASSERT_TRUE(own.ok());
  EXPECT_EQ(own->session_id, "s-3");
  EXPECT_EQ(own->calibration, std::string("calibration of \0", 16) + "s-3");
  EXPECT_EQ(storage->GetSession("s-3")->state, kStateCalibrated);
  EXPECT_EQ(storage->GetCalibrationOfSession("s-a").status().code(), StatusCode::kNotFound);
  const auto listed = storage->ListCalibrations("U2");
  ASSERT_TRUE(listed.ok());
  for (const CalibrationRecord& r : *listed)
    EXPECT_EQ(r.calibration, std::string("calibration of \0", 16) + r.session_id);
  EXPECT_TRUE(storage->ListCalibrations("U1")->empty());  // per serial
  EXPECT_TRUE(storage->Health().writable);
}

INSTANTIATE_TEST_SUITE_P(Backends, StorageConformance, ::testing::ValuesIn(Backends()),
                         [](const auto& backend) { return backend.param.name; });

SessionRecord ProposedSession(const std::string& id, const std::string& key) {
  SessionRecord r;
  r.id = id;
  r.session_key = key;
  r.serial = "U-" + key;
  r.header = "header of " + key;
  return r;
}

TEST(PostgresStorage, SeveralServersShareADatabaseMigratedOnce) {
  std::string error;
  const std::string url = testing::FreshPostgresDatabase("conformance_shared", &error);
  ASSERT_FALSE(url.empty()) << error;
  auto first = PostgresStorage::Open(url);
  ASSERT_TRUE(first.ok()) << first.status().message();
  auto second = PostgresStorage::Open(url);
  ASSERT_TRUE(second.ok()) << second.status().message();
  EXPECT_TRUE((*first)->Shared());
  EXPECT_NE((*first)->NodeName(), (*second)->NodeName());
  // Its schema is this build's, recorded once.
  pqxx::connection c(url);
  {
    pqxx::read_transaction r(c);
    const pqxx::result v = r.exec("SELECT version FROM astrocal_schema");
    ASSERT_EQ(v.size(), 1u);
    EXPECT_EQ(v[0][0].as<int>(), PostgresStorage::SchemaVersion());
  }
  // A password in the URL is never shown.
  auto wrong = PostgresStorage::Open("postgresql://astrocal:secret-word@127.0.0.1:1/nowhere");
  ASSERT_FALSE(wrong.ok());
  EXPECT_EQ(wrong.status().message().find("secret-word"), std::string::npos) << wrong.status().message();
  EXPECT_NE(wrong.status().message().find("astrocal:***@127.0.0.1:1/nowhere"), std::string::npos)
      << wrong.status().message();
}

// Issue 15, part 2: a session is written by the server that holds it, and taken over only from one that is
// gone. Every refusal happens in the write's own transaction.
TEST(PostgresStorage, ASessionIsWrittenByItsHolderAndTakenOverOnlyWhenTheHolderIsGone) {
  std::string error;
  const std::string url = testing::FreshPostgresDatabase("conformance_holder", &error);
  ASSERT_FALSE(url.empty()) << error;
  auto a = PostgresStorage::Open(url);
  auto b = PostgresStorage::Open(url);
  ASSERT_TRUE(a.ok() && b.ok());
  bool created = false;
  ASSERT_TRUE((*a)->CreateOrGetSession(ProposedSession("s-held", "held"), &created).ok());
  ASSERT_TRUE(created);
  ASSERT_TRUE((*a)->AppendPacket("s-held", 1, "one", 10, std::nullopt).ok());
  // B may read it, but neither write it nor take it while A lives.
  EXPECT_EQ((*b)->GetSession("s-held")->last_sequence, 1);
  const Status refused = (*b)->AppendPacket("s-held", 2, "two", 20, std::nullopt);
  EXPECT_TRUE(HeldElsewhere(refused)) << refused.ToString();
  EXPECT_NE(refused.message().find((*a)->NodeName()), std::string::npos) << refused.message();
  EXPECT_TRUE(HeldElsewhere((*b)->SetSessionState("s-held", kStateCancelled, "by B", "")));
  CalibrationRecord cal;
  cal.serial = "U-held";
  cal.session_id = "s-held";
  EXPECT_TRUE(HeldElsewhere((*b)->StoreCalibration(cal, "").status()));
  auto claim = (*b)->ClaimSession("s-held");
  ASSERT_FALSE(claim.ok());
  EXPECT_TRUE(HeldElsewhere(claim.status())) << claim.status().ToString();
  EXPECT_EQ((*b)->ClaimSession("s-none").status().code(), StatusCode::kNotFound);
  EXPECT_EQ((*b)->AppendPacket("s-none", 1, "x", 1, std::nullopt).code(), StatusCode::kNotFound);
  EXPECT_EQ(*(*a)->HeldOpenSessions(), std::vector<std::string>{"s-held"});
  EXPECT_TRUE((*b)->HeldOpenSessions()->empty());
  EXPECT_TRUE((*b)->Health().writable);  // a refusal is no failure of the database

  // A's connection that holds its lock dies (as when its machine is cut off) while A's pool lives on: B takes
  // the session over, with what A committed, and A's next write is refused. (A's watchdog is paused, so that
  // it does not connect again and take its lock back before B looks: the test waits for the state it needs.)
  const std::string a_name = (*a)->NodeName();
  (*a)->PauseLeaseForTest(true);
  {
    pqxx::connection admin(url);
    pqxx::nontransaction n(admin);
    const pqxx::result killed = n.exec_params(
        "SELECT pg_terminate_backend(pid) FROM pg_locks WHERE locktype = 'advisory' AND granted AND "
        "objsubid = 2 AND classid = hashtext('astrocal server')::oid AND objid = hashtext($1)::oid",
        a_name);
    ASSERT_EQ(killed.size(), 1u);
  }
  std::string previous;
  Result<SessionRecord> taken = Status(StatusCode::kInternal, "not tried");
  for (int i = 0; i < 500 && !taken.ok(); ++i) {  // the terminated backend lets go within moments
    taken = (*b)->ClaimSession("s-held", &previous);
    if (!taken.ok()) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ASSERT_TRUE(taken.ok()) << taken.status().ToString();
  EXPECT_EQ(previous, a_name);
  EXPECT_EQ(taken->last_sequence, 1);
  EXPECT_EQ(taken->last_sample_k, 10);
  const Status late = (*a)->AppendPacket("s-held", 2, "two from A", 20, std::nullopt);
  EXPECT_TRUE(HeldElsewhere(late)) << late.ToString();
  EXPECT_NE(late.message().find((*b)->NodeName()), std::string::npos) << late.message();
  EXPECT_TRUE((*a)->HeldOpenSessions()->empty());
  ASSERT_TRUE((*b)->AppendPacket("s-held", 2, "two from B", 20, std::nullopt).ok());
  std::vector<std::string> stored;
  ASSERT_TRUE((*b)->ForEachPacket("s-held",
                                  [&](int64_t, const std::string& payload) {
                                    stored.push_back(payload);
                                    return Status::Ok();
                                  })
                  .ok());
  EXPECT_EQ(stored, (std::vector<std::string>{"one", "two from B"}));
  // A connects again (its watchdog) and holds its lock again: B's session stays B's while B lives...
  (*a)->PauseLeaseForTest(false);
  for (int i = 0; i < 300; ++i) {
    pqxx::connection probe(url);
    pqxx::read_transaction r(probe);
    if (r.exec_params1("SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' AND granted AND objsubid = "
                       "2 AND objid = hashtext($1)::oid",
                       a_name)[0]
            .as<int>() == 1)
      break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(HeldElsewhere((*a)->ClaimSession("s-held").status()));
  // ...and is A's again once B is gone. Whoever holds it, versions per serial go on from the largest.
  cal.created_utc = "2026-12-15T00:00:00Z";
  cal.estimator = "batch";
  cal.estimator_version = "test";
  bool made = false;
  ASSERT_TRUE((*b)->CreateOrGetSession(ProposedSession("s-other", "other"), &made).ok());
  CalibrationRecord other = cal;
  other.session_id = "s-other";
  ASSERT_EQ(*(*b)->StoreCalibration(other, ""), 1);
  b = Status(StatusCode::kInternal, "closed");
  auto back = (*a)->ClaimSession("s-held", &previous);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->last_sequence, 2);
  EXPECT_EQ(*(*a)->StoreCalibration(cal, ""), 2);
  EXPECT_EQ((*a)->GetSession("s-held")->state, kStateCalibrated);
  // An ended session is ended for every server: no second calibration, even by its holder; another server may
  // store the summary of the same state, but never change it (CALIBRATED is never left).
  const auto twice = (*a)->StoreCalibration(cal, "");
  EXPECT_EQ(twice.status().code(), StatusCode::kFailedPrecondition) << twice.status().ToString();
  auto c = PostgresStorage::Open(url);
  ASSERT_TRUE(c.ok());
  EXPECT_FALSE((*c)->SetSessionState("s-held", kStateAbandoned, "stale", "").ok());
  EXPECT_FALSE((*a)->SetSessionState("s-held", kStateCancelled, "by its holder", "").ok());
  EXPECT_TRUE((*c)->SetSessionState("s-held", kStateCalibrated, "", "a summary").ok());
  EXPECT_EQ((*c)->GetSession("s-held")->state, kStateCalibrated);
  EXPECT_EQ((*c)->ListCalibrations("U-held")->size(), 2u);
}

// Issue 23, item 3: a frozen node (its process stopped, its connections alive, so its lock held) loses its
// sessions once its lease has expired by the database's clock, and fences itself before that: it acknowledges
// nothing the taker might not see.
TEST(PostgresStorage, AFrozenNodesLeaseExpiresAndItStopsWritingBeforeItsSessionsAreTaken) {
  std::string error;
  const std::string url = testing::FreshPostgresDatabase("conformance_lease", &error);
  ASSERT_FALSE(url.empty()) << error;
  auto a = PostgresStorage::Open(url, 2, /*lease_s=*/2.0);
  auto b = PostgresStorage::Open(url, 2, /*lease_s=*/2.0);
  ASSERT_TRUE(a.ok() && b.ok());
  bool created = false;
  ASSERT_TRUE((*a)->CreateOrGetSession(ProposedSession("s-frozen", "frozen"), &created).ok());
  ASSERT_TRUE((*a)->AppendPacket("s-frozen", 1, "one", 10, std::nullopt).ok());
  EXPECT_TRUE(HeldElsewhere((*b)->ClaimSession("s-frozen").status()));
  // A stops renewing (as under SIGSTOP): its advisory lock stays held all along.
  (*a)->PauseLeaseForTest(true);
  const auto paused_at = std::chrono::steady_clock::now();
  // Within its lease less the margin A still writes; after it, A refuses by its own clock, before the lease
  // can have expired in the database.
  Status fenced = Status::Ok();
  int64_t sequence = 2;
  while (fenced.ok() && std::chrono::steady_clock::now() - paused_at < std::chrono::seconds(10)) {
    fenced = (*a)->AppendPacket("s-frozen", sequence, "more", 10 + sequence, std::nullopt);
    if (fenced.ok()) ++sequence;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_FALSE(fenced.ok());
  EXPECT_EQ(fenced.reason(), reason::kLeaseLapsed) << fenced.ToString();
  EXPECT_FALSE((*a)->Health().writable);
  // B takes the session over once A's lease has expired (its lock is still held: A's process lives), with
  // every packet A stored and no other.
  Result<SessionRecord> taken = Status(StatusCode::kInternal, "not tried");
  std::string previous;
  for (int i = 0; i < 200 && !taken.ok(); ++i) {
    taken = (*b)->ClaimSession("s-frozen", &previous);
    if (!taken.ok()) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_TRUE(taken.ok()) << taken.status().ToString();
  EXPECT_EQ(previous, (*a)->NodeName());
  // The refused write either stopped at the first fence (nothing stored) or passed it, committed, and found
  // the lease lapsed when its answer came back: then it is stored but unacknowledged, and says so; the
  // station learns it from OpenSession. Either way nothing acknowledged is missing and nothing unknown is
  // claimed.
  if (taken->last_sequence == sequence) {
    EXPECT_NE(fenced.message().find("it may have been stored"), std::string::npos) << fenced.ToString();
    ++sequence;
  } else {
    EXPECT_EQ(taken->last_sequence, sequence - 1);
  }
  // A wakes up: it renews its lease (health comes back), and its next write finds the session taken.
  (*a)->PauseLeaseForTest(false);
  for (int i = 0; i < 100 && !(*a)->Health().writable; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_TRUE((*a)->Health().writable);
  const Status late = (*a)->AppendPacket("s-frozen", sequence, "from A", 99, std::nullopt);
  EXPECT_TRUE(HeldElsewhere(late)) << late.ToString();
  ASSERT_TRUE((*b)->AppendPacket("s-frozen", sequence, "from B", 99, std::nullopt).ok());
  int64_t stored = 0;
  ASSERT_TRUE((*b)->ForEachPacket("s-frozen",
                                  [&](int64_t, const std::string&) {
                                    ++stored;
                                    return Status::Ok();
                                  })
                  .ok());
  EXPECT_EQ(stored, sequence);
}

// Issue 23, item 1 on PostgreSQL: a database dropped and made again under a running node (its connections
// cut) is not written to: the node finds, when it connects again, that its tables are not the ones it opened.
TEST(PostgresStorage, ADatabaseDroppedAndMadeAgainUnderANodeIsNotWrittenTo) {
  std::string error;
  const std::string url = testing::FreshPostgresDatabase("conformance_remade", &error);
  ASSERT_FALSE(url.empty()) << error;
  auto a = PostgresStorage::Open(url, 2, 10.0);
  ASSERT_TRUE(a.ok());
  bool created = false;
  ASSERT_TRUE((*a)->CreateOrGetSession(ProposedSession("s-remade", "remade"), &created).ok());
  ASSERT_TRUE((*a)->AppendPacket("s-remade", 1, "one", 10, std::nullopt).ok());
  ASSERT_FALSE(testing::FreshPostgresDatabase("conformance_remade", &error).empty()) << error;
  for (int i = 0; i < 200 && (*a)->Health().writable; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  const StorageHealth health = (*a)->Health();
  EXPECT_FALSE(health.writable);
  EXPECT_NE(health.reason.find("was dropped and made again"), std::string::npos) << health.reason;
  const Status refused = (*a)->AppendPacket("s-remade", 2, "two", 20, std::nullopt);
  EXPECT_EQ(refused.reason(), reason::kDatabaseLost) << refused.ToString();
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
  // The converter stands for the service's (calibration_document.cpp): the document of schema 1 reaches it
  // whole (through schema 2's body), once, and its message is what is stored.
  int converted = 0;
  auto storage = SqliteStorage::Open(db.string(), [&](const std::string& doc, std::string* message) {
    EXPECT_NE(doc.find("\"beta_deg\":[1.5,2.5,3.5]"), std::string::npos);
    ++converted;
    *message = "converted";
    return Status::Ok();
  });
  ASSERT_TRUE(storage.ok()) << storage.status().message();
  EXPECT_EQ(converted, 1);
  auto cal = (*storage)->GetCalibration("OLD-1", 1);
  ASSERT_TRUE(cal.ok()) << cal.status().message();
  EXPECT_EQ(cal->session_id, "s-old");
  EXPECT_EQ(cal->calibration, "converted");
  auto session = (*storage)->GetSession("s-old");
  ASSERT_TRUE(session.ok());
  EXPECT_EQ(session->last_sequence, 3);
  EXPECT_FALSE(session->last_sample_k.has_value());  // not known for sessions stored before schema 2
  EXPECT_EQ((*storage)->GetCalibrationOfSession("s-old")->version, 1);
}

// Schema 5 → 6 (issue 24): the packets move into a rowid table; each session's last packet takes where its
// data end from the session's row, and every packet and every figure read back is as before.
TEST(SqliteStorage, ADatabaseOfSchemaFiveKeepsItsPacketsAndTheirEndsWhenMigrated) {
  const fs::path db = testing::TestTempDir() / "schema5.db";
  fs::remove(db);
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db.c_str(), &raw), SQLITE_OK);
  const char* v5 = R"SQL(
      PRAGMA journal_mode=WAL;
      CREATE TABLE sessions (id TEXT PRIMARY KEY, session_key TEXT NOT NULL UNIQUE, serial TEXT NOT NULL,
        header BLOB NOT NULL, state TEXT NOT NULL, last_sequence INTEGER NOT NULL DEFAULT 0,
        created_utc TEXT NOT NULL, updated_utc TEXT NOT NULL, state_reason TEXT NOT NULL DEFAULT '',
        last_sample_k INTEGER, last_epoch_n INTEGER, progress BLOB NOT NULL DEFAULT x'',
        audit BLOB NOT NULL DEFAULT x'', owner TEXT NOT NULL DEFAULT '');
      CREATE TABLE packets (session_id TEXT NOT NULL REFERENCES sessions(id), sequence INTEGER NOT NULL,
        payload BLOB NOT NULL, PRIMARY KEY (session_id, sequence)) WITHOUT ROWID;
      CREATE TABLE calibrations (serial TEXT NOT NULL, version INTEGER NOT NULL, created_utc TEXT NOT NULL,
        session_id TEXT NOT NULL REFERENCES sessions(id), estimator TEXT NOT NULL,
        estimator_version TEXT NOT NULL, summary BLOB NOT NULL, body TEXT NOT NULL, imu_type TEXT NOT NULL
        DEFAULT '', PRIMARY KEY (serial, version));
      CREATE TABLE server_probe (id INTEGER PRIMARY KEY CHECK (id = 1), written_utc TEXT NOT NULL);
      INSERT INTO sessions (id, session_key, serial, header, state, last_sequence, created_utc, updated_utc,
        last_sample_k, last_epoch_n) VALUES
        ('s-a', 'k-a', 'A-1', x'', 'OPEN', 3, '2026-01-01T00:00:00Z', '2026-01-01T00:03:00Z', 299, 7),
        ('s-b', 'k-b', 'B-1', x'', 'OPEN', 0, '2026-01-01T00:00:00Z', '2026-01-01T00:00:00Z', NULL, NULL);
      INSERT INTO packets VALUES ('s-a', 3, x'0303'), ('s-a', 1, x'01'), ('s-a', 2, x'0202');
      PRAGMA user_version=5;)SQL";
  ASSERT_EQ(sqlite3_exec(raw, v5, nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(raw);
  sqlite3_close(raw);
  auto storage = SqliteStorage::Open(db.string());
  ASSERT_TRUE(storage.ok()) << storage.status().message();
  auto a = (*storage)->GetSession("s-a");
  ASSERT_TRUE(a.ok()) << a.status().message();
  EXPECT_EQ(a->last_sequence, 3);
  EXPECT_EQ(a->last_sample_k, 299);
  EXPECT_EQ(a->last_epoch_n, 7);
  EXPECT_EQ(a->updated_utc, "2026-01-01T00:03:00Z");
  std::vector<std::pair<int64_t, std::string>> packets;
  ASSERT_TRUE((*storage)
                  ->ForEachPacket("s-a",
                                  [&](int64_t seq, const std::string& payload) {
                                    packets.emplace_back(seq, payload);
                                    return Status::Ok();
                                  })
                  .ok());
  const std::vector<std::pair<int64_t, std::string>> expected = {
      {1, "\x01"}, {2, "\x02\x02"}, {3, "\x03\x03"}};
  EXPECT_EQ(packets, expected);
  auto b = (*storage)->GetSession("s-b");
  ASSERT_TRUE(b.ok());
  EXPECT_EQ(b->last_sequence, 0);
  EXPECT_FALSE(b->last_sample_k.has_value());
  // The next packet is the head: its ends are the session's; a packet of no session is refused as such.
  ASSERT_TRUE((*storage)->AppendPacket("s-b", 1, "one", 19, 0).ok());
  b = (*storage)->GetSession("s-b");
  EXPECT_EQ(b->last_sequence, 1);
  EXPECT_EQ(b->last_sample_k, 19);
  EXPECT_EQ(b->last_epoch_n, 0);
  EXPECT_GT(b->updated_utc, "2026-01-01T00:00:00Z");
  const Status orphan = (*storage)->AppendPacket("s-none", 1, "x", 1, std::nullopt);
  EXPECT_EQ(orphan.code(), StatusCode::kNotFound) << orphan.ToString();
  EXPECT_FALSE((*storage)->AppendPacket("s-b", 1, "again", 19, 0).ok());  // a sequence is stored once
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
