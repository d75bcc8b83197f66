// PostgreSQL's group commit of packets (issue 24, item 6): kWriters writer threads each take a batch of the
// waiting packets of every session and store it in one statement, committed on its own: one round trip and
// one commit for up to kMaxBatchWrites packets, each still acknowledged only after that commit. Every row of
// the batch checks, in that statement, that this server holds the session and that its lease has not expired
// (as AppendPacket does for one packet), and the batch is fenced before and after like every write. A packet
// whose session is not held is answered as AppendPacket would (NotHeld); a batch that fails for a reason of
// its data rather than of the database (a sequence stored already: a bug, not a station's fault) is stored
// again packet by packet, so that each packet gets its own answer.
#include <fmt/format.h>
#include <pthread.h>
#include <spdlog/spdlog.h>

#include <set>

#include "postgres_support.h"

namespace astrocal::server {

using namespace postgres_detail;

namespace {

// The batch's statement for n packets: $1..$6n the packets' text fields, $6n+1..$8n their bytes (audit,
// payload), $8n+1 this server's name.
std::string BatchStatement(size_t n) {
  std::string values;
  for (size_t i = 0; i < n; ++i) {
    const size_t t = 6 * i, b = 6 * n + 2 * i;
    values += fmt::format(
        "{}(${}, ${}::bigint, NULLIF(${}, '')::bigint, NULLIF(${}, '')::bigint, ${}, ${}::boolean, "
        "${}::bytea, "
        "${}::bytea)",
        i ? ", " : "", t + 1, t + 2, t + 3, t + 4, t + 5, t + 6, b + 1, b + 2);
  }
  const size_t node = 8 * n + 1;
  return fmt::format(
      "WITH input (id, seq, k, n, utc, has_audit, audit, payload) AS (VALUES {}), "
      "up AS (UPDATE sessions s SET last_sequence = i.seq, last_sample_k = i.k, last_epoch_n = i.n, "
      "updated_utc = i.utc, audit = CASE WHEN i.has_audit THEN i.audit ELSE s.audit END FROM input i "
      "WHERE s.id = i.id AND s.{} RETURNING s.id, i.seq, i.payload) "
      "INSERT INTO packets (session_id, sequence, payload) SELECT id, seq, payload FROM up RETURNING "
      "session_id",
      values, HeldBy(static_cast<int>(node)));
}

}  // namespace

void PostgresStorage::AppendPacketAsync(const std::string& session_id, int64_t sequence, std::string payload,
                                        std::optional<int64_t> last_sample_k,
                                        std::optional<int64_t> last_epoch_n, std::optional<std::string> audit,
                                        WriteDone done) {
  {
    std::lock_guard<std::mutex> lock(health_mutex_);
    if (!fault_.empty())
      return done(Status(StatusCode::kUnavailable, fault_).WithReason(reason::kDatabaseLost));
  }
  auto p = std::make_unique<PendingPacket>();
  const auto bytes = static_cast<int64_t>(payload.size());
  p->session_id = session_id;
  p->sequence = sequence;
  p->payload = std::move(payload);
  p->last_sample_k = last_sample_k;
  p->last_epoch_n = last_epoch_n;
  p->audit = std::move(audit);
  p->done = std::move(done);
  if (Status refused = packets_.Push(p, bytes); !refused.ok()) p->done(std::move(refused));
}

void PostgresStorage::StartWriters() {
  for (int i = 0; i < kWriters; ++i) {
    writers_.emplace_back([this] { WriterLoop(); });
    pthread_setname_np(writers_.back().native_handle(), ("astrocal-pg-" + std::to_string(i)).c_str());
  }
}

void PostgresStorage::StopWriters() {
  packets_.Stop();
  for (std::thread& t : writers_)
    if (t.joinable()) t.join();
}

void PostgresStorage::WriterLoop() {
  for (;;) {
    if (!packets_.WaitForWrites(std::chrono::seconds(1))) {
      if (packets_.stopping()) return;
      continue;
    }
    WriteQueue<PendingPacket>::Batch batch = packets_.Take(kMaxBatchWrites, kMaxBatchBytes);
    if (!batch.empty()) StoreBatch(batch);
  }
}

void PostgresStorage::StoreBatch(WriteQueue<PendingPacket>::Batch& batch) {
  std::set<std::string> stored;
  // One packet of a session at a time (its strand waits for the commit); should two come, each alone.
  std::set<std::string> sessions;
  for (const auto& p : batch) sessions.insert(p->session_id);
  bool one_by_one = sessions.size() != batch.size();
  const std::string now = NowUtc();
  const Status st = one_by_one ? Status::Ok() : Write("store packets", [&](pqxx::connection& c) -> Status {
    std::vector<std::string> text;
    std::vector<pqxx::binarystring> bytes;
    text.reserve(6 * batch.size());
    bytes.reserve(2 * batch.size());
    for (const auto& p : batch) {
      text.insert(text.end(), {p->session_id, std::to_string(p->sequence), OptionalText(p->last_sample_k),
                               OptionalText(p->last_epoch_n), now, p->audit ? "true" : "false"});
      bytes.emplace_back(p->audit.value_or(std::string()));
      bytes.emplace_back(p->payload);
    }
    pqxx::nontransaction n(c);
    try {
      const pqxx::result r =
          n.exec_params(BatchStatement(batch.size()), pqxx::prepare::make_dynamic_params(text),
                        pqxx::prepare::make_dynamic_params(bytes), node_);
      for (const pqxx::row& row : r) stored.insert(row[0].as<std::string>());
    } catch (const pqxx::sql_error& e) {
      if (Unwritable(e.sqlstate()) || e.sqlstate() == "55P03") throw;  // the database's fault: Failure
      spdlog::warn("PostgreSQL {}: a batch of {} packets was refused ({}): storing them one by one",
                   shown_url_, batch.size(), Quoted(e.what(), 300));
      one_by_one = true;
      return Status::Ok();
    }
    // The packets of sessions not held here: each answered why (a read; rare).
    for (auto& p : batch)
      if (!stored.count(p->session_id)) p->refused = NotHeld(n, p->session_id, node_);
    return Status::Ok();
  });
  for (auto& p : batch) {
    if (!st.ok())
      p->done(st);
    else if (one_by_one)
      p->done(
          AppendPacket(p->session_id, p->sequence, p->payload, p->last_sample_k, p->last_epoch_n, p->audit));
    else
      p->done(stored.count(p->session_id) ? Status::Ok() : p->refused);
  }
}

}  // namespace astrocal::server
