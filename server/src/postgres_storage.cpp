#include "postgres_storage.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <pqxx/pqxx>
#include <random>

namespace astrocal::server {

namespace {

// pg_advisory_lock key of the migrations ("migr" in ASCII). Each server holds the two-key lock
// (hashtext('astrocal server'), hashtext(its name)) on a connection of its own while it lives: the sessions
// it holds are taken over by another server only once that lock is free (issue 15, part 2).
constexpr int64_t kMigrationLockKey = 0x6d696772;
constexpr const char* kNodeLock = "hashtext('astrocal server'), hashtext($1)";

constexpr const char* kSessionColumns =
    "id, session_key, serial, header, state, state_reason, last_sequence, last_sample_k, last_epoch_n, "
    "progress, created_utc, updated_utc, audit";
constexpr const char* kCalibrationColumns =
    "serial, version, created_utc, session_id, estimator, estimator_version, summary";

std::string Bytes(const pqxx::field& f) {
  return f.is_null() ? std::string() : pqxx::binarystring(f).str();
}

std::optional<int64_t> OptionalInt(const pqxx::field& f) {
  if (f.is_null()) return std::nullopt;
  return f.as<int64_t>();
}

// An optional integer as a text parameter: "" is NULL (NULLIF($n, '')::bigint in the statement).
std::string OptionalText(const std::optional<int64_t>& v) {
  return v ? std::to_string(*v) : std::string();
}

SessionRecord ReadSession(const pqxx::row& r) {
  SessionRecord s;
  s.id = r[0].as<std::string>();
  s.session_key = r[1].as<std::string>();
  s.serial = r[2].as<std::string>();
  s.header = Bytes(r[3]);
  s.state = r[4].as<std::string>();
  s.state_reason = r[5].as<std::string>();
  s.last_sequence = r[6].as<int64_t>();
  s.last_sample_k = OptionalInt(r[7]);
  s.last_epoch_n = OptionalInt(r[8]);
  s.progress = Bytes(r[9]);
  s.created_utc = r[10].as<std::string>();
  s.updated_utc = r[11].as<std::string>();
  s.audit = Bytes(r[12]);
  return s;
}

CalibrationRecord ReadCalibration(const pqxx::row& r, bool with_body) {
  CalibrationRecord c;
  c.serial = r[0].as<std::string>();
  c.version = r[1].as<int>();
  c.created_utc = r[2].as<std::string>();
  c.session_id = r[3].as<std::string>();
  c.estimator = r[4].as<std::string>();
  c.estimator_version = r[5].as<std::string>();
  c.summary = Bytes(r[6]);
  if (with_body) c.body = r[7].as<std::string>();
  return c;
}

// The URL as it may be shown: its password replaced.
std::string WithoutPassword(const std::string& url) {
  const size_t scheme = url.find("://");
  if (scheme == std::string::npos) return url;
  const size_t begin = scheme + 3;
  const size_t at = url.find('@', begin);
  if (at == std::string::npos || url.find('/', begin) < at) return url;  // no user information
  const size_t colon = url.find(':', begin);
  if (colon == std::string::npos || colon > at) return url;  // a user without a password
  return url.substr(0, colon + 1) + "***" + url.substr(at);
}

// SQLSTATE classes of a database that cannot take writes now (disk full, out of memory, read-only, shutting
// down, too many connections): the write is UNAVAILABLE, "send it again".
bool Unwritable(const std::string& sqlstate) {
  return sqlstate.rfind("53", 0) == 0 || sqlstate.rfind("57", 0) == 0 || sqlstate == "25006" ||
         sqlstate.rfind("08", 0) == 0;
}

}  // namespace

bool IsPostgresUrl(const std::string& db) {
  return db.rfind("postgresql://", 0) == 0 || db.rfind("postgres://", 0) == 0;
}

// A connection of the pool for one call: given back when the call ends, dropped when it was lost.
class PostgresStorage::Lease {
 public:
  explicit Lease(PostgresStorage& s) : s_(s) {
    std::unique_lock<std::mutex> lock(s_.pool_mutex_);
    s_.pool_cv_.wait(lock, [&] { return !s_.idle_.empty() || s_.connections_ < s_.max_connections_; });
    if (!s_.idle_.empty()) {
      c_ = std::move(s_.idle_.back());
      s_.idle_.pop_back();
      return;
    }
    ++s_.connections_;  // reserved; made outside the lock
    lock.unlock();
    try {
      c_ = std::make_unique<pqxx::connection>(s_.url_);
    } catch (...) {
      Release(false);
      throw;
    }
  }
  ~Lease() { Release(c_ && c_->is_open()); }
  pqxx::connection& operator*() { return *c_; }

