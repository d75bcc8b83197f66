// The database's one writer thread: group commit of the writes of every session (issue 24 §6), back-pressure
// when it cannot keep up, checkpoints and the watch on the files between batches.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <future>

#include "reasons.h"
#include "sqlite_storage.h"
#include "write_queue.h"

namespace astrocal::server {

int SqliteStorage::OnWalCommit(void* self, sqlite3*, const char*, int pages) {
  static_cast<SqliteStorage*>(self)->wal_pages_ = pages;
  return SQLITE_OK;
}

void SqliteStorage::Checkpoint(int mode) {
  int log_frames = 0, backfilled = 0;
  // A TRUNCATE checkpoint waits for readers; only briefly, so that waiting writes are not held up.
  if (mode == SQLITE_CHECKPOINT_TRUNCATE) sqlite3_busy_timeout(writer_.db, 50);
  const int rc = sqlite3_wal_checkpoint_v2(writer_.db, nullptr, mode, &log_frames, &backfilled);
  if (mode == SQLITE_CHECKPOINT_TRUNCATE) sqlite3_busy_timeout(writer_.db, 5000);
  if (rc == SQLITE_OK) {
    if (mode == SQLITE_CHECKPOINT_TRUNCATE || log_frames == backfilled) wal_pages_ = 0;
    if (mode == SQLITE_CHECKPOINT_TRUNCATE) wal_file_used_ = false;
    spdlog::debug("database {}: checkpoint ({}) wrote back {} of {} WAL frames", path_,
                  mode == SQLITE_CHECKPOINT_TRUNCATE ? "truncate" : "passive", backfilled, log_frames);
  } else if (rc != SQLITE_BUSY) {
    spdlog::warn("database {}: checkpoint failed: {}", path_, sqlite3_errmsg(writer_.db));
  }
}

Status SqliteStorage::Write(std::function<Status(Connection&)> apply, int64_t bytes) {
  std::promise<Status> promise;
  std::future<Status> done = promise.get_future();
  WriteAsync(std::move(apply), bytes, [&promise](Status st) { promise.set_value(std::move(st)); });
  return done.get();
}

void SqliteStorage::WriteAsync(std::function<Status(Connection&)> apply, int64_t bytes, WriteDone done) {
  {
    std::lock_guard<std::mutex> lock(health_mutex_);
    if (!files_fault_.empty())
      return done(Status(StatusCode::kUnavailable, files_fault_).WithReason(reason::kDatabaseLost));
  }
  auto w = std::make_unique<PendingWrite>();
  w->apply = std::move(apply);
  w->done = std::move(done);
  if (Status refused = queue_.Push(w, bytes); !refused.ok()) w->done(std::move(refused));
}

void SqliteStorage::WriterLoop() {
  size_t last_batch = 0;
  for (;;) {
    if (!queue_.WaitForWrites(kIdleCheckpoint)) {
      if (queue_.stopping()) break;  // nothing left
      // Idle: give the WAL back to the database file; look at the files and the health.
      const auto now = std::chrono::steady_clock::now();
      if (now >= next_file_check_) (void)CheckFiles();
      if (wal_file_used_) Checkpoint(SQLITE_CHECKPOINT_TRUNCATE);
      if (now >= next_probe_) Probe();
      continue;
    }
    // Many sessions stream (the last transaction held more than one write): gather before beginning.
    WriteQueue<PendingWrite>::Batch batch = queue_.Take(
        SIZE_MAX, kMaxBatchBytes, last_batch > 1 ? kGatherWindow : kGatherWindow.zero(), kGatherWrites);
    if (batch.empty()) continue;
    last_batch = batch.size();
    std::vector<Status> results(batch.size());
    Status begin = Exec(writer_.db, "BEGIN IMMEDIATE");
    std::string fault;
    // A fault of the disk (full, I/O) can make SQLite roll back the whole transaction, not only the
    // statement; then nothing of this batch is stored, and no later write of it may run outside the
    // transaction.
    Status rolled_back;
    for (size_t i = 0; i < batch.size() && begin.ok(); ++i) {
      (void)Exec(writer_.db, "SAVEPOINT w");
      results[i] = batch[i]->apply(writer_);
      if (results[i].code() == StatusCode::kUnavailable) fault = results[i].message();
      if (!results[i].ok() && sqlite3_get_autocommit(writer_.db)) {
        rolled_back =
            Status(StatusCode::kUnavailable, "the database rolled the transaction back (" +
                                                 results[i].message() + "): not stored; send it again")
                .WithReason(reason::kStorageUnavailable, 2.0);
        break;
      }
      (void)Exec(writer_.db, results[i].ok() ? "RELEASE w" : "ROLLBACK TO w; RELEASE w");
    }
    Status commit = !rolled_back.ok() ? rolled_back : begin.ok() ? Exec(writer_.db, "COMMIT") : begin;
    // Acknowledged only if committed into the files at the database's path (not into a deleted one).
    if (commit.ok()) {
      if (Status files = CheckFiles(); !files.ok()) commit = files;
    }
    if (!commit.ok()) {
      if (!sqlite3_get_autocommit(writer_.db)) (void)Exec(writer_.db, "ROLLBACK");
      spdlog::error("database {}: a transaction of {} write(s) failed: {}", path_, batch.size(),
                    commit.message());
      if (commit.code() == StatusCode::kUnavailable) fault = commit.message();
    }
    if (commit.ok()) wal_file_used_ = true;
    if (!fault.empty())
      SetHealth(false, fault);
    else if (commit.ok())
      SetHealth(true, "");
    for (size_t i = 0; i < batch.size(); ++i) batch[i]->done(commit.ok() ? results[i] : commit);
    if (commit.ok() && wal_pages_ >= kCheckpointPages) Checkpoint(SQLITE_CHECKPOINT_PASSIVE);
  }
  Checkpoint(SQLITE_CHECKPOINT_TRUNCATE);
}

}  // namespace astrocal::server
