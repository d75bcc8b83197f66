#include "sqlite_storage.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <ctime>

namespace astrocal::server {

namespace {

Status SqlError(sqlite3* db, const std::string& what) {
  return Status(StatusCode::kInternal, what + ": " + (db ? sqlite3_errmsg(db) : "no database"));
}

Status Exec(sqlite3* db, const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    Status s(StatusCode::kInternal, std::string("SQL failed (") + sql + "): " + (err ? err : "?"));
    sqlite3_free(err);
    return s;
  }
  return Status::Ok();
}

std::string Column(sqlite3_stmt* st, int i) {
  const auto* p = sqlite3_column_blob(st, i);
  const int n = sqlite3_column_bytes(st, i);
  return p ? std::string(static_cast<const char*>(p), static_cast<size_t>(n)) : std::string();
}

void Bind(sqlite3_stmt* st, int i, const std::string& s) {
  sqlite3_bind_blob(st, i, s.data(), static_cast<int>(s.size()), SQLITE_TRANSIENT);
}

void BindText(sqlite3_stmt* st, int i, const std::string& s) {
  sqlite3_bind_text(st, i, s.data(), static_cast<int>(s.size()), SQLITE_TRANSIENT);
}

SessionRecord ReadSession(sqlite3_stmt* st) {
  SessionRecord r;
  r.id = Column(st, 0);
  r.session_key = Column(st, 1);
  r.serial = Column(st, 2);
  r.header = Column(st, 3);
  r.state = Column(st, 4);
  r.last_sequence = sqlite3_column_int64(st, 5);
  r.created_utc = Column(st, 6);
  r.updated_utc = Column(st, 7);
  return r;
}

CalibrationRecord ReadCalibration(sqlite3_stmt* st, bool with_document) {
  CalibrationRecord r;
  r.serial = Column(st, 0);
  r.version = sqlite3_column_int(st, 1);
  r.created_utc = Column(st, 2);
  r.session_id = Column(st, 3);
  r.estimator = Column(st, 4);
  r.estimator_version = Column(st, 5);
  if (with_document) r.document = Column(st, 6);
  return r;
}

const char* kSessionColumns =
    "id, session_key, serial, header, state, last_sequence, created_utc, updated_utc";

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
};

Status OpenConnection(const std::string& path, sqlite3** db) {
  if (sqlite3_open_v2(path.c_str(), db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                      nullptr) != SQLITE_OK) {
    return Status(StatusCode::kInternal, "cannot open the database " + path + ": " + sqlite3_errmsg(*db) +
                                             " (check the --db path and its folder's permissions)");
  }
  sqlite3_busy_timeout(*db, 5000);
  if (Status s = Exec(*db, "PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON;");
      !s.ok())
    return s;
  return Status::Ok();
}

}  // namespace

std::string NowUtc() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

std::string WithVersion(std::string document, int version) {
  const std::string marker = "\"version\":null";
  if (const size_t at = document.find(marker); at != std::string::npos)
    document.replace(at, marker.size(), "\"version\":" + std::to_string(version));
  return document;
}

sqlite3_stmt* SqliteStorage::Connection::Prepare(const std::string& sql) {
  auto it = statements.find(sql);
  if (it != statements.end()) {
    sqlite3_reset(it->second);
    sqlite3_clear_bindings(it->second);
    return it->second;
  }
  sqlite3_stmt* st = nullptr;
  if (sqlite3_prepare_v3(db, sql.c_str(), -1, SQLITE_PREPARE_PERSISTENT, &st, nullptr) != SQLITE_OK)
    return nullptr;
  statements.emplace(sql, st);
  return st;
}

SqliteStorage::Connection::~Connection() {
  for (auto& [sql, st] : statements) sqlite3_finalize(st);
  if (db) sqlite3_close(db);
}

Result<std::unique_ptr<SqliteStorage>> SqliteStorage::Open(const std::string& path) {
  std::unique_ptr<SqliteStorage> s(new SqliteStorage(path));
  if (Status st = OpenConnection(path, &s->writer_.db); !st.ok()) return st;
  // Migrations, each in its own transaction.
  int version = 0;
  {
    sqlite3_stmt* st = s->writer_.Prepare("PRAGMA user_version");
    if (st && sqlite3_step(st) == SQLITE_ROW) version = sqlite3_column_int(st, 0);
  }
  if (version > kSchemaVersion) {
    return Status(StatusCode::kFailedPrecondition, "the database " + path + " has schema version " +
                                                       std::to_string(version) +
                                                       ", newer than this astrocal-server knows (" +
                                                       std::to_string(kSchemaVersion) + "): upgrade it");
  }
  for (int v = version; v < kSchemaVersion; ++v) {
    const std::string sql = std::string("BEGIN IMMEDIATE;") + kMigrations[v] +
                            "PRAGMA user_version=" + std::to_string(v + 1) + "; COMMIT;";
    if (Status st = Exec(s->writer_.db, sql.c_str()); !st.ok()) {
      (void)Exec(s->writer_.db, "ROLLBACK");
      return st;
    }
    spdlog::info("database {}: schema migrated to version {}", path, v + 1);
  }
  if (Status st = OpenConnection(path, &s->reader_.db); !st.ok()) return st;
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
}

