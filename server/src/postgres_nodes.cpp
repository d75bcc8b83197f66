// Several servers on one PostgreSQL database (issue 15, part 2; docs/ROBUSTNESS.md §7): this server's lease
// (an advisory lock of its name on a connection of its own, kept by a watchdog) and the sessions it takes
// over, lets go of, and finds idle.
#include "postgres_support.h"

namespace astrocal::server {

using namespace postgres_detail;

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

Result<SessionRecord> PostgresStorage::ClaimSession(const std::string& id, std::string* previous_holder) {
  if (previous_holder) previous_holder->clear();
  return Run("take over session", false, [&](pqxx::connection& c) -> Result<SessionRecord> {
    pqxx::work w(c);
    // The row lock waits for a write of the holder in flight: what it committed is read here. Not for ever:
    // a holder whose machine vanished mid-transaction keeps it until PostgreSQL ends its backend.
    w.exec("SET LOCAL lock_timeout = '5s'");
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
