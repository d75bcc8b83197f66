// The schema of the SQLite database and its migrations (PRAGMA user_version).
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <vector>

#include "sqlite_storage.h"
#include "sqlite_support.h"

namespace astrocal::server {

namespace {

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
    // 2 → 3 (issue 12): who opened, fed, finished or cancelled a session (a serialized v1::Audit; empty for
    // the sessions stored before).
    R"SQL(
      ALTER TABLE sessions ADD COLUMN audit BLOB NOT NULL DEFAULT x'';
    )SQL",
    // 3 → 4 (issue 17): the IMU type of a calibration's header, so that the model check pools the units of
    // one type (SPEC §15); '' for the calibrations stored before (not pooled).
    R"SQL(
      ALTER TABLE calibrations ADD COLUMN imu_type TEXT NOT NULL DEFAULT '';
      CREATE INDEX calibrations_by_imu_type ON calibrations(imu_type) WHERE imu_type <> '';
    )SQL",
    // 4 → 5 (issue 23): the row the writer's probe writes while the database cannot be written (health finds
    // its own way back); each session's owner (the token that opened it: a station lists its own), filled
    // from the audit trails by FillOwners; the indexes of the sessions' lists filtered by state, serial or
    // owner.
    R"SQL(
      CREATE TABLE server_probe (id INTEGER PRIMARY KEY CHECK (id = 1), written_utc TEXT NOT NULL);
      ALTER TABLE sessions ADD COLUMN owner TEXT NOT NULL DEFAULT '';
      CREATE INDEX sessions_by_state ON sessions(state);
      CREATE INDEX sessions_by_serial ON sessions(serial);
      CREATE INDEX sessions_by_owner ON sessions(owner);
    )SQL",
    // 5 → 6 (issue 24): packets in a rowid table, appended at its end, found by a unique index (a packet was
    // a row inside its session's part of a WITHOUT ROWID tree: with hundreds of sessions streaming at once
    // each insert rebalanced a leaf in the middle, ≈ 3 pages a packet); the packet carries where the
    // session's data end with it (so a packet's commit no longer rewrites its session's row: the head of the
    // stream is its last packet). The last packet of each session takes the values its session's row had.
    R"SQL(
      CREATE TABLE packets_v6 (
        session_id TEXT NOT NULL REFERENCES sessions(id),
        sequence INTEGER NOT NULL,
        payload BLOB NOT NULL,
        last_sample_k INTEGER,
        last_epoch_n INTEGER,
        stored_utc TEXT NOT NULL DEFAULT '',
        UNIQUE (session_id, sequence));
      INSERT INTO packets_v6 (session_id, sequence, payload, last_sample_k, last_epoch_n, stored_utc)
        SELECT p.session_id, p.sequence, p.payload,
               CASE WHEN p.sequence = s.last_sequence THEN s.last_sample_k END,
               CASE WHEN p.sequence = s.last_sequence THEN s.last_epoch_n END,
               CASE WHEN p.sequence = s.last_sequence THEN s.updated_utc ELSE '' END
        FROM packets p JOIN sessions s ON s.id = p.session_id ORDER BY p.session_id, p.sequence;
      DROP TABLE packets;
      ALTER TABLE packets_v6 RENAME TO packets;
    )SQL",
    // 6 → 7 (issue 26): a calibration as its v1::Calibration message, the calibration's one schema, made in
    // C++ from its stored body (ConvertCalibrationsToMessages); the summary and body columns then go.
    R"SQL(
      ALTER TABLE calibrations ADD COLUMN calibration BLOB NOT NULL DEFAULT x'';
    )SQL",
};

// The tables and columns of schema kSchemaVersion, as the migrations above leave them.
struct TableColumns {
  const char* table;
  std::vector<const char*> columns;
};
const TableColumns kTables[] = {
    {"sessions",
     {"id", "session_key", "serial", "header", "state", "last_sequence", "created_utc", "updated_utc",
      "state_reason", "last_sample_k", "last_epoch_n", "progress", "audit", "owner"}},
    {"packets", {"session_id", "sequence", "payload", "last_sample_k", "last_epoch_n", "stored_utc"}},
    {"calibrations",
     {"serial", "version", "created_utc", "session_id", "estimator", "estimator_version", "imu_type",
      "calibration"}},
    {"server_probe", {"id", "written_utc"}},
};

}  // namespace

