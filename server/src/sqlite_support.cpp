#include "sqlite_support.h"

#include <fmt/format.h>

#include "storage.h"

namespace astrocal::server {

// Errors of the database or its disk, as opposed to errors of a statement: the storage is then unwritable
// (health NOT_SERVING) and the write answered UNAVAILABLE, to be sent again.
bool IsStorageFault(int code) {
  switch (code & 0xff) {
    case SQLITE_FULL:
    case SQLITE_IOERR:
    case SQLITE_READONLY:
    case SQLITE_CANTOPEN:
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
    case SQLITE_PERM:
    case SQLITE_NOLFS:
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
    case SQLITE_NOMEM:
      return true;
    default:
      return false;
  }
}

Status SqlError(sqlite3* db, const std::string& what) {
  const int code = db ? sqlite3_extended_errcode(db) : SQLITE_CANTOPEN;
  std::string message = what + ": " + (db ? sqlite3_errmsg(db) : "no database");
  if ((code & 0xff) == SQLITE_FULL) message += " (free space on the database's disk)";
  if (!IsStorageFault(code)) return Status(StatusCode::kInternal, message);
  return Status(StatusCode::kUnavailable, message).WithReason(reason::kStorageUnavailable, 2.0);
}

Status Exec(sqlite3* db, const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    const int code = sqlite3_extended_errcode(db);
    Status s(IsStorageFault(code) ? StatusCode::kUnavailable : StatusCode::kInternal,
             std::string("SQL failed (") + sql + "): " + (err ? err : sqlite3_errmsg(db)));
    sqlite3_free(err);
    if (IsStorageFault(code)) return std::move(s).WithReason(reason::kStorageUnavailable, 2.0);
    return s;
  }
  return Status::Ok();
}

Status OpenConnection(const std::string& path, bool reader, sqlite3** db) {
  if (sqlite3_open_v2(path.c_str(), db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                      nullptr) != SQLITE_OK) {
    return Status(StatusCode::kUnavailable, "cannot open the database " + path + ": " + sqlite3_errmsg(*db) +
                                                " (check the --db path and its folder's permissions)");
  }
  sqlite3_busy_timeout(*db, 5000);
  // The writer's page cache holds the pages a commit of many sessions touches (each open session's last leaf
  // of the packets' index: ≈ 4 KiB a session), so that a commit at 1 000 stations reads none of them back.
  const char* pragmas = reader ? "PRAGMA foreign_keys=ON; PRAGMA query_only=ON;"
                               : "PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON; "
                                 "PRAGMA cache_size=-16384;";
  if (Status s = Exec(*db, pragmas); !s.ok()) return s;
  return Status::Ok();
}

// --- Statement
// ----------------------------------------------------------------------------------------------

Statement::~Statement() {
  if (st_) {
    sqlite3_reset(st_);
    sqlite3_clear_bindings(st_);
  }
}

Statement& Statement::Text(int i, const std::string& s) {
  sqlite3_bind_text(st_, i, s.data(), static_cast<int>(s.size()), SQLITE_TRANSIENT);
  return *this;
}

Statement& Statement::Blob(int i, const std::string& s) {
  sqlite3_bind_blob(st_, i, s.data(), static_cast<int>(s.size()), SQLITE_TRANSIENT);
  return *this;
}

Statement& Statement::Int(int i, int64_t v) {
  sqlite3_bind_int64(st_, i, v);
  return *this;
}

int Statement::Step() {
  return sqlite3_step(st_);
}

std::string Statement::ColumnText(int i) const {
  const auto* p = sqlite3_column_blob(st_, i);
  const int n = sqlite3_column_bytes(st_, i);
  return p ? std::string(static_cast<const char*>(p), static_cast<size_t>(n)) : std::string();
}

int64_t Statement::ColumnInt(int i) const {
  return sqlite3_column_int64(st_, i);
}

std::optional<int64_t> Statement::ColumnOptionalInt(int i) const {
  if (sqlite3_column_type(st_, i) == SQLITE_NULL) return std::nullopt;
  return sqlite3_column_int64(st_, i);
}

Statement& Statement::OptionalInt(int i, std::optional<int64_t> v) {
  if (v)
    sqlite3_bind_int64(st_, i, *v);
  else
    sqlite3_bind_null(st_, i);
  return *this;
}

}  // namespace astrocal::server
