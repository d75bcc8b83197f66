// What the SQLite storage is built of: statements that reset themselves, errors that say whether the database
// or the statement failed, connections opened with the project's pragmas (the lock and the files:
// sqlite_files.h).
#pragma once

#include <sqlite3.h>

#include <cstdint>
#include <optional>
#include <string>

#include "astrocal/core/status.h"

namespace astrocal::server {

// A cached prepared statement in use: bind, step, read columns. It is reset and its bindings cleared when it
// goes out of scope, so it never holds a read transaction past the call that stepped it.
class Statement {
 public:
  Statement() = default;
  Statement(sqlite3* db, sqlite3_stmt* st) : db_(db), st_(st) {}
  ~Statement();
  Statement(Statement&& other) noexcept : db_(other.db_), st_(other.st_) { other.st_ = nullptr; }
  Statement& operator=(Statement&&) = delete;
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  explicit operator bool() const { return st_ != nullptr; }
  Statement& Text(int i, const std::string& s);
  Statement& Blob(int i, const std::string& s);
  Statement& Int(int i, int64_t v);
  // SQLITE_ROW, SQLITE_DONE or an error code.
  int Step();
  Statement& OptionalInt(int i, std::optional<int64_t> v);  // NULL when absent
  std::string ColumnText(int i) const;
  int64_t ColumnInt(int i) const;
  std::optional<int64_t> ColumnOptionalInt(int i) const;

 private:
  sqlite3* db_ = nullptr;
  sqlite3_stmt* st_ = nullptr;
};

// Errors of the database or its disk (full, read-only, I/O, locked), as opposed to errors of a statement: the
// storage is then unwritable (health NOT_SERVING) and the write answered UNAVAILABLE, to be sent again.
bool IsStorageFault(int sqlite_code);
// The connection's last error as a Status: kUnavailable for a storage fault, kInternal otherwise.
Status SqlError(sqlite3* db, const std::string& what);
Status Exec(sqlite3* db, const char* sql);
// A connection with the project's pragmas: the writer's WAL, synchronous=FULL and foreign keys, or a reader's
// query_only.
Status OpenConnection(const std::string& path, bool reader, sqlite3** db);

}  // namespace astrocal::server
