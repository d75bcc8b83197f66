#include "sqlite_storage.h"

#include <fcntl.h>
#include <fmt/format.h>
#include <pthread.h>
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

SessionRecord ReadSession(const Statement& st) {
  SessionRecord r;
  r.state_reason = st.ColumnText(8);
  r.last_sample_k = st.ColumnOptionalInt(9);
  r.last_epoch_n = st.ColumnOptionalInt(10);
  r.progress = st.ColumnText(11);
  r.audit = st.ColumnText(12);
  r.id = st.ColumnText(0);
  r.session_key = st.ColumnText(1);
  r.serial = st.ColumnText(2);
  r.header = st.ColumnText(3);
  r.state = st.ColumnText(4);
  r.last_sequence = st.ColumnInt(5);
  r.created_utc = st.ColumnText(6);
  r.updated_utc = st.ColumnText(7);
  r.owner = st.ColumnText(13);
  r.position = st.ColumnInt(14);
  return r;
}

CalibrationRecord ReadCalibration(const Statement& st) {
  CalibrationRecord r;
  r.serial = st.ColumnText(0);
  r.version = static_cast<int>(st.ColumnInt(1));
  r.created_utc = st.ColumnText(2);
  r.session_id = st.ColumnText(3);
  r.estimator = st.ColumnText(4);
  r.estimator_version = st.ColumnText(5);
  r.calibration = st.ColumnText(6);
  r.imu_type = st.ColumnText(7);
  return r;
}

// A session's row and, since schema 6, the head of its stream: its last stored packet carries where the data
// end (a packet's commit writes one row, not also the session's: docs/PERFORMANCE.md "SQLite's pages").
const char* kSessionColumns =
    "s.id, s.session_key, s.serial, s.header, s.state, COALESCE(h.sequence, s.last_sequence), s.created_utc, "
    "MAX(s.updated_utc, COALESCE(h.stored_utc, '')), s.state_reason, "
    "CASE WHEN h.sequence IS NULL THEN s.last_sample_k ELSE h.last_sample_k END, "
    "CASE WHEN h.sequence IS NULL THEN s.last_epoch_n ELSE h.last_epoch_n END, s.progress, s.audit, s.owner, "
    "s.rowid FROM sessions s LEFT JOIN packets h ON h.session_id = s.id AND h.sequence = "
    "(SELECT MAX(sequence) FROM packets WHERE session_id = s.id)";
// Every row of a calibration query.
Result<std::vector<CalibrationRecord>> ReadCalibrations(Statement& st, sqlite3* db, const char* what) {
  std::vector<CalibrationRecord> out;
  int rc;
  while ((rc = st.Step()) == SQLITE_ROW) out.push_back(ReadCalibration(st));
  if (rc != SQLITE_DONE) return SqlError(db, what);
  return out;
}

const char* kCalibrationColumns =
    "serial, version, created_utc, session_id, estimator, estimator_version, calibration, imu_type";

}  // namespace

// --- opening and the writer
// ---------------------------------------------------------------------------------

Result<std::unique_ptr<SqliteStorage>> SqliteStorage::Open(const std::string& path,
                                                           DocumentConverter convert_document,
                                                           OwnerOfAudit owner_of_audit) {
  std::unique_ptr<SqliteStorage> s(new SqliteStorage(path));
  auto lock = DatabaseLock::Take(path);
  if (!lock.ok()) return lock.status();
  s->lock_ = std::move(lock).value();
  if (Status st = OpenConnection(path, false, &s->writer_.db); !st.ok()) return st;
  if (Status st = s->QuickCheck(); !st.ok()) return st;
  if (Status st = s->Migrate(convert_document, owner_of_audit); !st.ok()) return st;
  if (Status st = s->CheckSchema(); !st.ok()) return st;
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
  s->files_.Record();  // the database, its -wal and -shm, open now by every connection
  s->writer_thread_ = std::thread([p = s.get()] { p->WriterLoop(); });
  pthread_setname_np(s->writer_thread_.native_handle(), "astrocal-sqlite");
  return s;
}

SqliteStorage::~SqliteStorage() {
  queue_.Stop();  // the writer commits what is queued, then ends
  if (writer_thread_.joinable()) writer_thread_.join();
  readers_.clear();
}

Status SqliteStorage::SetAudit(Connection& c, const std::string& id,
                               const std::optional<std::string>& audit) {
  if (!audit) return Status::Ok();
  Statement up = c.Prepare("UPDATE sessions SET audit = ? WHERE id = ?");
  if (!up) return SqlError(c.db, "prepare");
  up.Blob(1, *audit).Text(2, id);
  if (up.Step() != SQLITE_DONE) return SqlError(c.db, "update the session's audit");
  return Status::Ok();
}

// --- the operations
// -----------------------------------------------------------------------------------------

