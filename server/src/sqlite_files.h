// The SQLite database's files under a running server (issue 23, item 1; docs/ROBUSTNESS.md §4).
//
// SQLite cannot see a database deleted, moved or replaced under it: an unlinked file stays readable and
// writable through its open descriptor, so every later commit goes into a file nobody will open again
// (SQLite's "How To Corrupt An SQLite Database File", §2.4 "Unlinking or renaming a database file while in
// use"). The server looks for it itself: DatabaseFiles records the device and inode of the database and its
// -wal and -shm files once they are open and compares them with what the paths name now. It uses stat only:
// opening and closing a descriptor of the database would drop the POSIX locks SQLite holds on it.
//
// DatabaseLock keeps one server per database in a way that deleting a file cannot undo: besides the flock of
// "<db>.lock" (which also holds across mount namespaces), an abstract Unix socket whose name is made from the
// database's canonical path, bound and listening for the life of the process. Linux frees it when the process
// ends, SIGKILL included, and it has no file to delete; a second server finds the holder's pid through it
// (SO_PEERCRED).
#pragma once

#include <sys/types.h>

#include <memory>
#include <optional>
#include <string>

#include "astrocal/core/status.h"

namespace astrocal::server {

// The absolute path of a database: its folder's real path and its name (the file need not exist yet).
std::string CanonicalDatabasePath(const std::string& path);

class DatabaseLock {
 public:
  // kUnavailable naming the holder's pid (and what to do) when another process holds the database.
  static Result<std::unique_ptr<DatabaseLock>> Take(const std::string& db_path);
  ~DatabaseLock();
  DatabaseLock(const DatabaseLock&) = delete;
  DatabaseLock& operator=(const DatabaseLock&) = delete;

  // The lock file deleted or replaced meanwhile: made again and locked again (the socket kept every other
  // server on this path out meanwhile; logged). kUnavailable when another process holds the new file.
  Status Check();

 private:
  DatabaseLock() = default;
  Status LockFile(bool at_start);
  std::string db_path_, lock_path_;
  int socket_fd_ = -1;
  int lock_fd_ = -1;
  dev_t lock_dev_ = 0;
  ino_t lock_ino_ = 0;
};

class DatabaseFiles {
 public:
  explicit DatabaseFiles(std::string db_path);
  // The files as they are now (after the connections are open); a -wal or -shm that does not exist yet is
  // recorded when it first appears.
  void Record();
  // OK while every recorded file is still the one at its path; else kUnavailable saying which file was
  // deleted or replaced, where the server still holds it open, and what to do.
  Status Check();

 private:
  struct File {
    std::string path;
    bool known = false;
    dev_t dev = 0;
    ino_t ino = 0;
  };
  std::string Fault(const File& f, bool deleted) const;
  std::string db_path_;
  File files_[3];  // the database, its -wal, its -shm
};

}  // namespace astrocal::server
