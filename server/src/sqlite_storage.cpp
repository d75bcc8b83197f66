#include "sqlite_storage.h"

#include <fcntl.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <ctime>
#include <fstream>

namespace astrocal::server {

namespace {

// Errors of the database or its disk, as opposed to errors of a statement: the storage is then unwritable
// (health NOT_SERVING) and the write answered UNAVAILABLE, to be sent again.
bool IsStorageFault(int code) {
  switch (code & 0xff) {
    case SQLITE_FULL:
    case SQLITE_IOERR:
    case SQLITE_READONLY:
    case SQLITE_CANTOPEN:
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
    case SQLITE_PERM:
    case SQLITE_NOLFS:
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
    case SQLITE_NOMEM:
      return true;
    default:
      return false;
  }
}

Status SqlError(sqlite3* db, const std::string& what) {
  const int code = db ? sqlite3_extended_errcode(db) : SQLITE_CANTOPEN;
  std::string message = what + ": " + (db ? sqlite3_errmsg(db) : "no database");
  if ((code & 0xff) == SQLITE_FULL) message += " (free space on the database's disk)";
  return Status(IsStorageFault(code) ? StatusCode::kUnavailable : StatusCode::kInternal, message);
}

Status Exec(sqlite3* db, const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    const int code = sqlite3_extended_errcode(db);
    Status s(IsStorageFault(code) ? StatusCode::kUnavailable : StatusCode::kInternal,
             std::string("SQL failed (") + sql + "): " + (err ? err : sqlite3_errmsg(db)));
    sqlite3_free(err);
    return s;
  }
  return Status::Ok();
}

SessionRecord ReadSession(const Statement& st) {
  SessionRecord r;
  r.state_reason = st.ColumnText(8);
  r.last_sample_k = st.ColumnOptionalInt(9);
  r.last_epoch_n = st.ColumnOptionalInt(10);
  r.progress = st.ColumnText(11);
  r.id = st.ColumnText(0);
  r.session_key = st.ColumnText(1);
  r.serial = st.ColumnText(2);
  r.header = st.ColumnText(3);
  r.state = st.ColumnText(4);
  r.last_sequence = st.ColumnInt(5);
  r.created_utc = st.ColumnText(6);
  r.updated_utc = st.ColumnText(7);
  return r;
}

CalibrationRecord ReadCalibration(const Statement& st, bool with_body) {
  CalibrationRecord r;
  r.serial = st.ColumnText(0);
  r.version = static_cast<int>(st.ColumnInt(1));
  r.created_utc = st.ColumnText(2);
  r.session_id = st.ColumnText(3);
  r.estimator = st.ColumnText(4);
  r.estimator_version = st.ColumnText(5);
  r.summary = st.ColumnText(6);
  if (with_body) r.body = st.ColumnText(7);
  return r;
}

const char* kSessionColumns =
    "id, session_key, serial, header, state, last_sequence, created_utc, updated_utc, state_reason, "
    "last_sample_k, last_epoch_n, progress";
const char* kCalibrationColumns =
    "serial, version, created_utc, session_id, estimator, estimator_version, summary";

// Schema migrations: index i takes the database from user_version i to i + 1.
const char* kMigrations[] = {
    R"SQL(
      CREATE TABLE sessions (
        id TEXT PRIMARY KEY,
        session_key TEXT NOT NULL UNIQUE,
        serial TEXT NOT NULL,
        header BLOB NOT NULL,
        state TEXT NOT NULL,
        last_sequence INTEGER NOT NULL DEFAULT 0,
        created_utc TEXT NOT NULL,
        updated_utc TEXT NOT NULL);
      CREATE TABLE packets (
        session_id TEXT NOT NULL REFERENCES sessions(id),
        sequence INTEGER NOT NULL,
        payload BLOB NOT NULL,
        PRIMARY KEY (session_id, sequence)) WITHOUT ROWID;
      CREATE TABLE calibrations (
        serial TEXT NOT NULL,
        version INTEGER NOT NULL,
        created_utc TEXT NOT NULL,
        session_id TEXT NOT NULL REFERENCES sessions(id),
        estimator TEXT NOT NULL,
        estimator_version TEXT NOT NULL,
        document TEXT NOT NULL,
        PRIMARY KEY (serial, version));
    )SQL",
    // 1 → 2 (issue 11): session states with reasons, where the stored data end, the final progress; a
    // calibration as its typed summary and its body (the document without its header keys), found by session.
    // The rows of calibrations_v1 are converted in C++ (ConvertCalibrationsOfSchema1), then that table goes.
    R"SQL(
      ALTER TABLE sessions ADD COLUMN state_reason TEXT NOT NULL DEFAULT '';
      ALTER TABLE sessions ADD COLUMN last_sample_k INTEGER;
      ALTER TABLE sessions ADD COLUMN last_epoch_n INTEGER;
      ALTER TABLE sessions ADD COLUMN progress BLOB NOT NULL DEFAULT x'';
      ALTER TABLE calibrations RENAME TO calibrations_v1;
      CREATE TABLE calibrations (
        serial TEXT NOT NULL,
        version INTEGER NOT NULL,
        created_utc TEXT NOT NULL,
        session_id TEXT NOT NULL REFERENCES sessions(id),
        estimator TEXT NOT NULL,
        estimator_version TEXT NOT NULL,
        summary BLOB NOT NULL,
        body TEXT NOT NULL,
        PRIMARY KEY (serial, version));
      CREATE INDEX calibrations_by_session ON calibrations(session_id);
    )SQL",
};

