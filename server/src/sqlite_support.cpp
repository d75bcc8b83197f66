#include "sqlite_support.h"

#include <fcntl.h>
#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>

namespace astrocal::server {

namespace {

// The name of a process, for the message that says who holds the database.
std::string ProcessName(long pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/comm");
  std::string name;
  std::getline(in, name);
  return name;
}

// An exclusive lock on "<db>.lock" for the life of the process (released by the kernel when it ends, also by
// SIGKILL). The file is never removed: removing it would let two processes lock two different files.
}  // namespace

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
  return Status(IsStorageFault(code) ? StatusCode::kUnavailable : StatusCode::kInternal, message);
}

Status Exec(sqlite3* db, const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    const int code = sqlite3_extended_errcode(db);
    Status s(IsStorageFault(code) ? StatusCode::kUnavailable : StatusCode::kInternal,
             std::string("SQL failed (") + sql + "): " + (err ? err : sqlite3_errmsg(db)));
    sqlite3_free(err);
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
  const char* pragmas = reader ? "PRAGMA foreign_keys=ON; PRAGMA query_only=ON;"
                               : "PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON;";
  if (Status s = Exec(*db, pragmas); !s.ok()) return s;
  return Status::Ok();
}

// An exclusive lock on "<db>.lock" for the life of the process (released by the kernel when it ends, also by
// SIGKILL). The file is never removed: removing it would let two processes lock two different files.
Status TakeLock(const std::string& path, int* fd_out) {
  const std::string lock_path = path + ".lock";
  const int fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0)
    return Status(StatusCode::kUnavailable, fmt::format("cannot create the lock file {}: {} (check the --db "
                                                        "folder's permissions)",
                                                        lock_path, std::strerror(errno)));
  if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    char text[32] = {};
    const ssize_t n = pread(fd, text, sizeof text - 1, 0);
    ::close(fd);
    if (err != EWOULDBLOCK)
      return Status(StatusCode::kUnavailable,
                    fmt::format("cannot lock {}: {}", lock_path, std::strerror(err)));
    const long pid = n > 0 ? std::strtol(text, nullptr, 10) : 0;
    const std::string name = pid > 0 ? ProcessName(pid) : "";
    return Status(
        StatusCode::kUnavailable,
        fmt::format("the database {} is in use by another process ({}{}; lock file {}): stop it, or "
                    "give this server another --db",
                    path, pid > 0 ? fmt::format("pid {}", pid) : "pid unknown",
                    name.empty() ? "" : ", " + name, lock_path));
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (ftruncate(fd, 0) != 0 || pwrite(fd, pid.data(), pid.size(), 0) != static_cast<ssize_t>(pid.size()))
    spdlog::warn("could not write the pid into {}: {}", lock_path, std::strerror(errno));
  *fd_out = fd;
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
