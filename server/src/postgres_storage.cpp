#include "postgres_storage.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <pqxx/pqxx>
#include <random>

#include "postgres_support.h"

namespace astrocal::server {

using namespace postgres_detail;

std::string WithoutPassword(const std::string& given) {
  std::string url = given;
  // A parameter "password=…" of the query (libpq takes it there too).
  for (size_t p = url.find("password="); p != std::string::npos; p = url.find("password=", p + 1)) {
    if (p > 0 && url[p - 1] != '?' && url[p - 1] != '&') continue;
    const size_t value = p + 9, end = url.find('&', value);
    url = url.substr(0, value) + "***" + (end == std::string::npos ? "" : url.substr(end));
  }
  const size_t scheme = url.find("://");
  if (scheme == std::string::npos) return url;
  const size_t begin = scheme + 3;
  const size_t at = url.find('@', begin);
  if (at == std::string::npos || url.find('/', begin) < at) return url;  // no user information
  const size_t colon = url.find(':', begin);
  if (colon == std::string::npos || colon > at) return url;  // a user without a password
  return url.substr(0, colon + 1) + "***" + url.substr(at);
}

namespace {

// pg_advisory_lock key of the migrations ("migr" in ASCII). Each server holds the two-key lock
// (hashtext('astrocal server'), hashtext(its name)) on a connection of its own while it lives: the sessions
// it holds are taken over by another server only once that lock is free (issue 15, part 2).
constexpr int64_t kMigrationLockKey = 0x6d696772;

}  // namespace

bool IsPostgresUrl(const std::string& db) {
  return db.rfind("postgresql://", 0) == 0 || db.rfind("postgres://", 0) == 0;
}

PostgresStorage::PostgresStorage(std::string url) : url_(std::move(url)), shown_url_(WithoutPassword(url_)) {
  char host[256] = {};
  if (gethostname(host, sizeof host - 1) != 0) std::snprintf(host, sizeof host, "unknown-host");
  std::random_device rd;
  node_ = fmt::format("{}/{}/{:08x}", host, getpid(), rd());
}

PostgresStorage::~PostgresStorage() {
  StopWriters();
  {
    std::lock_guard<std::mutex> lock(watch_mutex_);
    stopping_ = true;
  }
  watch_cv_.notify_all();
  if (watchdog_.joinable()) watchdog_.join();
  // A server that stops lets go of its lease at once: another may take its sessions without waiting for it.
  lease_valid_until_ns_ = 0;
  try {
    if (lock_connection_) {
      pqxx::nontransaction n(*lock_connection_);
      n.exec_params("UPDATE nodes SET lease_until = clock_timestamp() WHERE name = $1", node_);
    }
  } catch (const std::exception& e) {
    spdlog::debug("PostgreSQL {}: the lease was not given back ({}); it expires by itself", shown_url_,
                  Quoted(e.what(), 200));
  }
}

Result<std::unique_ptr<PostgresStorage>> PostgresStorage::Open(
    const std::string& url, int connections, double lease_s,
    std::function<std::string(const std::string& audit)> owner_of_audit, DocumentConverter convert_document) {
  std::unique_ptr<PostgresStorage> s(new PostgresStorage(url));
  s->max_connections_ = std::max(1, connections);
  s->lease_s_ = lease_s;
  try {
    s->HoldNodeLock();
    pqxx::work w(*s->lock_connection_);
    w.exec_params("SELECT pg_advisory_xact_lock($1)", kMigrationLockKey);
    w.exec("CREATE TABLE IF NOT EXISTS astrocal_schema (version integer NOT NULL)");
    const pqxx::result v = w.exec("SELECT version FROM astrocal_schema");
    const int at = v.empty() ? 0 : v[0][0].as<int>();
    if (at > SchemaVersion())
      return Status(StatusCode::kFailedPrecondition,
                    fmt::format("the database {} has schema {}, newer than this astrocal-server's {}: use a "
                                "newer astrocal-server",
                                s->shown_url_, at, SchemaVersion()));
    for (int i = at; i < SchemaVersion(); ++i) {
      w.exec(PostgresMigration(i));
      if (i == 3 && owner_of_audit) {  // the sessions stored before migration 4 name their owner in the audit
        for (const pqxx::row& row : w.exec("SELECT id, audit FROM sessions WHERE length(audit) > 0")) {
          const std::string owner = owner_of_audit(Bytes(row[1]));
          if (!owner.empty())
            w.exec_params("UPDATE sessions SET owner = $1 WHERE id = $2", owner, row[0].as<std::string>());
        }
      }
      if (i == 4) {  // migration 5 (issue 26): each calibration as its message, made from its stored document
        // One calibration at a time: only the keys are held.
        int converted = 0;
        for (const pqxx::row& key :
             w.exec("SELECT serial, version FROM calibrations ORDER BY serial, version")) {
          const std::string serial = key[0].as<std::string>();
          const int version = key[1].as<int>();
          const std::string where = fmt::format("calibration {} version {}", Quoted(serial), version);
          if (!convert_document)
            return Status(StatusCode::kInternal, where + ": no converter for the stored documents");
          const pqxx::result body = w.exec_params(
              "SELECT body FROM calibrations WHERE serial = $1 AND version = $2", serial, version);
          std::string message;
          if (Status st = convert_document(body[0][0].as<std::string>(), &message); !st.ok())
            return Status(StatusCode::kFailedPrecondition,
                          fmt::format("the database {}: {} cannot be migrated, nothing changed: {}",
                                      s->shown_url_, where, st.message()));
          w.exec_params("UPDATE calibrations SET calibration = $1 WHERE serial = $2 AND version = $3",
                        pqxx::binarystring(message), serial, version);
          ++converted;
        }
        w.exec("ALTER TABLE calibrations DROP COLUMN summary, DROP COLUMN body");
        if (converted > 0)
          spdlog::info("database {}: {} calibration(s) converted to their messages", s->shown_url_,
                       converted);
      }
    }
    if (v.empty())
      w.exec_params("INSERT INTO astrocal_schema (version) VALUES ($1)", SchemaVersion());
    else if (at < SchemaVersion())
      w.exec_params("UPDATE astrocal_schema SET version = $1", SchemaVersion());
    w.commit();
    if (!s->RenewLease())
      return Status(StatusCode::kFailedPrecondition,
                    "the database's tables are not there after its migrations");
    if (at < SchemaVersion()) spdlog::info("database {}: schema {} → {}", s->shown_url_, at, SchemaVersion());
    spdlog::info("database {}: this server is {} among the servers that share it", s->shown_url_, s->node_);
  } catch (const std::exception& e) {
    return Status(
        StatusCode::kFailedPrecondition,
        fmt::format("cannot use the database {}: {} (is PostgreSQL running there, and may this user "
                    "create tables in it?)",
                    s->shown_url_, Quoted(e.what(), 400)));
  }
  s->watchdog_ = std::thread([p = s.get()] { p->Watchdog(); });
  s->StartWriters();
  return s;
}

Status PostgresStorage::Failure(const char* what, const std::exception& e, bool write) {
  const auto* sql = dynamic_cast<const pqxx::sql_error*>(&e);
  const bool lost = dynamic_cast<const pqxx::broken_connection*>(&e) != nullptr ||
                    dynamic_cast<const pqxx::in_doubt_error*>(&e) != nullptr;
  const bool unwritable = lost || (sql != nullptr && Unwritable(sql->sqlstate()));
  // A row lock not granted within lock_timeout (a takeover waiting on a dying holder): try again.
  const bool busy = sql != nullptr && sql->sqlstate() == "55P03";
  const std::string message = fmt::format("PostgreSQL {}: {} failed: {}{}", shown_url_, what,
                                          Quoted(e.what(), 400), busy ? "; try again in a few seconds" : "");
  if (busy) {
    spdlog::warn("{}", message);
    return Status(StatusCode::kUnavailable, message).WithReason(reason::kHeldElsewhere, 2.0);
  }
  if (write && unwritable) {
    std::lock_guard<std::mutex> lock(health_mutex_);
    if (fault_.empty()) health_ = {false, message};
  }
  spdlog::warn("{}", message);
  if (!unwritable) return Status(StatusCode::kInternal, message);
  return Status(StatusCode::kUnavailable, message).WithReason(reason::kStorageUnavailable, 2.0);
}

StorageHealth PostgresStorage::Health() const {  // fault_, when set, is in health_ too
  {
    std::lock_guard<std::mutex> lock(health_mutex_);
    if (!health_.writable) return health_;
  }
  // A lease that lapsed by this server's own clock: it writes nothing until a renewal succeeds.
  if (Status fenced = Fence("the lease"); !fenced.ok()) return {false, fenced.message()};
  return {};
}

namespace {

void SetAudit(pqxx::work& w, const std::string& id, const std::optional<std::string>& audit) {
  if (audit) w.exec_params("UPDATE sessions SET audit = $1 WHERE id = $2", pqxx::binarystring(*audit), id);
}

}  // namespace

Result<SessionRecord> PostgresStorage::CreateOrGetSession(const SessionRecord& proposed, bool* created) {
  return Run("create session", true, [&](pqxx::connection& c) -> Result<SessionRecord> {
    pqxx::work w(c);
    const std::string now = NowUtc();
    // A key taken meanwhile by another caller is found by the select that follows.
    const pqxx::result ins = w.exec_params(
        "INSERT INTO sessions (id, session_key, serial, header, state, created_utc, updated_utc, audit, "
        "holder, owner) VALUES ($1, $2, $3, $4, $5, $6, $6, $7, $8, $9) ON CONFLICT (session_key) DO NOTHING "
        "RETURNING id",
        proposed.id, proposed.session_key, proposed.serial, pqxx::binarystring(proposed.header), kStateOpen,
        now, pqxx::binarystring(proposed.audit), node_, proposed.owner);
    const pqxx::result row =
        w.exec_params(std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE session_key = $1",
                      proposed.session_key);
    w.commit();
    if (row.empty()) return Status(StatusCode::kInternal, "the session just stored cannot be read");
    *created = !ins.empty();
    return ReadSession(row[0]);
  });
}

Result<SessionRecord> PostgresStorage::FindSessionByKey(const std::string& key) {
  return Run("find session", false, [&](pqxx::connection& c) -> Result<SessionRecord> {
    pqxx::read_transaction r(c);
    const pqxx::result row = r.exec_params(
        std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE session_key = $1", key);
    if (row.empty()) return Status(StatusCode::kNotFound, "no session has this key");
    return ReadSession(row[0]);
  });
}

Status PostgresStorage::AppendPacket(const std::string& id, int64_t sequence, const std::string& payload,
                                     std::optional<int64_t> last_sample_k,
                                     std::optional<int64_t> last_epoch_n,
                                     const std::optional<std::string>& audit) {
  return Write("store packet", [&](pqxx::connection& c) -> Status {
    // One statement, committed on its own (atomic: a duplicate sequence undoes the update too), so a packet
    // costs one round trip to the database, not four (BEGIN, UPDATE, INSERT, COMMIT).
    pqxx::nontransaction n(c);
    const pqxx::result stored = n.exec_params(
        "WITH up AS (UPDATE sessions SET last_sequence = $1, last_sample_k = NULLIF($2, '')::bigint, "
        "last_epoch_n = NULLIF($3, '')::bigint, updated_utc = $4, "
        "audit = CASE WHEN $7 THEN $8::bytea ELSE audit END WHERE id = $5 AND " +
            HeldBy(6) +
            " RETURNING id) "
            "INSERT INTO packets (session_id, sequence, payload) SELECT id, $1, $9 FROM up",
        sequence, OptionalText(last_sample_k), OptionalText(last_epoch_n), NowUtc(), id, node_,
        audit.has_value(), pqxx::binarystring(audit.value_or(std::string())), pqxx::binarystring(payload));
    if (stored.affected_rows() != 1) return NotHeld(n, id, node_);
    return Status::Ok();
  });
}

Status PostgresStorage::SetSessionState(const std::string& id, const std::string& state,
                                        const std::string& reason, const std::string& progress,
                                        const std::optional<std::string>& audit) {
  return Write("store session state", [&](pqxx::connection& c) -> Status {
    pqxx::work w(c);
    // Only the holder changes an OPEN session or opens one again; the progress summary of an ended session
    // may be stored by any server.
    const pqxx::result up = w.exec_params(
        "UPDATE sessions SET state = $1, state_reason = $2, progress = $3, updated_utc = $4 WHERE id = $5 "
        "AND ((" +
            HeldBy(6) + ") OR (state = $1 AND $1 <> $7)) AND (state <> 'CALIBRATED' OR $1 = 'CALIBRATED')",
        state, reason, pqxx::binarystring(progress), NowUtc(), id, node_, kStateOpen);
    if (up.affected_rows() != 1) return NotHeld(w, id, node_);
    SetAudit(w, id, audit);
    w.commit();
    return Status::Ok();
  });
}

Result<int> PostgresStorage::StoreCalibration(const CalibrationRecord& r, const std::string& progress,
                                              const std::optional<std::string>& audit) {
  return Write("store calibration", [&](pqxx::connection& c) -> Result<int> {
    pqxx::work w(c);
    // One store per serial at a time (whichever node): the next version is then the largest + 1.
    w.exec_params("SELECT pg_advisory_xact_lock(hashtext('astrocal calibration ' || $1))", r.serial);
    const int version =
        w.exec_params1("SELECT COALESCE(MAX(version), 0) + 1 FROM calibrations WHERE serial = $1",
                       r.serial)[0]
            .as<int>();
    const pqxx::result up = w.exec_params(
        "UPDATE sessions SET state = $1, state_reason = '', progress = $2, updated_utc = $3 WHERE id = $4 "
        "AND " +
            HeldBy(5) + " AND state IN ('OPEN', 'ABANDONED')",
        kStateCalibrated, pqxx::binarystring(progress), NowUtc(), r.session_id, node_);
    if (up.affected_rows() != 1) return NotHeld(w, r.session_id, node_);
    w.exec_params(
        "INSERT INTO calibrations (serial, version, created_utc, session_id, estimator, estimator_version, "
        "calibration, imu_type) VALUES ($1, $2, $3, $4, $5, $6, $7, $8)",
        r.serial, version, r.created_utc, r.session_id, r.estimator, r.estimator_version,
        pqxx::binarystring(r.calibration), r.imu_type);
    SetAudit(w, r.session_id, audit);
    w.commit();
    return version;
  });
}

Result<SessionRecord> PostgresStorage::GetSession(const std::string& id) {
  return Run("read session", false, [&](pqxx::connection& c) -> Result<SessionRecord> {
    pqxx::read_transaction r(c);
    const pqxx::result row =
        r.exec_params(std::string("SELECT ") + kSessionColumns + " FROM sessions WHERE id = $1", id);
    if (row.empty()) return Status(StatusCode::kNotFound, "no session " + id);
    return ReadSession(row[0]);
  });
}

Result<SessionPage> PostgresStorage::ListSessions(const SessionQuery& q) {
  return Run("list sessions", false, [&](pqxx::connection& c) -> Result<SessionPage> {
    pqxx::read_transaction r(c);
    const std::string sql =
        std::string("SELECT ") + kSessionColumns +
        " FROM sessions WHERE ($1 = '' OR state = $1) AND ($2 = '' OR serial = $2) AND ($3 = "
        "'' OR owner = $3) AND " +
        (q.newest_first ? "($4 = 0 OR created_order < $4) ORDER BY created_order DESC"
                        : "created_order > $4 ORDER BY created_order") +
        " LIMIT $5";
    SessionPage page;
    for (const pqxx::row& row : r.exec_params(sql, q.state, q.serial, q.owner, q.after, q.limit + 1)) {
      if (static_cast<int>(page.sessions.size()) == q.limit) {
        page.more = true;
        break;
      }
      page.sessions.push_back(ReadSession(row));
    }
    return page;
  });
}

Result<std::string> PostgresStorage::PacketPayload(const std::string& id, int64_t sequence) {
  return Run("read packet", false, [&](pqxx::connection& c) -> Result<std::string> {
    pqxx::read_transaction r(c);
    const pqxx::result row =
        r.exec_params("SELECT payload FROM packets WHERE session_id = $1 AND sequence = $2", id, sequence);
    if (row.empty())
      return Status(StatusCode::kNotFound, "no packet " + std::to_string(sequence) + " of session " + id);
    return Bytes(row[0][0]);
  });
}

Status PostgresStorage::ForEachPacket(const std::string& id,
                                      const std::function<Status(int64_t, const std::string&)>& visit) {
  return Run("read packets", false, [&](pqxx::connection& c) -> Status {
    pqxx::read_transaction r(c);
    // In pages, so that a long session is not held in memory twice.
    int64_t after = 0;
    for (;;) {
      const pqxx::result page = r.exec_params(
          "SELECT sequence, payload FROM packets WHERE session_id = $1 AND sequence > $2 ORDER BY sequence "
          "LIMIT 256",
          id, after);
      for (const pqxx::row& row : page) {
        after = row[0].as<int64_t>();
        if (Status s = visit(after, Bytes(row[1])); !s.ok()) return s;
      }
      if (page.size() < 256) return Status::Ok();
    }
  });
}

Result<CalibrationRecord> PostgresStorage::GetCalibration(const std::string& serial, int version) {
  return Run("read calibration", false, [&](pqxx::connection& c) -> Result<CalibrationRecord> {
    pqxx::read_transaction r(c);
    const std::string select = std::string("SELECT ") + kCalibrationColumns + " FROM calibrations ";
    const pqxx::result row =
        version > 0 ? r.exec_params(select + "WHERE serial = $1 AND version = $2", serial, version)
                    : r.exec_params(select + "WHERE serial = $1 ORDER BY version DESC LIMIT 1", serial);
    if (row.empty())
      return Status(StatusCode::kNotFound,
                    version > 0 ? "no calibration " + serial + " version " + std::to_string(version)
                                : "no calibration is stored for serial " + serial);
    return ReadCalibration(row[0]);
  });
}

Result<CalibrationRecord> PostgresStorage::GetCalibrationOfSession(const std::string& id) {
  return Run("read calibration", false, [&](pqxx::connection& c) -> Result<CalibrationRecord> {
    pqxx::read_transaction r(c);
    const pqxx::result row = r.exec_params(std::string("SELECT ") + kCalibrationColumns +
                                               " FROM calibrations WHERE session_id = $1 ORDER BY version "
                                               "LIMIT 1",
                                           id);
    if (row.empty()) return Status(StatusCode::kNotFound, "session " + id + " made no calibration");
    return ReadCalibration(row[0]);
  });
}

Result<std::vector<CalibrationRecord>> PostgresStorage::ListCalibrations(const std::string& serial) {
  return Run("list calibrations", false, [&](pqxx::connection& c) -> Result<std::vector<CalibrationRecord>> {
    pqxx::read_transaction r(c);
    std::vector<CalibrationRecord> out;
    for (const pqxx::row& row : r.exec_params(std::string("SELECT ") + kCalibrationColumns +
                                                  " FROM calibrations WHERE serial = $1 ORDER BY version",
                                              serial))
      out.push_back(ReadCalibration(row));
    return out;
  });
}

Result<std::vector<CalibrationRecord>> PostgresStorage::LatestCalibrationsOfImuType(
    const std::string& imu_type, const std::string& other_than_serial, int limit) {
  if (imu_type.empty() || limit <= 0) return std::vector<CalibrationRecord>();
  return Run(
      "list calibrations of an IMU type", false,
      [&](pqxx::connection& c) -> Result<std::vector<CalibrationRecord>> {
        pqxx::read_transaction r(c);
        std::vector<CalibrationRecord> out;
        for (const pqxx::row& row : r.exec_params(
                 std::string("SELECT ") + kCalibrationColumns +
                     " FROM calibrations AS c WHERE imu_type = $1 AND imu_type <> '' AND serial <> $2 AND "
                     "version = (SELECT "
                     "MAX(version) FROM calibrations WHERE serial = c.serial) ORDER BY stored_order DESC "
                     "LIMIT $3",
                 imu_type, other_than_serial, limit))
          out.push_back(ReadCalibration(row));
        return out;
      });
}

}  // namespace astrocal::server