Status OpenConnection(const std::string& path, bool reader, sqlite3** db) {
  if (sqlite3_open_v2(path.c_str(), db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                      nullptr) != SQLITE_OK) {
    return Status(StatusCode::kUnavailable, "cannot open the database " + path + ": " + sqlite3_errmsg(*db) +
                                                " (check the --db path and its folder's permissions)");
  }
  sqlite3_busy_timeout(*db, 5000);
  const char* pragmas = reader ? "PRAGMA foreign_keys=ON; PRAGMA query_only=ON;"
                               : "PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON;";
  if (Status s = Exec(*db, pragmas); !s.ok()) return s;
  return Status::Ok();
}

// The name of a process, for the message that says who holds the database.
std::string ProcessName(long pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/comm");
  std::string name;
  std::getline(in, name);
  return name;
}

// An exclusive lock on "<db>.lock" for the life of the process (released by the kernel when it ends, also by
// SIGKILL). The file is never removed: removing it would let two processes lock two different files.
Status TakeLock(const std::string& path, int* fd_out) {
  const std::string lock_path = path + ".lock";
  const int fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0)
    return Status(StatusCode::kUnavailable, fmt::format("cannot create the lock file {}: {} (check the --db "
                                                        "folder's permissions)",
                                                        lock_path, std::strerror(errno)));
  if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    char text[32] = {};
    const ssize_t n = pread(fd, text, sizeof text - 1, 0);
    ::close(fd);
    if (err != EWOULDBLOCK)
      return Status(StatusCode::kUnavailable,
                    fmt::format("cannot lock {}: {}", lock_path, std::strerror(err)));
    const long pid = n > 0 ? std::strtol(text, nullptr, 10) : 0;
    const std::string name = pid > 0 ? ProcessName(pid) : "";
    return Status(
        StatusCode::kUnavailable,
        fmt::format("the database {} is in use by another process ({}{}; lock file {}): stop it, or "
                    "give this server another --db",
                    path, pid > 0 ? fmt::format("pid {}", pid) : "pid unknown",
                    name.empty() ? "" : ", " + name, lock_path));
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (ftruncate(fd, 0) != 0 || pwrite(fd, pid.data(), pid.size(), 0) != static_cast<ssize_t>(pid.size()))
    spdlog::warn("could not write the pid into {}: {}", lock_path, std::strerror(errno));
  *fd_out = fd;
  return Status::Ok();
}

}  // namespace

// --- Statement
// ----------------------------------------------------------------------------------------------

Statement::~Statement() {
  if (st_) {
    sqlite3_reset(st_);
    sqlite3_clear_bindings(st_);
  }
}

Statement& Statement::Text(int i, const std::string& s) {
  sqlite3_bind_text(st_, i, s.data(), static_cast<int>(s.size()), SQLITE_TRANSIENT);
  return *this;
}