Status SqliteStorage::Write(std::function<Status(Connection&)> apply) {
  auto w = std::make_unique<PendingWrite>();
  w->apply = std::move(apply);
  std::future<Status> done = w->done.get_future();
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    if (stopping_) return Status(StatusCode::kInternal, "the storage is shutting down");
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
      queue_cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (queue_.empty()) return;  // stopping, nothing left
      batch.swap(queue_);
    }
    std::vector<Status> results(batch.size());
    Status begin = Exec(writer_.db, "BEGIN IMMEDIATE");
    for (size_t i = 0; i < batch.size() && begin.ok(); ++i) {
      (void)Exec(writer_.db, "SAVEPOINT w");
      results[i] = batch[i]->apply(writer_);
      (void)Exec(writer_.db, results[i].ok() ? "RELEASE w" : "ROLLBACK TO w; RELEASE w");
    }
    Status commit = begin.ok() ? Exec(writer_.db, "COMMIT") : begin;
    if (!commit.ok()) {
      (void)Exec(writer_.db, "ROLLBACK");
      spdlog::error("database {}: a transaction of {} write(s) failed: {}", path_, batch.size(),
                    commit.message());
    }
    for (size_t i = 0; i < batch.size(); ++i) batch[i]->done.set_value(commit.ok() ? results[i] : commit);
  }
}

