// The schema of the SQLite database and its migrations (PRAGMA user_version).
#include <fmt/format.h>
#include <spdlog/spdlog.h>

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
};

}  // namespace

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

}  // namespace astrocal::server