Statement& Statement::Blob(int i, const std::string& s) {
  sqlite3_bind_blob(st_, i, s.data(), static_cast<int>(s.size()), SQLITE_TRANSIENT);
  return *this;
}

Statement& Statement::Int(int i, int64_t v) {
  sqlite3_bind_int64(st_, i, v);
  return *this;
}

int Statement::Step() {
  return sqlite3_step(st_);
}

std::string Statement::ColumnText(int i) const {
  const auto* p = sqlite3_column_blob(st_, i);
  const int n = sqlite3_column_bytes(st_, i);
  return p ? std::string(static_cast<const char*>(p), static_cast<size_t>(n)) : std::string();
}

int64_t Statement::ColumnInt(int i) const {
  return sqlite3_column_int64(st_, i);
}

std::optional<int64_t> Statement::ColumnOptionalInt(int i) const {
  if (sqlite3_column_type(st_, i) == SQLITE_NULL) return std::nullopt;
  return sqlite3_column_int64(st_, i);
}

Statement& Statement::OptionalInt(int i, std::optional<int64_t> v) {
  if (v)
    sqlite3_bind_int64(st_, i, *v);
  else
    sqlite3_bind_null(st_, i);
  return *this;
}

// --- connections
// --------------------------------------------------------------------------------------------

Statement SqliteStorage::Connection::Prepare(const std::string& sql) {
  auto it = statements.find(sql);
  if (it != statements.end()) return Statement(db, it->second);
  sqlite3_stmt* st = nullptr;
  if (sqlite3_prepare_v3(db, sql.c_str(), -1, SQLITE_PREPARE_PERSISTENT, &st, nullptr) != SQLITE_OK)
    return Statement();
  statements.emplace(sql, st);
  return Statement(db, st);
}

int SqliteStorage::Connection::Active() const {
  int n = 0;
  for (const auto& [sql, st] : statements) n += sqlite3_stmt_busy(st) ? 1 : 0;
  return n;
}

SqliteStorage::Connection::~Connection() {
  for (auto& [sql, st] : statements) sqlite3_finalize(st);
  if (db) sqlite3_close(db);
}

SqliteStorage::Reader::Reader(SqliteStorage& s) : s_(s) {
  std::unique_lock<std::mutex> lock(s_.readers_mutex_);
  s_.readers_cv_.wait(lock, [&] { return !s_.idle_readers_.empty(); });
  c_ = s_.idle_readers_.back();
  s_.idle_readers_.pop_back();
}

SqliteStorage::Reader::~Reader() {
  // Statements reset themselves; a statement still active here would pin an old snapshot of the database for
  // every later read on this connection, so it is a bug worth a log line, and it is undone.
  if (const int active = c_->Active(); active > 0) {
    spdlog::error("database {}: {} read statement(s) left active; reset (a bug: please report it)", s_.path_,
                  active);
    for (auto& [sql, st] : c_->statements) sqlite3_reset(st);
  }
  {
    std::lock_guard<std::mutex> lock(s_.readers_mutex_);
    s_.idle_readers_.push_back(c_);
  }
  s_.readers_cv_.notify_one();
}

int SqliteStorage::ActiveReadStatements() {
  std::lock_guard<std::mutex> lock(readers_mutex_);
  int n = 0;
  for (const auto& c : readers_) n += c->Active();
  return n;
}

// --- opening and the writer
// ---------------------------------------------------------------------------------

Status SqliteStorage::Migrate(const LegacyDocumentConverter& convert_legacy) {
  int version = 0;
  {
    Statement st = writer_.Prepare("PRAGMA user_version");
    if (st && st.Step() == SQLITE_ROW) version = static_cast<int>(st.ColumnInt(0));
  }
  if (version > kSchemaVersion) {
    return Status(
        StatusCode::kFailedPrecondition,
        fmt::format("the database {} has schema version {}, newer than this astrocal-server knows ({}): "
                    "upgrade astrocal-server",
                    path_, version, kSchemaVersion));
  }
  // Each migration in its own transaction: its SQL, then the rows that need C++.
  for (int v = version; v < kSchemaVersion; ++v) {
    if (Status st = Exec(writer_.db, "BEGIN IMMEDIATE"); !st.ok()) return st;
    Status st = Exec(writer_.db, kMigrations[v]);
    if (st.ok() && v == 1) st = ConvertCalibrationsOfSchema1(convert_legacy);
    if (st.ok()) st = Exec(writer_.db, fmt::format("PRAGMA user_version={}", v + 1).c_str());
    if (st.ok()) st = Exec(writer_.db, "COMMIT");
    if (!st.ok()) {
      (void)Exec(writer_.db, "ROLLBACK");
      return Status(st.code(), fmt::format("database {}: migrating to schema {} failed, nothing changed: {}",
                                           path_, v + 1, st.message()));
    }
    spdlog::info("database {}: schema migrated to version {}", path_, v + 1);
  }
  return Status::Ok();
}

