#include "sqlite_files.h"

#include <dirent.h>
#include <fcntl.h>
#include <fmt/format.h>
#include <openssl/evp.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <climits>
#include <cstdlib>
#include <cstring>
#include <fstream>

namespace astrocal::server {

namespace {

std::string ProcessName(long pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/comm");
  std::string name;
  std::getline(in, name);
  return name;
}

std::string Holder(long pid) {
  if (pid <= 0) return "pid unknown";
  const std::string name = ProcessName(pid);
  return fmt::format("pid {}{}", pid, name.empty() ? "" : ", " + name);
}

// "\0astrocal-db/<first 32 hex digits of SHA-256(canonical path)>": an abstract socket name (no file).
sockaddr_un AbstractAddress(const std::string& canonical, socklen_t* length) {
  unsigned char digest[32];
  unsigned int n = 0;
  EVP_Digest(canonical.data(), canonical.size(), digest, &n, EVP_sha256(), nullptr);
  std::string name = "astrocal-db/";
  for (int i = 0; i < 16; ++i) name += fmt::format("{:02x}", digest[i]);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::memcpy(a.sun_path + 1, name.data(), name.size());
  *length = static_cast<socklen_t>(offsetof(sockaddr_un, sun_path) + 1 + name.size());
  return a;
}

// The pid of the process listening on the abstract address (SO_PEERCRED of a connection to it), or 0.
long ListenerPid(const sockaddr_un& address, socklen_t length) {
  const int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return 0;
  long pid = 0;
  if (connect(fd, reinterpret_cast<const sockaddr*>(&address), length) == 0) {
    ucred cred{};
    socklen_t len = sizeof cred;
    if (getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) == 0) pid = cred.pid;
  }
  ::close(fd);
  return pid;
}

std::string InUse(const std::string& db, const std::string& holder, const std::string& lock_path) {
  return fmt::format(
      "the database {} is in use by another process ({}; lock file {}): stop it, or give this server another "
      "--db",
      db, holder, lock_path);
}

// This process's descriptor of the file (dev, ino), as "/proc/PID/fd/N", or "" when it has none.
std::string DescriptorOf(dev_t dev, ino_t ino) {
  DIR* dir = opendir("/proc/self/fd");
  if (dir == nullptr) return {};
  std::string found;
  while (const dirent* e = readdir(dir)) {
    if (e->d_name[0] == '.') continue;
    struct stat st {};
    if (stat((std::string("/proc/self/fd/") + e->d_name).c_str(), &st) == 0 && st.st_dev == dev &&
        st.st_ino == ino) {
      found = fmt::format("/proc/{}/fd/{}", getpid(), e->d_name);
      break;
    }
  }
  closedir(dir);
  return found;
}

}  // namespace

std::string CanonicalDatabasePath(const std::string& path) {
  char resolved[PATH_MAX];
  if (realpath(path.c_str(), resolved) != nullptr) return resolved;
  const size_t slash = path.rfind('/');
  const std::string folder = slash == std::string::npos ? "." : slash == 0 ? "/" : path.substr(0, slash);
  const std::string name = slash == std::string::npos ? path : path.substr(slash + 1);
  if (realpath(folder.c_str(), resolved) == nullptr) return path;
  const std::string dir = resolved;
  return dir == "/" ? "/" + name : dir + "/" + name;
}

// --- DatabaseLock
// -------------------------------------------------------------------------------------------

Result<std::unique_ptr<DatabaseLock>> DatabaseLock::Take(const std::string& db_path) {
  std::unique_ptr<DatabaseLock> lock(new DatabaseLock());
  lock->db_path_ = db_path;
  lock->lock_path_ = db_path + ".lock";
  socklen_t length = 0;
  const sockaddr_un address = AbstractAddress(CanonicalDatabasePath(db_path), &length);
  lock->socket_fd_ = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (lock->socket_fd_ < 0)
    return Status(StatusCode::kUnavailable,
                  fmt::format("cannot make the lock of the database {}: {}", db_path, std::strerror(errno)));
  if (bind(lock->socket_fd_, reinterpret_cast<const sockaddr*>(&address), length) != 0) {
    const int err = errno;
    if (err != EADDRINUSE)
      return Status(StatusCode::kUnavailable,
                    fmt::format("cannot lock the database {}: {}", db_path, std::strerror(err)));
    return Status(StatusCode::kUnavailable,
                  InUse(db_path, Holder(ListenerPid(address, length)), lock->lock_path_));
  }
  if (listen(lock->socket_fd_, 1) != 0)
    return Status(StatusCode::kUnavailable,
                  fmt::format("cannot lock the database {}: {}", db_path, std::strerror(errno)));
  if (Status st = lock->LockFile(true); !st.ok()) return st;
  return lock;
}

