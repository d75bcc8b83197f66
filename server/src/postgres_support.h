// What the PostgreSQL storage's files share (postgres_storage.cpp, postgres_nodes.cpp): the pooled connection
// of one call, the call's error handling (Run), the statements' column lists and row readers.
#pragma once

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <optional>
#include <pqxx/pqxx>
#include <string>

#include "postgres_storage.h"
#include "reasons.h"

namespace astrocal::server {

namespace postgres_detail {

constexpr const char* kNodeLock = "hashtext('astrocal server'), hashtext($1)";
constexpr const char* kKeepalives =
    "SET tcp_keepalives_idle = 5; SET tcp_keepalives_interval = 2; SET tcp_keepalives_count = 3";

// What every pooled connection sets: the keepalives, and an end to a transaction left open (a node frozen
// mid-transaction must not keep its row locks, and so its sessions, past its lease).
inline std::string PoolSettings(double lease_s) {
  return fmt::format("{}; SET idle_in_transaction_session_timeout = {}", kKeepalives,
                     static_cast<int64_t>(std::max(1000.0, lease_s * 1000.0)));
}

// In a write's WHERE: the session is held by the server named by parameter $n, whose lease has not expired by
// the database's clock.
inline std::string HeldBy(int n) {
  return fmt::format(
      "holder = ${0} AND EXISTS (SELECT 1 FROM nodes WHERE name = ${0} AND lease_until > clock_timestamp())",
      n);
}

// SQLSTATE classes of a database that cannot take writes now (disk full, out of memory, read-only, shutting
// down, too many connections): the write is UNAVAILABLE, "send it again".
inline bool Unwritable(const std::string& sqlstate) {
  return sqlstate.rfind("53", 0) == 0 || sqlstate.rfind("57", 0) == 0 || sqlstate == "25006" ||
         sqlstate.rfind("08", 0) == 0;
}

// The answer to a write whose update found no session held by this server: held by another, or none.
inline Status NotHeld(pqxx::transaction_base& w, const std::string& id, const std::string& node) {
  const pqxx::result r = w.exec_params("SELECT holder, state FROM sessions WHERE id = $1", id);
  if (r.empty()) return Status(StatusCode::kNotFound, "no session " + id);
  if (r[0][0].as<std::string>() == node &&
      !w.exec_params1(
            "SELECT EXISTS (SELECT 1 FROM nodes WHERE name = $1 AND lease_until > clock_timestamp())",
            node)[0]
           .as<bool>())
    return Status(StatusCode::kUnavailable,
                  fmt::format(
                      "session {}: this server's lease on the database has expired (it could not renew it "
                      "within cluster.lease_s), so another server may take the session over: nothing was "
                      "stored; open the session again with its key (OpenSession)",
                      id))
        .WithReason(reason::kLeaseLapsed, 1.0);
  if (r[0][0].as<std::string>() == node || r[0][1].as<std::string>() != kStateOpen)
    return Status(StatusCode::kFailedPrecondition,
                  fmt::format("session {} is {} as stored (ended through another server meanwhile?)", id,
                              r[0][1].as<std::string>()));
  return Status(StatusCode::kUnavailable,
                fmt::format("{} ({}) now: open it again with its key (OpenSession), through that server",
                            kHeldElsewhere, Quoted(r[0][0].as<std::string>(), 200)))
      .WithReason(reason::kHeldElsewhere);
}

constexpr const char* kSessionColumns =
    "id, session_key, serial, header, state, state_reason, last_sequence, last_sample_k, last_epoch_n, "
    "progress, created_utc, updated_utc, audit, owner, created_order";
constexpr const char* kCalibrationColumns =
    "serial, version, created_utc, session_id, estimator, estimator_version, calibration, imu_type";

inline std::string Bytes(const pqxx::field& f) {
  return f.is_null() ? std::string() : pqxx::binarystring(f).str();
}

inline std::optional<int64_t> OptionalInt(const pqxx::field& f) {
  if (f.is_null()) return std::nullopt;
  return f.as<int64_t>();
}

// An optional integer as a text parameter: "" is NULL (NULLIF($n, '')::bigint in the statement).
inline std::string OptionalText(const std::optional<int64_t>& v) {
  return v ? std::to_string(*v) : std::string();
}

inline SessionRecord ReadSession(const pqxx::row& r) {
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
  s.owner = r[13].as<std::string>();
  s.position = r[14].as<int64_t>();
  return s;
}

inline CalibrationRecord ReadCalibration(const pqxx::row& r) {
  CalibrationRecord c;
  c.serial = r[0].as<std::string>();
  c.version = r[1].as<int>();
  c.created_utc = r[2].as<std::string>();
  c.session_id = r[3].as<std::string>();
  c.estimator = r[4].as<std::string>();
  c.estimator_version = r[5].as<std::string>();
  c.calibration = Bytes(r[6]);
  c.imu_type = r[7].as<std::string>();
  return c;
}

}  // namespace postgres_detail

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
      // A node whose machine goes silent mid-transaction must not keep its row locks for the kernel's two
      // hours: PostgreSQL ends such a backend within about 11 s.
      pqxx::nontransaction n(*c_);
      n.exec(postgres_detail::PoolSettings(s_.lease_s_));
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

template <typename Body>
auto PostgresStorage::Run(const char* what, bool write, Body body)
    -> decltype(body(std::declval<pqxx::connection&>())) {
  if (write) {
    std::lock_guard<std::mutex> lock(health_mutex_);
    if (!fault_.empty()) return Status(StatusCode::kUnavailable, fault_).WithReason(reason::kDatabaseLost);
  }
  try {
    Lease c(*this);
    auto result = body(*c);
    if (write && result.ok()) {
      std::lock_guard<std::mutex> lock(health_mutex_);
      if (fault_.empty()) health_ = {};
    }
    return result;
  } catch (const std::exception& e) {
    return Failure(what, e, write);
  }
}

template <typename Body>
auto PostgresStorage::Write(const char* what, Body body)
    -> decltype(body(std::declval<pqxx::connection&>())) {
  if (Status st = Fence(what); !st.ok()) return st;
  auto result = Run(what, true, body);
  if (!result.ok()) return result;
  // Stored, but an answer later than the lease is not an acknowledgement: another server may hold the session
  // now. The station opens it again (anywhere) and learns what is stored.
  if (Status st = Fence(what); !st.ok())
    return Status(StatusCode::kUnavailable,
                  st.message() +
                      "; it may have been stored: open the session again with its key (OpenSession) to "
                      "learn the last acknowledged packet")
        .WithReason(reason::kLeaseLapsed, 1.0);
  return result;
}

}  // namespace astrocal::server
