// SQLite storage (issue 4; what it promises: docs/ROBUSTNESS.md).
//
// - WAL, synchronous=FULL: a write returns after its transaction is on disk.
// - One writer thread batches the waiting writes into one transaction (each in its own SAVEPOINT, so one
//   failure does not undo the others), at most kMaxBatchBytes of payload a transaction. Group commit: when
//   the last transaction held more than one write (many sessions stream), the writer gathers for up to
//   kGatherWindow (or kGatherWrites writes) before it begins, so that a commit serves many stations; a lone
//   station's packet is committed at once.
// - Reads use a small pool of their own connections. Every statement is a Statement (below): reset, with its
//   bindings cleared, when the call that stepped it returns, so no read transaction outlives its request and
//   every committed write is visible to the next read.
// - The WAL is bounded: a PASSIVE checkpoint after a commit that leaves kCheckpointPages or more in it, a
//   TRUNCATE checkpoint when the writer has been idle for kIdleCheckpoint, journal_size_limit for the rest.
// - One server per database: an abstract socket named after the database's path and a flock on "<db>.lock"
//   (sqlite_files.h), which no deleted file can undo.
// - The database's files watched: after every commit and at least every second, the database, its -wal and
//   -shm must still be the files at their paths; if one was deleted or replaced, nothing more is acknowledged
//   and every write is refused (health NOT_SERVING) until a restart.
// - Health finds its own way back: while a write has failed for a reason of the disk, the writer tries a
// small
//   write of its own every kProbeInterval and says writable again once it commits.
// - At start, a bounded PRAGMA quick_check and a check of the schema's tables and columns.
#pragma once

#include <sqlite3.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "sqlite_files.h"
#include "sqlite_support.h"
#include "storage.h"
#include "write_queue.h"

namespace astrocal::server {

class SqliteStorage final : public Storage {
 public:
  // The token that opened a session, from its stored audit trail (for the sessions stored before schema 5,
  // whose owner column is filled once by the migration); given by the layer that knows the audit.
  using OwnerOfAudit = std::function<std::string(const std::string& audit)>;

  // Takes the database's lock, opens (creating and migrating when needed) and starts the writer.
  // kUnavailable when another process holds the database (the message names its pid).
  static Result<std::unique_ptr<SqliteStorage>> Open(const std::string& path,
                                                     DocumentConverter convert_document = nullptr,
                                                     OwnerOfAudit owner_of_audit = nullptr);
  ~SqliteStorage() override;

  Result<SessionRecord> CreateOrGetSession(const SessionRecord& proposed, bool* created) override;
  Result<SessionRecord> FindSessionByKey(const std::string& session_key) override;
  Status AppendPacket(const std::string& session_id, int64_t sequence, const std::string& payload,
                      std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                      const std::optional<std::string>& audit = std::nullopt) override;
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
  Status ForEachPacket(const std::string& session_id,
                       const std::function<Status(int64_t, const std::string&)>& visit) override;
  Result<CalibrationRecord> GetCalibration(const std::string& serial, int version) override;
  Result<CalibrationRecord> GetCalibrationOfSession(const std::string& session_id) override;
  Result<std::vector<CalibrationRecord>> ListCalibrations(const std::string& serial) override;
  Result<std::vector<CalibrationRecord>> LatestCalibrationsOfImuType(const std::string& imu_type,
                                                                     const std::string& other_than_serial,
                                                                     int limit) override;
  StorageHealth Health() const override;

  static constexpr int kSchemaVersion = 7;
  static constexpr int kReaders = 4;
  static constexpr int kCheckpointPages = 1000;                  // ≈ 4 MiB of 4 KiB pages
  static constexpr int64_t kJournalSizeLimitBytes = 64ll << 20;  // what a reset WAL is truncated to
  static constexpr int64_t kMaxBatchBytes = 8ll << 20;
  static constexpr std::chrono::microseconds kGatherWindow{2000};
  static constexpr size_t kGatherWrites = 256;
  static constexpr size_t kMaxQueuedWrites = 50000;  // back-pressure: a node that cannot keep up says so
  static constexpr int64_t kMaxQueuedBytes = 256ll << 20;
  static constexpr std::chrono::milliseconds kIdleCheckpoint{500};
  static constexpr std::chrono::milliseconds kFileCheckInterval{1000};  // while no write comes
  static constexpr std::chrono::milliseconds kProbeInterval{2000};      // while unwritable
  static constexpr std::chrono::milliseconds kStartCheckBudget{5000};   // of PRAGMA quick_check at start

