// Several servers on one PostgreSQL database (issue 15, part 2; issue 23, item 3; docs/ROBUSTNESS.md §7):
// this server's lease (a row of `nodes` renewed by the database's clock, and an advisory lock of its name,
// both on a connection of its own kept by a watchdog), its fence, and the sessions it takes over, lets go of,
// and finds idle.
#include "postgres_support.h"

namespace astrocal::server {

using namespace postgres_detail;

namespace {

using Clock = std::chrono::steady_clock;

int64_t Nanos(Clock::time_point t) {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
}

}  // namespace

void PostgresStorage::HoldNodeLock() {
  auto c = std::make_unique<pqxx::connection>(url_);
  {
    pqxx::nontransaction n(*c);
    // A server whose machine is gone (no FIN) is noticed by PostgreSQL's keepalives within about 11 s; one
    // whose process died, at once. The lock may wait that long for the backend of a connection just lost.
    n.exec(kKeepalives);
    n.exec("SET statement_timeout = 0");
    n.exec_params(std::string("SELECT pg_advisory_lock(") + kNodeLock + ")", node_);
  }
  lock_connection_ = std::move(c);  // only once the lock is held: else the watchdog tries again
}

bool PostgresStorage::RenewLease() {
  const Clock::time_point sent = Clock::now();
  pqxx::nontransaction n(*lock_connection_);
  // The database's clock sets the deadline, and the database's clock is the one every write and takeover
  // compares with: the nodes' own clocks never meet.
  std::string identity = "no tables of astrocal";
  try {
    const pqxx::row r = n.exec_params1(
        "WITH lease AS (INSERT INTO nodes (name, lease_until, started_utc) VALUES ($1, clock_timestamp() + "
        "make_interval(secs => $2), $3) ON CONFLICT (name) DO UPDATE SET lease_until = EXCLUDED.lease_until "
        "RETURNING name) SELECT d.oid::text || '/' || to_regclass('sessions')::oid::text FROM pg_database d, "
        "lease WHERE d.datname = current_database()",
        node_, lease_s_, NowUtc());
    if (!r[0].is_null()) identity = r[0].as<std::string>();
  } catch (const pqxx::undefined_table&) {
    // The tables are gone (a database made again): the identity check below says so.
  }
  // Valid surely until the renewal's start plus the lease, less a margin for the clocks' rates and the
  // answer's way back.
  const double margin_s = std::min(1.0, lease_s_ / 4.0);
  if (identity_.empty()) identity_ = identity;
  if (identity == identity_) {
    lease_valid_until_ns_ = Nanos(sent) + static_cast<int64_t>((lease_s_ - margin_s) * 1e9);
  } else {
    const std::string fault = fmt::format(
        "the database {} was dropped and made again, or its tables were, while this server ran (the sessions "
        "table is not the one it opened: {} then, {} now): nothing more is stored or acknowledged; restart "
        "astrocal-server",
        shown_url_, identity_, identity);
    std::lock_guard<std::mutex> lock(health_mutex_);
    if (fault_.empty()) spdlog::critical("{}", fault);
    fault_ = fault;
    health_ = {false, fault};
    return false;
  }
  return true;
}

Status PostgresStorage::Fence(const char* what) const {
  const int64_t until = lease_valid_until_ns_.load();
  const int64_t now = Nanos(Clock::now());
  if (now < until) return Status::Ok();
  return Status(
             StatusCode::kUnavailable,
             fmt::format(
                 "PostgreSQL {}: {}: this server could not renew its lease for {:.1f} s (cluster.lease_s "
                 "= {:g} s), so another server may hold its sessions now: it does not acknowledge",
                 shown_url_, what, (now - until) * 1e-9 + lease_s_ - std::min(1.0, lease_s_ / 4.0), lease_s_))
      .WithReason(reason::kLeaseLapsed, 1.0);
}

void PostgresStorage::PauseLeaseForTest(bool paused) {
  lease_paused_ = paused;
}

void PostgresStorage::Watchdog() {
  const auto every =
      std::chrono::milliseconds(static_cast<int64_t>(std::clamp(lease_s_ / 4.0, 0.1, 1.0) * 1000));
  std::unique_lock<std::mutex> lock(watch_mutex_);
  while (!watch_cv_.wait_for(lock, every, [&] { return stopping_; })) {
    lock.unlock();
    if (!lease_paused_) {
      bool renewed = false;
      try {
        if (!lock_connection_) HoldNodeLock();
        renewed = RenewLease();
      } catch (const std::exception& e) {
        const bool was_valid = Fence("lease").ok();
        spdlog::warn("PostgreSQL {}: this server's lease could not be renewed ({}){}; connecting again",
                     shown_url_, Quoted(e.what(), 200),
                     was_valid ? "" : ": it has lapsed, and another server may take its sessions over");
        lock_connection_.reset();
        try {
          HoldNodeLock();
          renewed = RenewLease();
          spdlog::info("PostgreSQL {}: connected again as {}", shown_url_, node_);
        } catch (const std::exception& again) {
          spdlog::warn("PostgreSQL {}: not yet connected again ({})", shown_url_, Quoted(again.what(), 200));
        }
      }
      // The renewal is the small write that shows the database can be written again (health finds its own
      // way back); a lease that lapsed makes the server unwritable until one succeeds.
      std::lock_guard<std::mutex> health(health_mutex_);
      if (fault_.empty()) {
        if (renewed)
          health_ = {};
        else if (Status fenced = Fence("the lease"); !fenced.ok())
          health_ = {false, fenced.message()};
      }
    }
    lock.lock();
  }
}

Result<SessionRecord> PostgresStorage::ClaimSession(const std::string& id, std::string* previous_holder) {
  if (previous_holder) previous_holder->clear();
  if (Status st = Fence("take over session"); !st.ok()) return st;
  return Run("take over session", false, [&](pqxx::connection& c) -> Result<SessionRecord> {
    pqxx::work w(c);
    // The row lock waits for a write of the holder in flight: what it committed is read here. Not for ever:
    // a holder frozen mid-transaction keeps it until idle_in_transaction_session_timeout ends its backend.
    w.exec("SET LOCAL lock_timeout = '5s'");
    const pqxx::result row = w.exec_params(
        std::string("SELECT ") + kSessionColumns + ", holder FROM sessions WHERE id = $1 FOR UPDATE", id);
    if (row.empty()) return Status(StatusCode::kNotFound, "no session " + id);
    const std::string holder = row[0][15].as<std::string>();
    if (holder == node_) return ReadSession(row[0]);
    // The holder is gone when its lease has expired by the database's clock (a frozen node, a machine cut
    // off) or its lock is free (its process died: the lock's connection closed).
    if (!holder.empty()) {
      const bool expired =
          w.exec_params1(
               "SELECT NOT EXISTS (SELECT 1 FROM nodes WHERE name = $1 AND lease_until > clock_timestamp())",
               holder)[0]
              .as<bool>();
      if (!expired &&
          !w.exec_params1(std::string("SELECT pg_try_advisory_xact_lock(") + kNodeLock + ")", holder)[0]
               .as<bool>())
        return Status(StatusCode::kUnavailable,
                      fmt::format("{} ({}), which is running: stream through it, or wait until it stops",
                                  kHeldElsewhere, Quoted(holder, 200)))
            .WithReason(reason::kHeldElsewhere, 1.0);
    }
    w.exec_params("UPDATE sessions SET holder = $1 WHERE id = $2", node_, id);
    w.commit();
    if (previous_holder) *previous_holder = holder;
    return ReadSession(row[0]);
  });
}

Status PostgresStorage::ReleaseSession(const std::string& id) {
  return Run("let go of session", true, [&](pqxx::connection& c) -> Status {
    pqxx::nontransaction n(c);
    n.exec_params("UPDATE sessions SET holder = '' WHERE id = $1 AND holder = $2", id, node_);
    return Status::Ok();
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

Result<std::vector<std::string>> PostgresStorage::IdleOpenSessions(double idle_s) {
  return Run("list idle sessions", false, [&](pqxx::connection& c) -> Result<std::vector<std::string>> {
    pqxx::read_transaction r(c);
    std::vector<std::string> out;
    // updated_utc is "YYYY-MM-DDTHH:MM:SSZ" (NowUtc), which sorts as the time does.
    for (const pqxx::row& row :
         r.exec_params("SELECT id FROM sessions WHERE state = $1 AND updated_utc < "
                       "to_char((now() AT TIME ZONE 'UTC') - make_interval(secs => $2), "
                       "'YYYY-MM-DD\"T\"HH24:MI:SS\"Z\"') "
                       "ORDER BY created_order LIMIT 64",
                       kStateOpen, idle_s))
      out.push_back(row[0].as<std::string>());
    return out;
  });
}

}  // namespace astrocal::server