// Schema 1 stored the whole document; schema 2 its body and summary (made by the converter).
Status SqliteStorage::ConvertCalibrationsOfSchema1(const LegacyDocumentConverter& convert) {
  int converted = 0;
  {
    Statement read = writer_.Prepare(
        "SELECT serial, version, created_utc, session_id, estimator, estimator_version, document FROM "
        "calibrations_v1 ORDER BY serial, version");
    if (!read) return SqlError(writer_.db, "prepare the migration");
    int rc;
    while ((rc = read.Step()) == SQLITE_ROW) {
      const std::string where =
          fmt::format("calibration {} version {}", read.ColumnText(0), read.ColumnInt(1));
      if (!convert)
        return Status(StatusCode::kInternal, where + ": no converter for the documents of schema 1");
      std::string body, summary;
      if (Status c = convert(read.ColumnText(6), &body, &summary); !c.ok())
        return Status(StatusCode::kInternal, where + ": " + c.message());
      Statement write = writer_.Prepare(
          "INSERT INTO calibrations (serial, version, created_utc, session_id, estimator, estimator_version, "
          "summary, body) VALUES (?, ?, ?, ?, ?, ?, ?, ?)");
      if (!write) return SqlError(writer_.db, "prepare the migration");
      write.Text(1, read.ColumnText(0)).Int(2, read.ColumnInt(1)).Text(3, read.ColumnText(2));
      write.Text(4, read.ColumnText(3)).Text(5, read.ColumnText(4)).Text(6, read.ColumnText(5));
      write.Blob(7, summary).Text(8, body);
      if (write.Step() != SQLITE_DONE) return SqlError(writer_.db, where);
      ++converted;
    }
    if (rc != SQLITE_DONE) return SqlError(writer_.db, "read the calibrations of schema 1");
  }
  if (Status st = Exec(writer_.db, "DROP TABLE calibrations_v1"); !st.ok()) return st;
  if (converted > 0) spdlog::info("database {}: {} calibration(s) converted to schema 2", path_, converted);
  return Status::Ok();
}

Result<std::unique_ptr<SqliteStorage>> SqliteStorage::Open(const std::string& path,
                                                           LegacyDocumentConverter convert_legacy) {
  std::unique_ptr<SqliteStorage> s(new SqliteStorage(path));
  if (Status st = TakeLock(path, &s->lock_fd_); !st.ok()) return st;
  if (Status st = OpenConnection(path, false, &s->writer_.db); !st.ok()) return st;
  if (Status st = s->Migrate(convert_legacy); !st.ok()) return st;
  if (Status st =
          Exec(s->writer_.db, fmt::format("PRAGMA journal_size_limit={}", kJournalSizeLimitBytes).c_str());
      !st.ok())
    return st;
  // Our own WAL hook replaces SQLite's automatic checkpoint: the writer thread checkpoints (WriterLoop).
  sqlite3_wal_hook(s->writer_.db, &SqliteStorage::OnWalCommit, s.get());
  for (int i = 0; i < kReaders; ++i) {
    auto c = std::make_unique<Connection>();
    if (Status st = OpenConnection(path, true, &c->db); !st.ok()) return st;
    s->idle_readers_.push_back(c.get());
    s->readers_.push_back(std::move(c));
  }
  s->writer_thread_ = std::thread([p = s.get()] { p->WriterLoop(); });
  return s;
}