 private:
  void Release(bool keep) {
    std::lock_guard<std::mutex> lock(s_.pool_mutex_);
    if (keep) {
      s_.idle_.push_back(std::move(c_));
    } else {
      --s_.connections_;
    }
    s_.pool_cv_.notify_one();
  }
  PostgresStorage& s_;
  std::unique_ptr<pqxx::connection> c_;
};

PostgresStorage::PostgresStorage(std::string url) : url_(std::move(url)), shown_url_(WithoutPassword(url_)) {
  char host[256] = {};
  if (gethostname(host, sizeof host - 1) != 0) std::snprintf(host, sizeof host, "unknown-host");
  std::random_device rd;
  node_ = fmt::format("{}/{}/{:08x}", host, getpid(), rd());
}

PostgresStorage::~PostgresStorage() {
  {
    std::lock_guard<std::mutex> lock(watch_mutex_);
    stopping_ = true;
  }
  watch_cv_.notify_all();
  if (watchdog_.joinable()) watchdog_.join();
}

void PostgresStorage::HoldNodeLock() {
  lock_connection_ = std::make_unique<pqxx::connection>(url_);
  pqxx::nontransaction n(*lock_connection_);
  // A server whose machine is gone (no FIN) is noticed by PostgreSQL's keepalives within about 11 s; one
  // whose process died, at once.
  n.exec("SET tcp_keepalives_idle = 5; SET tcp_keepalives_interval = 2; SET tcp_keepalives_count = 3");
  n.exec_params(std::string("SELECT pg_advisory_lock(") + kNodeLock + ")", node_);
}

void PostgresStorage::Watchdog() {
  std::unique_lock<std::mutex> lock(watch_mutex_);
  while (!watch_cv_.wait_for(lock, std::chrono::seconds(1), [&] { return stopping_; })) {
    lock.unlock();
    try {
      pqxx::nontransaction n(*lock_connection_);
      n.exec("SELECT 1");
    } catch (const std::exception& e) {
      spdlog::warn(
          "PostgreSQL {}: the connection that holds this server's sessions was lost ({}): another server "
          "may take them over now; connecting again",
          shown_url_, Quoted(e.what(), 200));
      try {
        HoldNodeLock();
        spdlog::info("PostgreSQL {}: connected again as {}", shown_url_, node_);
      } catch (const std::exception& again) {
        spdlog::warn("PostgreSQL {}: not yet connected again ({}); next try in 1 s", shown_url_,
                     Quoted(again.what(), 200));
      }
    }
    lock.lock();
  }
}

Result<std::unique_ptr<PostgresStorage>> PostgresStorage::Open(const std::string& url, int connections) {
  std::unique_ptr<PostgresStorage> s(new PostgresStorage(url));
  s->max_connections_ = std::max(1, connections);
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
    for (int i = at; i < SchemaVersion(); ++i) w.exec(PostgresMigration(i));
    if (v.empty())
      w.exec_params("INSERT INTO astrocal_schema (version) VALUES ($1)", SchemaVersion());
    else if (at < SchemaVersion())
      w.exec_params("UPDATE astrocal_schema SET version = $1", SchemaVersion());
    w.commit();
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
  return s;
}

Status PostgresStorage::Failure(const char* what, const std::exception& e, bool write) {
  const auto* sql = dynamic_cast<const pqxx::sql_error*>(&e);
  const bool lost = dynamic_cast<const pqxx::broken_connection*>(&e) != nullptr ||
                    dynamic_cast<const pqxx::in_doubt_error*>(&e) != nullptr;
  const bool unwritable = lost || (sql != nullptr && Unwritable(sql->sqlstate()));
  const std::string message =
      fmt::format("PostgreSQL {}: {} failed: {}", shown_url_, what, Quoted(e.what(), 400));
  if (write && unwritable) {
    std::lock_guard<std::mutex> lock(health_mutex_);
    health_ = {false, message};
  }
  spdlog::warn("{}", message);
  return Status(unwritable ? StatusCode::kUnavailable : StatusCode::kInternal, message);
}

template <typename Body>
auto PostgresStorage::Run(const char* what, bool write, Body body)
    -> decltype(body(std::declval<pqxx::connection&>())) {
  try {
    Lease c(*this);
    auto result = body(*c);
    if (write && result.ok()) {
      std::lock_guard<std::mutex> lock(health_mutex_);
      health_ = {};
    }
    return result;
  } catch (const std::exception& e) {
    return Failure(what, e, write);
  }
}

StorageHealth PostgresStorage::Health() const {
  std::lock_guard<std::mutex> lock(health_mutex_);
  return health_;
}

namespace {

void SetAudit(pqxx::work& w, const std::string& id, const std::optional<std::string>& audit) {
  if (audit) w.exec_params("UPDATE sessions SET audit = $1 WHERE id = $2", pqxx::binarystring(*audit), id);
}

// The answer to a write whose update found no session held by this server: held by another, or none.
Status NotHeld(pqxx::transaction_base& w, const std::string& id) {
  const pqxx::result r = w.exec_params("SELECT holder FROM sessions WHERE id = $1", id);
  if (r.empty()) return Status(StatusCode::kNotFound, "no session " + id);
  return Status(StatusCode::kUnavailable,
                fmt::format("{} ({}) now: open it again with its key (OpenSession), through that server",
                            kHeldElsewhere, Quoted(r[0][0].as<std::string>(), 200)));
}

}  // namespace

Result<SessionRecord> PostgresStorage::CreateOrGetSession(const SessionRecord& proposed, bool* created) {
  return Run("create session", true, [&](pqxx::connection& c) -> Result<SessionRecord> {
    pqxx::work w(c);
    const std::string now = NowUtc();
    // A key taken meanwhile by another caller is found by the select that follows.
    const pqxx::result ins = w.exec_params(
        "INSERT INTO sessions (id, session_key, serial, header, state, created_utc, updated_utc, audit, "
        "holder) VALUES ($1, $2, $3, $4, $5, $6, $6, $7, $8) ON CONFLICT (session_key) DO NOTHING RETURNING "
        "id",
        proposed.id, proposed.session_key, proposed.serial, pqxx::binarystring(proposed.header), kStateOpen,
        now, pqxx::binarystring(proposed.audit), node_);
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
  return Run("store packet", true, [&](pqxx::connection& c) -> Status {
    // One statement, committed on its own (atomic: a duplicate sequence undoes the update too), so a packet
    // costs one round trip to the database, not four (BEGIN, UPDATE, INSERT, COMMIT).
    pqxx::nontransaction n(c);
    const pqxx::result stored = n.exec_params(
        "WITH up AS (UPDATE sessions SET last_sequence = $1, last_sample_k = NULLIF($2, '')::bigint, "
        "last_epoch_n = NULLIF($3, '')::bigint, updated_utc = $4, "
        "audit = CASE WHEN $7 THEN $8::bytea ELSE audit END WHERE id = $5 AND holder = $6 RETURNING id) "
        "INSERT INTO packets (session_id, sequence, payload) SELECT id, $1, $9 FROM up",
        sequence, OptionalText(last_sample_k), OptionalText(last_epoch_n), NowUtc(), id, node_,
        audit.has_value(), pqxx::binarystring(audit.value_or(std::string())), pqxx::binarystring(payload));
    if (stored.affected_rows() != 1) return NotHeld(n, id);
    return Status::Ok();
  });
}

Status PostgresStorage::SetSessionState(const std::string& id, const std::string& state,
                                        const std::string& reason, const std::string& progress,
                                        const std::optional<std::string>& audit) {
  return Run("store session state", true, [&](pqxx::connection& c) -> Status {
    pqxx::work w(c);
    // Only the holder changes an OPEN session or opens one again; the progress summary of an ended session
    // may be stored by any server.
    const pqxx::result up = w.exec_params(
        "UPDATE sessions SET state = $1, state_reason = $2, progress = $3, updated_utc = $4 WHERE id = $5 "
        "AND (holder = $6 OR (state <> $7 AND $1 <> $7))",
        state, reason, pqxx::binarystring(progress), NowUtc(), id, node_, kStateOpen);
    if (up.affected_rows() != 1) return NotHeld(w, id);
    SetAudit(w, id, audit);
    w.commit();
    return Status::Ok();
  });
}

Result<int> PostgresStorage::StoreCalibration(const CalibrationRecord& r, const std::string& progress,
                                              const std::optional<std::string>& audit) {
  return Run("store calibration", true, [&](pqxx::connection& c) -> Result<int> {
    pqxx::work w(c);
    // One store per serial at a time (whichever node): the next version is then the largest + 1.
    w.exec_params("SELECT pg_advisory_xact_lock(hashtext('astrocal calibration ' || $1))", r.serial);
    const int version =
        w.exec_params1("SELECT COALESCE(MAX(version), 0) + 1 FROM calibrations WHERE serial = $1",
                       r.serial)[0]
            .as<int>();
    const pqxx::result up = w.exec_params(
        "UPDATE sessions SET state = $1, state_reason = '', progress = $2, updated_utc = $3 WHERE id = $4 "
        "AND holder = $5",
        kStateCalibrated, pqxx::binarystring(progress), NowUtc(), r.session_id, node_);
    if (up.affected_rows() != 1) return NotHeld(w, r.session_id);
    w.exec_params(
        "INSERT INTO calibrations (serial, version, created_utc, session_id, estimator, estimator_version, "
        "summary, body) VALUES ($1, $2, $3, $4, $5, $6, $7, $8)",
        r.serial, version, r.created_utc, r.session_id, r.estimator, r.estimator_version,
        pqxx::binarystring(r.summary), r.body);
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

Result<std::vector<SessionRecord>> PostgresStorage::ListSessions() {
  return Run("list sessions", false, [&](pqxx::connection& c) -> Result<std::vector<SessionRecord>> {
    pqxx::read_transaction r(c);
    std::vector<SessionRecord> out;
    for (const pqxx::row& row : r.exec(std::string("SELECT ") + kSessionColumns +
                                       " FROM sessions ORDER BY created_utc, created_order"))
      out.push_back(ReadSession(row));
    return out;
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
    const std::string select = std::string("SELECT ") + kCalibrationColumns + ", body FROM calibrations ";
    const pqxx::result row =
        version > 0 ? r.exec_params(select + "WHERE serial = $1 AND version = $2", serial, version)
                    : r.exec_params(select + "WHERE serial = $1 ORDER BY version DESC LIMIT 1", serial);
    if (row.empty())
      return Status(StatusCode::kNotFound,
                    version > 0 ? "no calibration " + serial + " version " + std::to_string(version)
                                : "no calibration is stored for serial " + serial);
    return ReadCalibration(row[0], true);
  });
}

Result<CalibrationRecord> PostgresStorage::GetCalibrationOfSession(const std::string& id) {
  return Run("read calibration", false, [&](pqxx::connection& c) -> Result<CalibrationRecord> {
    pqxx::read_transaction r(c);
    const pqxx::result row =
        r.exec_params(std::string("SELECT ") + kCalibrationColumns +
                          ", body FROM calibrations WHERE session_id = $1 ORDER BY version "
                          "LIMIT 1",
                      id);
    if (row.empty()) return Status(StatusCode::kNotFound, "session " + id + " made no calibration");
    return ReadCalibration(row[0], true);
  });
}

Result<std::vector<CalibrationRecord>> PostgresStorage::ListCalibrations(const std::string& serial) {
  return Run("list calibrations", false, [&](pqxx::connection& c) -> Result<std::vector<CalibrationRecord>> {
    pqxx::read_transaction r(c);
    std::vector<CalibrationRecord> out;
    for (const pqxx::row& row : r.exec_params(std::string("SELECT ") + kCalibrationColumns +
                                                  " FROM calibrations WHERE serial = $1 ORDER BY version",
                                              serial))
      out.push_back(ReadCalibration(row, false));
    return out;
  });
}

Result<SessionRecord> PostgresStorage::ClaimSession(const std::string& id, std::string* previous_holder) {
  if (previous_holder) previous_holder->clear();
  return Run("take over session", true, [&](pqxx::connection& c) -> Result<SessionRecord> {
    pqxx::work w(c);
    // The row lock waits for a write of the holder in flight: what it committed is read here.
    const pqxx::result row = w.exec_params(
        std::string("SELECT ") + kSessionColumns + ", holder FROM sessions WHERE id = $1 FOR UPDATE", id);
    if (row.empty()) return Status(StatusCode::kNotFound, "no session " + id);
    const std::string holder = row[0][13].as<std::string>();
    if (holder == node_) return ReadSession(row[0]);
    // The holder's lock is free (for this transaction) only when its connection has closed.
    if (!holder.empty() &&
        !w.exec_params1(std::string("SELECT pg_try_advisory_xact_lock(") + kNodeLock + ")", holder)[0]
             .as<bool>())
      return Status(StatusCode::kUnavailable,
                    fmt::format("{} ({}), which is running: stream through it, or wait until it stops",
                                kHeldElsewhere, Quoted(holder, 200)));
    w.exec_params("UPDATE sessions SET holder = $1 WHERE id = $2", node_, id);
    w.commit();
    if (previous_holder) *previous_holder = holder;
    return ReadSession(row[0]);
  });
}

Result<std::vector<std::string>> PostgresStorage::HeldOpenSessions() {
  return Run("list held sessions", false, [&](pqxx::connection& c) -> Result<std::vector<std::string>> {
    pqxx::read_transaction r(c);
    std::vector<std::string> out;
    for (const pqxx::row& row :
         r.exec_params("SELECT id FROM sessions WHERE holder = $1 AND state = $2", node_, kStateOpen))
      out.push_back(row[0].as<std::string>());
    return out;
  });
}

Result<std::vector<std::string>> PostgresStorage::IdleOpenSessionsElsewhere(double idle_s) {
  return Run("list idle sessions", false, [&](pqxx::connection& c) -> Result<std::vector<std::string>> {
    pqxx::read_transaction r(c);
    std::vector<std::string> out;
    // updated_utc is "YYYY-MM-DDTHH:MM:SSZ" (NowUtc), which sorts as the time does.
    for (const pqxx::row& row :
         r.exec_params("SELECT id FROM sessions WHERE state = $1 AND holder <> $2 AND updated_utc < "
                       "to_char((now() AT TIME ZONE 'UTC') - make_interval(secs => $3), "
                       "'YYYY-MM-DD\"T\"HH24:MI:SS\"Z\"') "
                       "ORDER BY created_order LIMIT 64",
                       kStateOpen, node_, idle_s))
      out.push_back(row[0].as<std::string>());
    return out;
  });
}

}  // namespace astrocal::server
