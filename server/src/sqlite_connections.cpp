// The SQLite storage's connections: prepared statements kept per connection, and the readers' pool
// (sqlite_storage.h).
#include <spdlog/spdlog.h>

#include "sqlite_storage.h"

namespace astrocal::server {

Statement SqliteStorage::Connection::Prepare(const std::string& sql) {
  auto it = statements.find(sql);
  if (it != statements.end()) return Statement(db, it->second);
  sqlite3_stmt* st = nullptr;
  if (sqlite3_prepare_v3(db, sql.c_str(), -1, SQLITE_PREPARE_PERSISTENT, &st, nullptr) != SQLITE_OK)
    return Statement();
  statements.emplace(sql, st);
  return Statement(db, st);
}

int SqliteStorage::Connection::Active() const {
  int n = 0;
  for (const auto& [sql, st] : statements) n += sqlite3_stmt_busy(st) ? 1 : 0;
  return n;
}

SqliteStorage::Connection::~Connection() {
  for (auto& [sql, st] : statements) sqlite3_finalize(st);
  if (db) sqlite3_close(db);
}

SqliteStorage::Reader::Reader(SqliteStorage& s) : s_(s) {
  std::unique_lock<std::mutex> lock(s_.readers_mutex_);
  s_.readers_cv_.wait(lock, [&] { return !s_.idle_readers_.empty(); });
  c_ = s_.idle_readers_.back();
  s_.idle_readers_.pop_back();
}

SqliteStorage::Reader::~Reader() {
  // Statements reset themselves; a statement still active here would pin an old snapshot of the database for
  // every later read on this connection, so it is a bug worth a log line, and it is undone.
  if (const int active = c_->Active(); active > 0) {
    spdlog::error("database {}: {} read statement(s) left active; reset (a bug: please report it)", s_.path_,
                  active);
    for (auto& [sql, st] : c_->statements) sqlite3_reset(st);
  }
  {
    std::lock_guard<std::mutex> lock(s_.readers_mutex_);
    s_.idle_readers_.push_back(c_);
  }
  s_.readers_cv_.notify_one();
}

int SqliteStorage::ActiveReadStatements() {
  std::lock_guard<std::mutex> lock(readers_mutex_);
  int n = 0;
  for (const auto& c : readers_) n += c->Active();
  return n;
}

}  // namespace astrocal::server