DatabaseLock::~DatabaseLock() {
  if (lock_fd_ >= 0) ::close(lock_fd_);
  if (socket_fd_ >= 0) ::close(socket_fd_);
}

// An exclusive flock on "<db>.lock" holding this process's pid. The file is never removed by the server:
// removing it would let two processes lock two different files.
Status DatabaseLock::LockFile(bool at_start) {
  const int fd = ::open(lock_path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0)
    return Status(StatusCode::kUnavailable, fmt::format("cannot create the lock file {}: {} (check the --db "
                                                        "folder's permissions)",
                                                        lock_path_, std::strerror(errno)));
  if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    char text[32] = {};
    const ssize_t n = pread(fd, text, sizeof text - 1, 0);
    ::close(fd);
    if (err != EWOULDBLOCK)
      return Status(StatusCode::kUnavailable,
                    fmt::format("cannot lock {}: {}", lock_path_, std::strerror(err)));
    const long pid = n > 0 ? std::strtol(text, nullptr, 10) : 0;
    return Status(StatusCode::kUnavailable,
                  at_start ? InUse(db_path_, Holder(pid), lock_path_)
                           : fmt::format("the lock file {} was removed while this server ran, and another "
                                         "process ({}) has locked the new one: two servers may now use the "
                                         "database {}; stop that one, then restart this one",
                                         lock_path_, Holder(pid), db_path_));
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (ftruncate(fd, 0) != 0 || pwrite(fd, pid.data(), pid.size(), 0) != static_cast<ssize_t>(pid.size()))
    spdlog::warn("could not write the pid into {}: {}", lock_path_, std::strerror(errno));
  struct stat st {};
  if (fstat(fd, &st) == 0) {
    lock_dev_ = st.st_dev;
    lock_ino_ = st.st_ino;
  }
  if (lock_fd_ >= 0) ::close(lock_fd_);
  lock_fd_ = fd;
  return Status::Ok();
}

Status DatabaseLock::Check() {
  struct stat st {};
  if (stat(lock_path_.c_str(), &st) == 0 && st.st_dev == lock_dev_ && st.st_ino == lock_ino_)
    return Status::Ok();
  spdlog::warn("database {}: its lock file {} was removed or replaced while the server ran; locking it again",
               db_path_, lock_path_);
  return LockFile(false);
}

// --- DatabaseFiles
// ------------------------------------------------------------------------------------------

DatabaseFiles::DatabaseFiles(std::string db_path) : db_path_(std::move(db_path)) {
  files_[0].path = db_path_;
  files_[1].path = db_path_ + "-wal";
  files_[2].path = db_path_ + "-shm";
}

void DatabaseFiles::Record() {
  for (File& f : files_) {
    struct stat st {};
    f.known = stat(f.path.c_str(), &st) == 0;
    f.dev = st.st_dev;
    f.ino = st.st_ino;
  }
}

std::string DatabaseFiles::Fault(const File& f, bool deleted) const {
  const std::string held = DescriptorOf(f.dev, f.ino);
  const bool main = &f == &files_[0];
  std::string what =
      fmt::format("{} {} was {} while astrocal-server ran", main ? "the database file" : "the file", f.path,
                  deleted ? "deleted or moved" : "replaced by another file");
  what +=
      ": nothing more is stored or acknowledged, and every write is refused until the server is restarted";
  if (!held.empty())
    what += fmt::format(
        "; until then the file it wrote is still readable as {}: copy it back (cp {} {}) before you stop the "
        "server if its data are not elsewhere",
        held, held, f.path);
  return what;
}

Status DatabaseFiles::Check() {
  for (File& f : files_) {
    struct stat st {};
    const bool present = stat(f.path.c_str(), &st) == 0;
    if (!f.known) {  // a -wal or -shm not made yet when the storage opened
      if (present && &f != &files_[0]) {
        f.known = true;
        f.dev = st.st_dev;
        f.ino = st.st_ino;
      }
      continue;
    }
    if (!present) return Status(StatusCode::kUnavailable, Fault(f, true));
    if (st.st_dev != f.dev || st.st_ino != f.ino) return Status(StatusCode::kUnavailable, Fault(f, false));
  }
  return Status::Ok();
}

}  // namespace astrocal::server