SqliteStorage::~SqliteStorage() {
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    stopping_ = true;
  }
  queue_cv_.notify_all();
  if (writer_thread_.joinable()) writer_thread_.join();
  readers_.clear();
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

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

void SqliteStorage::SetHealth(bool writable, std::string reason) {
  std::lock_guard<std::mutex> lock(health_mutex_);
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

Status SqliteStorage::Write(std::function<Status(Connection&)> apply, int64_t bytes) {
  auto w = std::make_unique<PendingWrite>();
  w->apply = std::move(apply);
  w->bytes = bytes;
  std::future<Status> done = w->done.get_future();
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    if (stopping_) return Status(StatusCode::kUnavailable, "the storage is shutting down");
    queue_.push_back(std::move(w));
  }
  queue_cv_.notify_one();
  return done.get();
}

void SqliteStorage::WriterLoop() {
  for (;;) {
    std::deque<std::unique_ptr<PendingWrite>> batch;
    {
      std::unique_lock<std::mutex> lock(queue_mutex_);
      const bool woken =
          queue_cv_.wait_for(lock, kIdleCheckpoint, [&] { return stopping_ || !queue_.empty(); });
      if (!woken) {  // idle: give the WAL back to the database file
        lock.unlock();
        if (wal_file_used_) Checkpoint(SQLITE_CHECKPOINT_TRUNCATE);
        continue;
      }
      if (queue_.empty()) break;  // stopping, nothing left
      int64_t bytes = 0;
      while (!queue_.empty() && (batch.empty() || bytes + queue_.front()->bytes <= kMaxBatchBytes)) {
        bytes += queue_.front()->bytes;
        batch.push_back(std::move(queue_.front()));
        queue_.pop_front();
      }
    }
    std::vector<Status> results(batch.size());
    Status begin = Exec(writer_.db, "BEGIN IMMEDIATE");
    std::string fault;
    for (size_t i = 0; i < batch.size() && begin.ok(); ++i) {
      (void)Exec(writer_.db, "SAVEPOINT w");
      results[i] = batch[i]->apply(writer_);
      if (results[i].code() == StatusCode::kUnavailable) fault = results[i].message();
      (void)Exec(writer_.db, results[i].ok() ? "RELEASE w" : "ROLLBACK TO w; RELEASE w");
    }
    Status commit = begin.ok() ? Exec(writer_.db, "COMMIT") : begin;
    if (!commit.ok()) {
      (void)Exec(writer_.db, "ROLLBACK");
      spdlog::error("database {}: a transaction of {} write(s) failed: {}", path_, batch.size(),
                    commit.message());
      if (commit.code() == StatusCode::kUnavailable) fault = commit.message();
    }
    if (commit.ok()) wal_file_used_ = true;
    if (!fault.empty())
      SetHealth(false, fault);
    else if (commit.ok())
      SetHealth(true, "");
    for (size_t i = 0; i < batch.size(); ++i) batch[i]->done.set_value(commit.ok() ? results[i] : commit);
    if (commit.ok() && wal_pages_ >= kCheckpointPages) Checkpoint(SQLITE_CHECKPOINT_PASSIVE);
  }
  Checkpoint(SQLITE_CHECKPOINT_TRUNCATE);
}

// --- the operations
// -----------------------------------------------------------------------------------------