Result<SessionRecord> SqliteStorage::CreateOrGetSession(const SessionRecord& proposed, bool* created) {
  SessionRecord out;
  bool made = false;
  const Status s = Write(
      [&](Connection& c) {
        {
          Statement find = c.Prepare(std::string("SELECT ") + kSessionColumns + " WHERE s.session_key = ?");
          if (!find) return SqlError(c.db, "prepare");
          find.Text(1, proposed.session_key);
          if (find.Step() == SQLITE_ROW) {
            out = ReadSession(find);
            return Status::Ok();
          }
        }
        Statement ins = c.Prepare(
            "INSERT INTO sessions (id, session_key, serial, header, state, last_sequence, created_utc, "
            "updated_utc, audit, owner) VALUES (?, ?, ?, ?, ?, 0, ?, ?, ?, ?)");
        if (!ins) return SqlError(c.db, "prepare");
        const std::string now = NowUtc();
        ins.Text(1, proposed.id)
            .Text(2, proposed.session_key)
            .Text(3, proposed.serial)
            .Blob(4, proposed.header)
            .Text(5, kStateOpen)
            .Text(6, now)
            .Text(7, now)
            .Blob(8, proposed.audit)
            .Text(9, proposed.owner);
        if (ins.Step() != SQLITE_DONE) return SqlError(c.db, "insert session");
        out = proposed;
        out.position = sqlite3_last_insert_rowid(c.db);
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
  Statement st = reader->Prepare(std::string("SELECT ") + kSessionColumns + " WHERE s.session_key = ?");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, key);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadSession(st);
  if (rc == SQLITE_DONE) return Status(StatusCode::kNotFound, "no session has this key");
  return SqlError(reader->db, "find session");
}

Status SqliteStorage::AppendPacket(const std::string& id, int64_t sequence, const std::string& payload,
                                   std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                                   const std::optional<std::string>& audit) {
  std::promise<Status> promise;
  std::future<Status> done = promise.get_future();
  AppendPacketAsync(id, sequence, payload, last_sample_k, last_epoch_n, audit,
                    [&promise](Status st) { promise.set_value(std::move(st)); });
  return done.get();
}

void SqliteStorage::AppendPacketAsync(const std::string& session_id, int64_t sequence, std::string payload,
                                      std::optional<int64_t> last_sample_k,
                                      std::optional<int64_t> last_epoch_n, std::optional<std::string> audit,
                                      WriteDone done) {
  const auto bytes = static_cast<int64_t>(payload.size());
  WriteAsync(
      [id = session_id, sequence, payload = std::move(payload), last_sample_k, last_epoch_n,
       audit = std::move(audit)](Connection& c) {
        // One row: the packet and where the session's data end with it (the session's head, schema 6).
        Statement ins = c.Prepare(
            "INSERT INTO packets (session_id, sequence, payload, last_sample_k, last_epoch_n, stored_utc) "
            "VALUES (?, ?, ?, ?, ?, ?)");
        if (!ins) return SqlError(c.db, "prepare");
        ins.Text(1, id)
            .Int(2, sequence)
            .Blob(3, payload)
            .OptionalInt(4, last_sample_k)
            .OptionalInt(5, last_epoch_n);
        ins.Text(6, NowUtc());
        if (ins.Step() != SQLITE_DONE) {
          if (sqlite3_extended_errcode(c.db) == SQLITE_CONSTRAINT_FOREIGNKEY)
            return Status(StatusCode::kNotFound, "no session " + id);
          return SqlError(c.db, "insert packet");
        }
        return SetAudit(c, id, audit);
      },
      bytes, std::move(done));
}

Status SqliteStorage::SetSessionState(const std::string& id, const std::string& state,
                                      const std::string& reason, const std::string& progress,
                                      const std::optional<std::string>& audit) {
  return Write(
      [&](Connection& c) {
        Statement up = c.Prepare(
            "UPDATE sessions SET state = ?, state_reason = ?, progress = ?, updated_utc = ? WHERE id = ?");
        if (!up) return SqlError(c.db, "prepare");
        up.Text(1, state).Text(2, reason).Blob(3, progress).Text(4, NowUtc()).Text(5, id);
        if (up.Step() != SQLITE_DONE) return SqlError(c.db, "update session");
        if (sqlite3_changes(c.db) != 1) return Status(StatusCode::kNotFound, "no session " + id);
        return SetAudit(c, id, audit);
      },
      static_cast<int64_t>(progress.size()));
}

Result<int> SqliteStorage::StoreCalibration(const CalibrationRecord& r, const std::string& progress,
                                            const std::optional<std::string>& audit) {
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
              "estimator_version, calibration, imu_type) VALUES (?, ?, ?, ?, ?, ?, ?, ?)");
          if (!ins) return SqlError(c.db, "prepare");
          ins.Text(1, r.serial)
              .Int(2, version)
              .Text(3, r.created_utc)
              .Text(4, r.session_id)
              .Text(5, r.estimator)
              .Text(6, r.estimator_version)
              .Blob(7, r.calibration)
              .Text(8, r.imu_type);
          if (ins.Step() != SQLITE_DONE) return SqlError(c.db, "insert calibration");
        }
        Statement up = c.Prepare(
            "UPDATE sessions SET state = ?, state_reason = '', progress = ?, updated_utc = ? WHERE id = ?");
        if (!up) return SqlError(c.db, "prepare");
        up.Text(1, kStateCalibrated).Blob(2, progress).Text(3, NowUtc()).Text(4, r.session_id);
        if (up.Step() != SQLITE_DONE) return SqlError(c.db, "update session");
        if (sqlite3_changes(c.db) != 1) return Status(StatusCode::kNotFound, "no session " + r.session_id);
        return SetAudit(c, r.session_id, audit);
      },
      static_cast<int64_t>(r.calibration.size() + progress.size()));
  if (!s.ok()) return s;
  return version;
}