Status SqliteStorage::QuickCheck() {
  // A damaged database found now is refused before anything is written into it. The check reads every page,
  // so it is bounded: a database too large to check within the budget is logged and opened.
  using Clock = std::chrono::steady_clock;
  Clock::time_point deadline = Clock::now() + kStartCheckBudget;
  sqlite3_progress_handler(
      writer_.db, 10000, [](void* p) { return Clock::now() > *static_cast<Clock::time_point*>(p) ? 1 : 0; },
      &deadline);
  std::vector<std::string> problems;
  int rc;
  {
    Statement st = writer_.Prepare("PRAGMA quick_check(10)");
    if (!st) {
      rc = sqlite3_errcode(writer_.db);
    } else {
      while ((rc = st.Step()) == SQLITE_ROW) {
        const std::string line = st.ColumnText(0);
        if (line != "ok") problems.push_back(line);
      }
    }
  }
  sqlite3_progress_handler(writer_.db, 0, nullptr, nullptr);
  if (rc == SQLITE_INTERRUPT) {
    spdlog::warn(
        "database {}: PRAGMA quick_check did not finish within {} s at start (a large database): it was not "
        "checked; run `sqlite3 {} 'PRAGMA integrity_check'` while the server is stopped",
        path_, kStartCheckBudget.count() / 1000, path_);
    return Status::Ok();
  }
  if (rc != SQLITE_DONE && problems.empty()) problems.push_back(sqlite3_errmsg(writer_.db));
  if (problems.empty()) return Status::Ok();
  std::string list;
  for (const std::string& p : problems) list += (list.empty() ? "" : "; ") + Quoted(p, 200);
  return Status(StatusCode::kFailedPrecondition,
                fmt::format("the database {} is damaged (PRAGMA quick_check: {}): astrocal-server does not "
                            "open it; restore it from a backup, or save what can be saved with `sqlite3 {} "
                            ".recover` into a new file",
                            path_, list, path_));
}

Status SqliteStorage::CheckSchema() {
  for (const TableColumns& t : kTables) {
    std::vector<std::string> present;
    {
      Statement st = writer_.Prepare("SELECT name FROM pragma_table_info(?)");
      if (!st) return SqlError(writer_.db, "prepare the schema check");
      st.Text(1, t.table);
      int rc;
      while ((rc = st.Step()) == SQLITE_ROW) present.push_back(st.ColumnText(0));
      if (rc != SQLITE_DONE) return SqlError(writer_.db, "the schema check");
    }
    const auto refuse = [&](const std::string& what) {
      return Status(StatusCode::kFailedPrecondition,
                    fmt::format("the database {} says it has schema {} but {}: astrocal-server does not open "
                                "it; restore it from a backup",
                                path_, kSchemaVersion, what));
    };
    if (present.empty()) return refuse(fmt::format("has no table {}", t.table));
    for (const char* c : t.columns)
      if (std::find(present.begin(), present.end(), c) == present.end())
        return refuse(fmt::format("its table {} has no column {}", t.table, c));
    for (const std::string& c : present)
      if (std::find_if(t.columns.begin(), t.columns.end(), [&](const char* k) { return c == k; }) ==
          t.columns.end())
        spdlog::warn("database {}: table {} has a column {} that astrocal-server does not know (left alone)",
                     path_, t.table, c);
  }
  return Status::Ok();
}

