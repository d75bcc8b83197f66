// PostgreSQL behind the Storage interface (issue 15, part 1): chosen by `--db postgresql://…` (a plain path
// stays SQLite). The same promises as SQLite (docs/ROBUSTNESS.md; storage_conformance_test runs against
// both): each write is one transaction, committed before it returns; every committed write is visible to the
// next read; calibration versions are assigned inside the transaction that stores them (serialised per serial
// by an advisory lock, and unique by the primary key), so they increase strictly whoever stores them.
//
// Several astrocal-servers may share one database (issue 15, part 2; issue 23, item 3). Each has a name
// (host/pid/random) and a lease with a deadline: a row of table `nodes` whose `lease_until` it renews every
// second on a connection of its own (by the database's clock: one clock for every node), which also holds an
// advisory lock of its name while the server lives (PostgreSQL frees it at once when the server dies). Each
// session row names its holder; every write to an OPEN session checks in its own statement that this server
// holds it and that its lease has not expired, and a server takes a session over (ClaimSession) only when its
// holder is gone: its lock free, or its lease expired (a node frozen by SIGSTOP, a machine cut off). A server
// that could not renew its lease stops acknowledging before it can have expired (it fences itself: a write
// that returns after that is answered UNAVAILABLE, though stored). Versioned migrations (table
// astrocal_schema) run under an advisory lock, so nodes starting together migrate once.
#pragma once

#include <atomic>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <pqxx/connection>
#include <string>
#include <thread>
#include <vector>

#include "storage.h"
#include "write_queue.h"

namespace astrocal::server {

// Whether --db names a PostgreSQL database ("postgresql://…" or "postgres://…").
bool IsPostgresUrl(const std::string& db);
// The URL as it may be shown (logs, the "listening" line, /healthz): its password replaced by "***". Any
// other text is returned as it is.
std::string WithoutPassword(const std::string& url);

// Migration i (0 … SchemaVersion() − 1): the SQL that takes the schema from version i to i + 1.
const char* PostgresMigration(int i);

class PostgresStorage final : public Storage {
 public:
  // Connects (the URL is libpq's: postgresql://user@host:port/dbname?…), migrates, takes the database's
  // server lock. Errors name the URL without its password and say what to do.
  // lease_s: cluster.lease_s, how long this server's hold on its sessions lasts without a renewal.
  // owner_of_audit: the token that opened a session, from its stored audit trail (for the sessions stored
  // before migration 4; see SqliteStorage::OwnerOfAudit); convert_document: a stored document into its
  // calibration's message (the calibrations stored before migration 5; see DocumentConverter).
  static Result<std::unique_ptr<PostgresStorage>> Open(
      const std::string& url, int connections = 4, double lease_s = 10.0,
      std::function<std::string(const std::string& audit)> owner_of_audit = nullptr,
      DocumentConverter convert_document = nullptr);
  ~PostgresStorage() override;
  PostgresStorage(const PostgresStorage&) = delete;
  PostgresStorage& operator=(const PostgresStorage&) = delete;

  Result<SessionRecord> CreateOrGetSession(const SessionRecord& proposed, bool* created) override;
  Result<SessionRecord> FindSessionByKey(const std::string& session_key) override;
  Status AppendPacket(const std::string& session_id, int64_t sequence, const std::string& payload,
                      std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                      const std::optional<std::string>& audit = std::nullopt) override;
  // Into the group commit of the writer threads (postgres_writer.cpp).
  void AppendPacketAsync(const std::string& session_id, int64_t sequence, std::string payload,
                         std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                         std::optional<std::string> audit, WriteDone done) override;
  Status SetSessionState(const std::string& session_id, const std::string& state, const std::string& reason,
                         const std::string& progress,
                         const std::optional<std::string>& audit = std::nullopt) override;
  Result<int> StoreCalibration(const CalibrationRecord& record, const std::string& progress,
                               const std::optional<std::string>& audit = std::nullopt) override;
  Result<SessionRecord> GetSession(const std::string& session_id) override;
  Result<SessionPage> ListSessions(const SessionQuery& query) override;
  Result<std::string> PacketPayload(const std::string& session_id, int64_t sequence) override;
  Status ForEachPacket(
      const std::string& session_id,
      const std::function<Status(int64_t sequence, const std::string& payload)>& visit) override;
  Result<CalibrationRecord> GetCalibration(const std::string& serial, int version) override;
  Result<CalibrationRecord> GetCalibrationOfSession(const std::string& session_id) override;
  Result<std::vector<CalibrationRecord>> ListCalibrations(const std::string& serial) override;
  Result<std::vector<CalibrationRecord>> LatestCalibrationsOfImuType(const std::string& imu_type,
                                                                     const std::string& other_than_serial,
                                                                     int limit) override;
  StorageHealth Health() const override;
  bool Shared() const override { return true; }
  std::string NodeName() const override { return node_; }
  Result<SessionRecord> ClaimSession(const std::string& session_id,
                                     std::string* previous_holder = nullptr) override;
  Status ReleaseSession(const std::string& session_id) override;
  Result<std::vector<std::string>> HeldOpenSessions() override;
  Result<std::vector<std::string>> IdleOpenSessions(double idle_s) override;

