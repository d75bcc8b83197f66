// The SQLite storage's health (issue 10, issue 23): whether it can be written, its files watched (the
// database, its -wal and -shm still the files at their paths, and the lock file), and the writer's own probe
// that finds the way back once the disk has room again (sqlite_storage.h).
#include <spdlog/spdlog.h>

#include "sqlite_storage.h"

namespace astrocal::server {

void SqliteStorage::SetHealth(bool writable, std::string reason) {
  std::lock_guard<std::mutex> lock(health_mutex_);
  if (!files_fault_.empty()) return;  // a file deleted or replaced: unwritable for good
  if (health_.writable != writable) {
    if (writable)
      spdlog::info("database {}: writable again", path_);
    else
      spdlog::error("database {}: cannot be written: {}", path_, reason);
  }
  health_.writable = writable;
  health_.reason = std::move(reason);
}

StorageHealth SqliteStorage::Health() const {
  std::lock_guard<std::mutex> lock(health_mutex_);
  return health_;
}

Status SqliteStorage::CheckFiles() {
  {
    std::lock_guard<std::mutex> lock(health_mutex_);
    if (!files_fault_.empty())
      return Status(StatusCode::kUnavailable, files_fault_).WithReason(reason::kDatabaseLost);
  }
  Status st = files_.Check();
  if (st.ok()) st = lock_->Check();
  next_file_check_ = std::chrono::steady_clock::now() + kFileCheckInterval;
  if (st.ok()) return st;
  // What the -wal holds goes into the database file (which may be the only one left at its path); from now
  // on nothing is written and nothing acknowledged.
  Checkpoint(SQLITE_CHECKPOINT_TRUNCATE);
  spdlog::critical("database {}: {}", path_, st.message());
  std::lock_guard<std::mutex> lock(health_mutex_);
  files_fault_ = st.message();
  health_ = {false, files_fault_};
  return std::move(st).WithReason(reason::kDatabaseLost);
}

void SqliteStorage::Probe() {
  next_probe_ = std::chrono::steady_clock::now() + kProbeInterval;
  if (Health().writable) return;
  if (Status st = CheckFiles(); !st.ok()) return;
  Status probe = Exec(writer_.db, "BEGIN IMMEDIATE");
  if (probe.ok()) {
    Statement up = writer_.Prepare("INSERT OR REPLACE INTO server_probe (id, written_utc) VALUES (1, ?)");
    if (!up) {
      probe = SqlError(writer_.db, "prepare the probe");
    } else {
      up.Text(1, NowUtc());
      if (up.Step() != SQLITE_DONE) probe = SqlError(writer_.db, "the probe's write");
    }
  }
  if (probe.ok()) probe = Exec(writer_.db, "COMMIT");
  if (!probe.ok()) {
    if (!sqlite3_get_autocommit(writer_.db)) (void)Exec(writer_.db, "ROLLBACK");
    spdlog::debug("database {}: still not writable: {}", path_, probe.message());
    return;
  }
  wal_file_used_ = true;
  if (CheckFiles().ok()) SetHealth(true, "");
}

}  // namespace astrocal::server