Status SqliteStorage::Migrate(const DocumentConverter& convert_document, const OwnerOfAudit& owner_of_audit) {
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
    if (st.ok() && v == 1) st = ConvertCalibrationsOfSchema1();
    if (st.ok() && v == 6) st = ConvertCalibrationsToMessages(convert_document);
    if (st.ok() && v == 4) st = FillOwners(owner_of_audit);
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

// Schema 5 names each session's owner; the sessions stored before have it in their audit trail only.
Status SqliteStorage::FillOwners(const OwnerOfAudit& owner_of_audit) {
  if (!owner_of_audit) return Status::Ok();
  std::vector<std::pair<std::string, std::string>> owners;
  {
    Statement read = writer_.Prepare("SELECT id, audit FROM sessions WHERE length(audit) > 0");
    if (!read) return SqlError(writer_.db, "prepare the migration");
    int rc;
    while ((rc = read.Step()) == SQLITE_ROW)
      owners.emplace_back(read.ColumnText(0), owner_of_audit(read.ColumnText(1)));
    if (rc != SQLITE_DONE) return SqlError(writer_.db, "read the sessions' audit trails");
  }
  for (const auto& [id, owner] : owners) {
    if (owner.empty()) continue;
    Statement up = writer_.Prepare("UPDATE sessions SET owner = ? WHERE id = ?");
    if (!up) return SqlError(writer_.db, "prepare the migration");
    up.Text(1, owner).Text(2, id);
    if (up.Step() != SQLITE_DONE) return SqlError(writer_.db, "fill a session's owner");
  }
  return Status::Ok();
}

// Schema 1 stored the whole document; schema 2 its body (here the whole document: its header keys are the
// columns' again when it is read) and a summary that schema 7 no longer reads.
Status SqliteStorage::ConvertCalibrationsOfSchema1() {
  if (Status st =
          Exec(writer_.db,
               "INSERT INTO calibrations (serial, version, created_utc, session_id, estimator, "
               "estimator_version, summary, body) SELECT serial, version, created_utc, session_id, "
               "estimator, estimator_version, x'', document FROM calibrations_v1 ORDER BY serial, version");
      !st.ok())
    return st;
  return Exec(writer_.db, "DROP TABLE calibrations_v1");
}

// Schema 7 stores each calibration as its message: made from the document of schemas 2–6 by the converter,
// one calibration at a time (only the keys are held: a line's thousands of calibrations are never all in
// memory).
Status SqliteStorage::ConvertCalibrationsToMessages(const DocumentConverter& convert) {
  std::vector<std::pair<std::string, int>> keys;
  {
    Statement read = writer_.Prepare("SELECT serial, version FROM calibrations ORDER BY serial, version");
    if (!read) return SqlError(writer_.db, "prepare the migration");
    int rc;
    while ((rc = read.Step()) == SQLITE_ROW)
      keys.emplace_back(read.ColumnText(0), static_cast<int>(read.ColumnInt(1)));
    if (rc != SQLITE_DONE) return SqlError(writer_.db, "read the calibrations of schema 6");
  }
  for (const auto& [serial, version] : keys) {
    const std::string where = fmt::format("calibration {} version {}", Quoted(serial), version);
    if (!convert) return Status(StatusCode::kInternal, where + ": no converter for the stored documents");
    std::string body, message;
    {
      Statement read = writer_.Prepare("SELECT body FROM calibrations WHERE serial = ? AND version = ?");
      if (!read) return SqlError(writer_.db, "prepare the migration");
      read.Text(1, serial).Int(2, version);
      if (read.Step() != SQLITE_ROW) return SqlError(writer_.db, where);
      body = read.ColumnText(0);
    }
    if (Status c = convert(body, &message); !c.ok())
      return Status(StatusCode::kFailedPrecondition, where + ": " + c.message());
    Statement write =
        writer_.Prepare("UPDATE calibrations SET calibration = ? WHERE serial = ? AND version = ?");
    if (!write) return SqlError(writer_.db, "prepare the migration");
    write.Blob(1, message).Text(2, serial).Int(3, version);
    if (write.Step() != SQLITE_DONE) return SqlError(writer_.db, "write a calibration's message");
  }
  if (Status st =
          Exec(writer_.db,
               "ALTER TABLE calibrations DROP COLUMN summary; ALTER TABLE calibrations DROP COLUMN body");
      !st.ok())
    return st;
  if (!keys.empty())
    spdlog::info("database {}: {} calibration(s) converted to their messages", path_, keys.size());
  return Status::Ok();
}

}  // namespace astrocal::server