  // The schema version of this build's migrations.
  static int SchemaVersion();

  // For tests: the watchdog stops renewing the lease and keeping the lock's connection (as in a node frozen
  // by SIGSTOP), and starts again.
  void PauseLeaseForTest(bool paused);

 private:
  explicit PostgresStorage(std::string url);
  class Lease;  // a pooled connection, borrowed for one call
  // Runs `body` on a pooled connection; a lost connection is made again at the next call. `write` calls
  // set the health (unwritable after a failure of the database, writable after a success).
  template <typename Body>
  auto Run(const char* what, bool write, Body body) -> decltype(body(std::declval<pqxx::connection&>()));
  Status Failure(const char* what, const std::exception& e, bool write);
  // Connects lock_connection_ and takes this server's lock on it.
  void HoldNodeLock();
  // The lease renewed on lock_connection_ (by the database's clock), and the database checked to be the one
  // opened: true when renewed.
  bool RenewLease();
  // Every renew interval: the lease renewed (the lock's connection made again, and the lock taken again,
  // when it was lost); health follows (a renewal is the small write that proves the database writable).
  void Watchdog();
  // OK while this server's lease is valid by its own clock (with a margin); else UNAVAILABLE saying so.
  Status Fence(const char* what) const;
  // A write, fenced before and after (an answer that comes after the lease can have expired is not an
  // acknowledgement).
  template <typename Body>
  auto Write(const char* what, Body body) -> decltype(body(std::declval<pqxx::connection&>()));

  // The group commit of packets (postgres_writer.cpp).
  static constexpr int kWriters = 2;
  static constexpr size_t kMaxBatchWrites = 256;
  static constexpr int64_t kMaxBatchBytes = 8ll << 20;
  static constexpr size_t kMaxQueuedWrites = 50000;  // back-pressure, as SQLite's
  static constexpr int64_t kMaxQueuedBytes = 256ll << 20;
  struct PendingPacket {
    std::string session_id;
    int64_t sequence = 0;
    std::string payload;
    std::optional<int64_t> last_sample_k, last_epoch_n;
    std::optional<std::string> audit;
    WriteDone done;
    Status refused;  // why it was not stored, when its batch was
  };
  void StartWriters();
  void StopWriters();  // the writers store what is queued, then end
  void WriterLoop();
  void StoreBatch(WriteQueue<PendingPacket>::Batch& batch);
  WriteQueue<PendingPacket> packets_{kMaxQueuedWrites, kMaxQueuedBytes};
  std::vector<std::thread> writers_;

  const std::string url_;
  std::string shown_url_;  // without the password
  std::mutex pool_mutex_;
  std::condition_variable pool_cv_;
  std::vector<std::unique_ptr<pqxx::connection>> idle_;
  int connections_ = 0;  // made and not lost, idle or borrowed
  int max_connections_ = 4;
  std::string node_;  // this server's name in the database
  double lease_s_ = 10.0;
  // Until when (steady clock, ns since its epoch) this server's lease is surely valid: the start of its last
  // renewal + lease_s − the margin. 0 before the first.
  std::atomic<int64_t> lease_valid_until_ns_{0};
  std::atomic<bool> lease_paused_{false};
  std::string identity_;  // the database's and its sessions table's oids when opened (the Watchdog's alone)
  std::unique_ptr<pqxx::connection> lock_connection_;  // holds this server's lock (the Watchdog's alone)
  std::mutex watch_mutex_;
  std::condition_variable watch_cv_;
  bool stopping_ = false;  // under watch_mutex_
  std::thread watchdog_;
  mutable std::mutex health_mutex_;
  StorageHealth health_;
  std::string fault_;  // under health_mutex_: the database dropped or replaced (never cleared)
};

}  // namespace astrocal::server