Result<SessionRecord> SqliteStorage::GetSession(const std::string& id) {
  Reader reader(*this);
  Statement st = reader->Prepare(std::string("SELECT ") + kSessionColumns + " WHERE s.id = ?");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, id);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadSession(st);
  if (rc == SQLITE_DONE) return Status(StatusCode::kNotFound, "no session " + id);
  return SqlError(reader->db, "read session");
}

Result<SessionPage> SqliteStorage::ListSessions(const SessionQuery& q) {
  Reader reader(*this);
  // Each filter is on or off by its parameter (one statement for all of them, kept prepared); the indexes
  // sessions_by_state and sessions_by_serial serve the filtered lists, rowid the order.
  const std::string sql =
      std::string("SELECT ") + kSessionColumns +
      " WHERE (?1 = '' OR s.state = ?1) AND (?2 = '' OR s.serial = ?2) AND (?3 = "
      "'' OR s.owner = ?3) AND " +
      (q.newest_first ? "(?4 = 0 OR s.rowid < ?4) ORDER BY s.rowid DESC" : "s.rowid > ?4 ORDER BY s.rowid") +
      " LIMIT ?5";
  Statement st = reader->Prepare(sql);
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, q.state).Text(2, q.serial).Text(3, q.owner).Int(4, q.after).Int(5, q.limit + 1);
  SessionPage page;
  int rc;
  while ((rc = st.Step()) == SQLITE_ROW) {
    if (static_cast<int>(page.sessions.size()) == q.limit) {
      page.more = true;
      break;
    }
    page.sessions.push_back(ReadSession(st));
  }
  if (rc != SQLITE_DONE && rc != SQLITE_ROW) return SqlError(reader->db, "list sessions");
  return page;
}

Result<std::string> SqliteStorage::PacketPayload(const std::string& id, int64_t sequence) {
  Reader reader(*this);
  Statement st = reader->Prepare("SELECT payload FROM packets WHERE session_id = ? AND sequence = ?");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, id).Int(2, sequence);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return st.ColumnText(0);
  if (rc == SQLITE_DONE)
    return Status(StatusCode::kNotFound, "no packet " + std::to_string(sequence) + " of session " + id);
  return SqlError(reader->db, "read packet");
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
                          " FROM calibrations WHERE serial = ? " +
                          (version > 0 ? "AND version = ?" : "ORDER BY version DESC LIMIT 1");
  Statement st = reader->Prepare(sql);
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, serial);
  if (version > 0) st.Int(2, version);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadCalibration(st);
  if (rc != SQLITE_DONE) return SqlError(reader->db, "read calibration");
  return Status(StatusCode::kNotFound,
                version > 0 ? "no calibration " + serial + " version " + std::to_string(version)
                            : "no calibration is stored for serial " + serial);
}

Result<CalibrationRecord> SqliteStorage::GetCalibrationOfSession(const std::string& id) {
  Reader reader(*this);
  Statement st = reader->Prepare(std::string("SELECT ") + kCalibrationColumns +
                                 " FROM calibrations WHERE session_id = ? ORDER BY version LIMIT 1");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, id);
  const int rc = st.Step();
  if (rc == SQLITE_ROW) return ReadCalibration(st);
  if (rc != SQLITE_DONE) return SqlError(reader->db, "read calibration");
  return Status(StatusCode::kNotFound, "session " + id + " made no calibration");
}

Result<std::vector<CalibrationRecord>> SqliteStorage::ListCalibrations(const std::string& serial) {
  Reader reader(*this);
  Statement st = reader->Prepare(std::string("SELECT ") + kCalibrationColumns +
                                 " FROM calibrations WHERE serial = ? ORDER BY version");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, serial);
  return ReadCalibrations(st, reader->db, "list calibrations");
}

Result<std::vector<CalibrationRecord>> SqliteStorage::LatestCalibrationsOfImuType(
    const std::string& imu_type, const std::string& other_than_serial, int limit) {
  if (imu_type.empty() || limit <= 0) return std::vector<CalibrationRecord>();
  Reader reader(*this);
  Statement st = reader->Prepare(
      std::string("SELECT ") + kCalibrationColumns +
      " FROM calibrations AS c WHERE imu_type = ? AND imu_type <> '' AND serial <> ? AND version = (SELECT "
      "MAX(version) FROM "
      "calibrations WHERE serial = c.serial) ORDER BY rowid DESC LIMIT ?");
  if (!st) return SqlError(reader->db, "prepare");
  st.Text(1, imu_type).Text(2, other_than_serial).Int(3, limit);
  return ReadCalibrations(st, reader->db, "list calibrations of an IMU type");
}

}  // namespace astrocal::server
