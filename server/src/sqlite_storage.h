// SQLite storage: WAL, one writer thread that batches the waiting writes into one transaction (each write in
// its own SAVEPOINT, so one failure does not undo the others), prepared statements, a versioned schema with
// migrations (PRAGMA user_version). Reads use their own connection; WAL lets them run beside the writer.
#pragma once

#include <sqlite3.h>

#include <condition_variable>
#include <deque>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <thread>

#include "storage.h"

namespace astrocal::server {

class SqliteStorage final : public Storage {
 public:
  static Result<std::unique_ptr<SqliteStorage>> Open(const std::string& path);
  ~SqliteStorage() override;

  Result<SessionRecord> CreateOrGetSession(const SessionRecord& proposed, bool* created) override;
  Status AppendPacket(const std::string& session_id, int64_t sequence, const std::string& payload) override;
  Result<int> StoreCalibration(CalibrationRecord record) override;
  Result<SessionRecord> GetSession(const std::string& session_id) override;
  Result<std::vector<SessionRecord>> ListSessions() override;
  Status ForEachPacket(const std::string& session_id,
                       const std::function<Status(int64_t, const std::string&)>& visit) override;
  Result<CalibrationRecord> GetCalibration(const std::string& serial, int version) override;
  Result<std::vector<CalibrationRecord>> ListCalibrations(const std::string& serial) override;

  static constexpr int kSchemaVersion = 1;

 private:
  // A connection with its prepared statements.
  struct Connection {
    sqlite3* db = nullptr;
    std::map<std::string, sqlite3_stmt*> statements;
    sqlite3_stmt* Prepare(const std::string& sql);  // cached; reset and cleared before reuse
    ~Connection();
  };
  struct PendingWrite {
    std::function<Status(Connection&)> apply;
    std::promise<Status> done;
  };

  explicit SqliteStorage(std::string path) : path_(std::move(path)) {}
  Status Write(std::function<Status(Connection&)> apply);  // runs on the writer thread, returns after COMMIT
  void WriterLoop();

  std::string path_;
  Connection writer_;
  Connection reader_;
  std::mutex reader_mutex_;
  std::mutex queue_mutex_;
  std::condition_variable queue_cv_;
  std::deque<std::unique_ptr<PendingWrite>> queue_;
  bool stopping_ = false;
  std::thread writer_thread_;
};

}  // namespace astrocal::server