Result<SessionRecord> SqliteStorage::CreateOrGetSession(const SessionRecord& proposed, bool* created) {
  SessionRecord out;
  bool made = false;
  const Status s = Write(
      [&](Connection& c) {
        {
          Statement find =
              c.Prepare(std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE session_key = ?");
          if (!find) return SqlError(c.db, "prepare");
          find.Text(1, proposed.session_key);
          if (find.Step() == SQLITE_ROW) {
            out = ReadSession(find);
            return Status::Ok();
          }
        }
        Statement ins = c.Prepare(
            "INSERT INTO sessions (id, session_key, serial, header, state, last_sequence, created_utc, "
            "updated_utc) VALUES (?, ?, ?, ?, ?, 0, ?, ?)");
        if (!ins) return SqlError(c.db, "prepare");
        const std::string now = NowUtc();
        ins.Text(1, proposed.id)
            .Text(2, proposed.session_key)
            .Text(3, proposed.serial)
            .Blob(4, proposed.header)
            .Text(5, kStateOpen)
            .Text(6, now)
            .Text(7, now);
        if (ins.Step() != SQLITE_DONE) return SqlError(c.db, "insert session");
        out = proposed;
        out.state = kStateOpen;
        out.last_sequence = 0;
        out.created_utc = out.updated_utc = now;
        made = true;
        return Status::Ok();
      },
      static_cast<int64_t>(proposed.header.size()));
  if (!s.ok()) return s;
  *created = made;
  return out;
}

Result<SessionRecord> SqliteStorage::FindSessionByKey(const std::string& key) {
  Reader reader(*this);
  Statement st =
      reader->Prepare(std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE session_key = ?");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, key);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadSession(st);
  if (rc == SQLITE_DONE) return Status(StatusCode::kNotFound, "no session has this key");
  return SqlError(reader->db, "find session");
}

Status SqliteStorage::AppendPacket(const std::string& id, int64_t sequence, const std::string& payload,
                                   std::optional<int64_t> last_sample_k,
                                   std::optional<int64_t> last_epoch_n) {
  return Write(
      [&](Connection& c) {
        {
          Statement ins = c.Prepare("INSERT INTO packets (session_id, sequence, payload) VALUES (?, ?, ?)");
          if (!ins) return SqlError(c.db, "prepare");
          ins.Text(1, id).Int(2, sequence).Blob(3, payload);
          if (ins.Step() != SQLITE_DONE) return SqlError(c.db, "insert packet");
        }
        Statement up = c.Prepare(
            "UPDATE sessions SET last_sequence = ?, last_sample_k = ?, last_epoch_n = ?, updated_utc = ? "
            "WHERE id = ?");
        if (!up) return SqlError(c.db, "prepare");
        up.Int(1, sequence)
            .OptionalInt(2, last_sample_k)
            .OptionalInt(3, last_epoch_n)
            .Text(4, NowUtc())
            .Text(5, id);
        if (up.Step() != SQLITE_DONE) return SqlError(c.db, "update session");
        if (sqlite3_changes(c.db) != 1) return Status(StatusCode::kNotFound, "no session " + id);
        return Status::Ok();
      },
      static_cast<int64_t>(payload.size()));
}

Status SqliteStorage::SetSessionState(const std::string& id, const std::string& state,
                                      const std::string& reason, const std::string& progress) {
  return Write(
      [&](Connection& c) {
        Statement up = c.Prepare(
            "UPDATE sessions SET state = ?, state_reason = ?, progress = ?, updated_utc = ? WHERE id = ?");
        if (!up) return SqlError(c.db, "prepare");
        up.Text(1, state).Text(2, reason).Blob(3, progress).Text(4, NowUtc()).Text(5, id);
        if (up.Step() != SQLITE_DONE) return SqlError(c.db, "update session");
        if (sqlite3_changes(c.db) != 1) return Status(StatusCode::kNotFound, "no session " + id);
        return Status::Ok();
      },
      static_cast<int64_t>(progress.size()));
}

Result<int> SqliteStorage::StoreCalibration(const CalibrationRecord& r, const std::string& progress) {
  int version = 0;
  const Status s = Write(
      [&](Connection& c) {
        {
          Statement max = c.Prepare("SELECT COALESCE(MAX(version), 0) FROM calibrations WHERE serial = ?");
          if (!max) return SqlError(c.db, "prepare");
          max.Text(1, r.serial);
          if (max.Step() != SQLITE_ROW) return SqlError(c.db, "next version");
          version = static_cast<int>(max.ColumnInt(0)) + 1;
        }
        {
          Statement ins = c.Prepare(
              "INSERT INTO calibrations (serial, version, created_utc, session_id, estimator, "
              "estimator_version, summary, body) VALUES (?, ?, ?, ?, ?, ?, ?, ?)");
          if (!ins) return SqlError(c.db, "prepare");
          ins.Text(1, r.serial)
              .Int(2, version)
              .Text(3, r.created_utc)
              .Text(4, r.session_id)
              .Text(5, r.estimator)
              .Text(6, r.estimator_version)
              .Blob(7, r.summary)
              .Text(8, r.body);
          if (ins.Step() != SQLITE_DONE) return SqlError(c.db, "insert calibration");
        }
        Statement up = c.Prepare(
            "UPDATE sessions SET state = ?, state_reason = '', progress = ?, updated_utc = ? WHERE id = ?");
        if (!up) return SqlError(c.db, "prepare");
        up.Text(1, kStateCalibrated).Blob(2, progress).Text(3, NowUtc()).Text(4, r.session_id);
        if (up.Step() != SQLITE_DONE) return SqlError(c.db, "update session");
        if (sqlite3_changes(c.db) != 1) return Status(StatusCode::kNotFound, "no session " + r.session_id);
        return Status::Ok();
      },
      static_cast<int64_t>(r.body.size() + r.summary.size() + progress.size()));
  if (!s.ok()) return s;
  return version;
}

Result<SessionRecord> SqliteStorage::GetSession(const std::string& id) {
  Reader reader(*this);
  Statement st = reader->Prepare(std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE id = ?");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, id);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadSession(st);
  if (rc == SQLITE_DONE) return Status(StatusCode::kNotFound, "no session " + id);
  return SqlError(reader->db, "read session");
}

Result<std::vector<SessionRecord>> SqliteStorage::ListSessions() {
  Reader reader(*this);
  Statement st = reader->Prepare(std::string("SELECT ") + kSessionColumns +
                                 " FROM sessions ORDER BY created_utc, rowid");
  if (!st) return SqlError(reader->db, "prepare");
  std::vector<SessionRecord> out;
  int rc;
  while ((rc = st.Step()) == SQLITE_ROW) out.push_back(ReadSession(st));
  if (rc != SQLITE_DONE) return SqlError(reader->db, "list sessions");
  return out;
}

Status SqliteStorage::ForEachPacket(const std::string& id,
                                    const std::function<Status(int64_t, const std::string&)>& visit) {
  Reader reader(*this);
  Statement st =
      reader->Prepare("SELECT sequence, payload FROM packets WHERE session_id = ? ORDER BY sequence");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, id);
  int rc;
  while ((rc = st.Step()) == SQLITE_ROW) {
    if (Status s = visit(st.ColumnInt(0), st.ColumnText(1)); !s.ok()) return s;
  }
  return rc == SQLITE_DONE ? Status::Ok() : SqlError(reader->db, "read packets");
}

Result<CalibrationRecord> SqliteStorage::GetCalibration(const std::string& serial, int version) {
  Reader reader(*this);
  const std::string sql = std::string("SELECT ") + kCalibrationColumns +
                          ", body FROM calibrations WHERE serial = ? " +
                          (version > 0 ? "AND version = ?" : "ORDER BY version DESC LIMIT 1");
  Statement st = reader->Prepare(sql);
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, serial);
  if (version > 0) st.Int(2, version);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadCalibration(st, true);
  if (rc != SQLITE_DONE) return SqlError(reader->db, "read calibration");
  return Status(StatusCode::kNotFound,
                version > 0 ? "no calibration " + serial + " version " + std::to_string(version)
                            : "no calibration is stored for serial " + serial);
}

Result<CalibrationRecord> SqliteStorage::GetCalibrationOfSession(const std::string& id) {
  Reader reader(*this);
  Statement st = reader->Prepare(std::string("SELECT ") + kCalibrationColumns +
                                 ", body FROM calibrations WHERE session_id = ? ORDER BY version LIMIT 1");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, id);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadCalibration(st, true);
  if (rc != SQLITE_DONE) return SqlError(reader->db, "read calibration");
  return Status(StatusCode::kNotFound, "session " + id + " made no calibration");
}

Result<std::vector<CalibrationRecord>> SqliteStorage::ListCalibrations(const std::string& serial) {
  Reader reader(*this);
  Statement st = reader->Prepare(std::string("SELECT ") + kCalibrationColumns +
                                 " FROM calibrations WHERE serial = ? ORDER BY version");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, serial);
  std::vector<CalibrationRecord> out;
  int rc;
  while ((rc = st.Step()) == SQLITE_ROW) out.push_back(ReadCalibration(st, false));
  if (rc != SQLITE_DONE) return SqlError(reader->db, "list calibrations");
  return out;
}

}  // namespace astrocal::server