  // For tests: statements still active on the read connections (always 0 between calls).
  int ActiveReadStatements();

 private:
  // A connection with its prepared statements.
  struct Connection {
    sqlite3* db = nullptr;
    std::map<std::string, sqlite3_stmt*> statements;
    Statement Prepare(const std::string& sql);  // cached
    int Active() const;                         // statements stepped and not reset
    ~Connection();
  };
  // A session's audit trail replaced (when given), in the transaction of the write it belongs to.
  static Status SetAudit(Connection& c, const std::string& id, const std::optional<std::string>& audit);
  // A read connection borrowed from the pool for one call.
  class Reader {
   public:
    explicit Reader(SqliteStorage& s);
    ~Reader();
    Connection& operator*() { return *c_; }
    Connection* operator->() { return c_; }

   private:
    SqliteStorage& s_;
    Connection* c_;
  };
  struct PendingWrite {
    std::function<Status(Connection&)> apply;
    WriteDone done;  // called once, after the commit (or the refusal)
  };

  explicit SqliteStorage(std::string path) : path_(std::move(path)), files_(path_) {}
  // PRAGMA quick_check within kStartCheckBudget (a damaged database is refused; one too large to check in
  // time is logged), before any migration.
  Status QuickCheck();
  // Every table and column of kSchemaVersion is there (after the migrations).
  Status CheckSchema();
  Status Migrate(const DocumentConverter& convert_document, const OwnerOfAudit& owner_of_audit);
  Status ConvertCalibrationsOfSchema1();
  Status ConvertCalibrationsToMessages(const DocumentConverter& convert);
  Status FillOwners(const OwnerOfAudit& owner_of_audit);
  // Runs on the writer thread; returns after COMMIT.
  Status Write(std::function<Status(Connection&)> apply, int64_t bytes = 0);
  // The same without waiting: `done` is called from the writer thread after COMMIT. Beyond kMaxQueuedWrites
  // or kMaxQueuedBytes waiting, refused at once (UNAVAILABLE, reason OVERLOADED, with a retry hint).
  void WriteAsync(std::function<Status(Connection&)> apply, int64_t bytes, WriteDone done);
  void WriterLoop();
  void Checkpoint(int mode);
  void SetHealth(bool writable, std::string reason);
  // Writer thread: the files still at their paths (and the lock file); the first fault found is kept for the
  // life of the storage, reported by Health and answered to every write.
  Status CheckFiles();
  // Writer thread, while unwritable for a reason of the disk: a small write of its own.
  void Probe();
  static int OnWalCommit(void* self, sqlite3* db, const char* name, int pages);

  std::string path_;
  std::unique_ptr<DatabaseLock> lock_;
  DatabaseFiles files_;                                                 // writer thread only (after Open)
  std::chrono::steady_clock::time_point next_file_check_, next_probe_;  // writer thread only
  Connection writer_;
  std::vector<std::unique_ptr<Connection>> readers_;
  std::vector<Connection*> idle_readers_;
  std::mutex readers_mutex_;
  std::condition_variable readers_cv_;
  WriteQueue<PendingWrite> queue_{kMaxQueuedWrites, kMaxQueuedBytes};
  int wal_pages_ = 0;           // frames in the WAL after the last commit (writer thread only)
  bool wal_file_used_ = false;  // the WAL file has content a TRUNCATE checkpoint would give back
  mutable std::mutex health_mutex_;
  StorageHealth health_;
  std::string files_fault_;  // under health_mutex_: a file deleted or replaced (never cleared)
  std::thread writer_thread_;
};

}  // namespace astrocal::server