Result<SessionRecord> SqliteStorage::CreateOrGetSession(const SessionRecord& proposed, bool* created) {
  SessionRecord out;
  bool made = false;
  const Status s = Write([&](Connection& c) {
    sqlite3_stmt* find =
        c.Prepare(std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE session_key = ?");
    if (!find) return SqlError(c.db, "prepare");
    BindText(find, 1, proposed.session_key);
    if (sqlite3_step(find) == SQLITE_ROW) {
      out = ReadSession(find);
      return Status::Ok();
    }
    sqlite3_stmt* ins = c.Prepare(
        "INSERT INTO sessions (id, session_key, serial, header, state, last_sequence, created_utc, "
        "updated_utc) "
        "VALUES (?, ?, ?, ?, ?, 0, ?, ?)");
    if (!ins) return SqlError(c.db, "prepare");
    const std::string now = NowUtc();
    BindText(ins, 1, proposed.id);
    BindText(ins, 2, proposed.session_key);
    BindText(ins, 3, proposed.serial);
    Bind(ins, 4, proposed.header);
    BindText(ins, 5, kStateOpen);
    BindText(ins, 6, now);
    BindText(ins, 7, now);
    if (sqlite3_step(ins) != SQLITE_DONE) return SqlError(c.db, "insert session");
    out = proposed;
    out.state = kStateOpen;
    out.last_sequence = 0;
    out.created_utc = out.updated_utc = now;
    made = true;
    return Status::Ok();
  });
  if (!s.ok()) return s;
  *created = made;
  return out;
}

Status SqliteStorage::AppendPacket(const std::string& id, int64_t sequence, const std::string& payload) {
  return Write([&](Connection& c) {
    sqlite3_stmt* ins = c.Prepare("INSERT INTO packets (session_id, sequence, payload) VALUES (?, ?, ?)");
    if (!ins) return SqlError(c.db, "prepare");
    BindText(ins, 1, id);
    sqlite3_bind_int64(ins, 2, sequence);
    Bind(ins, 3, payload);
    if (sqlite3_step(ins) != SQLITE_DONE) return SqlError(c.db, "insert packet");
    sqlite3_stmt* up = c.Prepare("UPDATE sessions SET last_sequence = ?, updated_utc = ? WHERE id = ?");
    if (!up) return SqlError(c.db, "prepare");
    sqlite3_bind_int64(up, 1, sequence);
    BindText(up, 2, NowUtc());
    BindText(up, 3, id);
    if (sqlite3_step(up) != SQLITE_DONE) return SqlError(c.db, "update session");
    return Status::Ok();
  });
}

Result<int> SqliteStorage::StoreCalibration(CalibrationRecord r) {
  int version = 0;
  const Status s = Write([&](Connection& c) {
    sqlite3_stmt* max = c.Prepare("SELECT COALESCE(MAX(version), 0) FROM calibrations WHERE serial = ?");
    if (!max) return SqlError(c.db, "prepare");
    BindText(max, 1, r.serial);
    if (sqlite3_step(max) != SQLITE_ROW) return SqlError(c.db, "next version");
    version = sqlite3_column_int(max, 0) + 1;
    sqlite3_stmt* ins = c.Prepare(
        "INSERT INTO calibrations (serial, version, created_utc, session_id, estimator, estimator_version, "
        "document) "
        "VALUES (?, ?, ?, ?, ?, ?, ?)");
    if (!ins) return SqlError(c.db, "prepare");
    BindText(ins, 1, r.serial);
    sqlite3_bind_int(ins, 2, version);
    BindText(ins, 3, r.created_utc);
    BindText(ins, 4, r.session_id);
    BindText(ins, 5, r.estimator);
    BindText(ins, 6, r.estimator_version);
    const std::string doc = WithVersion(r.document, version);  // the document names its own version
    BindText(ins, 7, doc);
    if (sqlite3_step(ins) != SQLITE_DONE) return SqlError(c.db, "insert calibration");
    sqlite3_stmt* up = c.Prepare("UPDATE sessions SET state = ?, updated_utc = ? WHERE id = ?");
    if (!up) return SqlError(c.db, "prepare");
    BindText(up, 1, kStateCalibrated);
    BindText(up, 2, NowUtc());
    BindText(up, 3, r.session_id);
    if (sqlite3_step(up) != SQLITE_DONE) return SqlError(c.db, "update session");
    return Status::Ok();
  });
  if (!s.ok()) return s;
  return version;
}

Result<SessionRecord> SqliteStorage::GetSession(const std::string& id) {
  std::lock_guard<std::mutex> lock(reader_mutex_);
  sqlite3_stmt* st =
      reader_.Prepare(std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE id = ?");
  if (!st) return SqlError(reader_.db, "prepare");
  BindText(st, 1, id);
  if (sqlite3_step(st) != SQLITE_ROW) return Status(StatusCode::kNotFound, "no session " + id);
  return ReadSession(st);
}

Result<std::vector<SessionRecord>> SqliteStorage::ListSessions() {
  std::lock_guard<std::mutex> lock(reader_mutex_);
  sqlite3_stmt* st =
      reader_.Prepare(std::string("SELECT ") + kSessionColumns + " FROM sessions ORDER BY created_utc, id");
  if (!st) return SqlError(reader_.db, "prepare");
  std::vector<SessionRecord> out;
  while (sqlite3_step(st) == SQLITE_ROW) out.push_back(ReadSession(st));
  return out;
}

Status SqliteStorage::ForEachPacket(const std::string& id,
                                    const std::function<Status(int64_t, const std::string&)>& visit) {
  std::lock_guard<std::mutex> lock(reader_mutex_);
  sqlite3_stmt* st =
      reader_.Prepare("SELECT sequence, payload FROM packets WHERE session_id = ? ORDER BY sequence");
  if (!st) return SqlError(reader_.db, "prepare");
  BindText(st, 1, id);
  int rc;
  while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
    if (Status s = visit(sqlite3_column_int64(st, 0), Column(st, 1)); !s.ok()) return s;
  }
  return rc == SQLITE_DONE ? Status::Ok() : SqlError(reader_.db, "read packets");
}

Result<CalibrationRecord> SqliteStorage::GetCalibration(const std::string& serial, int version) {
  std::lock_guard<std::mutex> lock(reader_mutex_);
  const char* sql =
      version > 0 ? "SELECT serial, version, created_utc, session_id, estimator, estimator_version, document "
                    "FROM calibrations WHERE serial = ? AND version = ?"
                  : "SELECT serial, version, created_utc, session_id, estimator, estimator_version, document "
                    "FROM calibrations WHERE serial = ? ORDER BY version DESC LIMIT 1";
  sqlite3_stmt* st = reader_.Prepare(sql);
  if (!st) return SqlError(reader_.db, "prepare");
  BindText(st, 1, serial);
  if (version > 0) sqlite3_bind_int(st, 2, version);
  if (sqlite3_step(st) != SQLITE_ROW)
    return Status(StatusCode::kNotFound,
                  version > 0 ? "no calibration " + serial + " version " + std::to_string(version)
                              : "no calibration is stored for serial " + serial);
  return ReadCalibration(st, true);
}

Result<std::vector<CalibrationRecord>> SqliteStorage::ListCalibrations(const std::string& serial) {
  std::lock_guard<std::mutex> lock(reader_mutex_);
  sqlite3_stmt* st = reader_.Prepare(
      "SELECT serial, version, created_utc, session_id, estimator, estimator_version FROM calibrations "
      "WHERE serial = ? ORDER BY version");
  if (!st) return SqlError(reader_.db, "prepare");
  BindText(st, 1, serial);
  std::vector<CalibrationRecord> out;
  while (sqlite3_step(st) == SQLITE_ROW) out.push_back(ReadCalibration(st, false));
  return out;
}

}  // namespace astrocal::server
