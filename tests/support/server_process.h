// One astrocal-server process for the tests that need a real one: loopback only, free ports unless given,
// its standard error kept in a log file; it stops itself (SIGTERM, then SIGKILL) when destroyed.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/v1/calibration.grpc.pb.h"

namespace astrocal::testing {

struct ServerOptions {
  std::string db;
  std::string config{};  // a --config file, when not empty
  int grpc_port = 0;     // 0: any free port
  int http_port = 0;
  std::string log_level = "warn";
  std::vector<std::string> extra_args{};  // appended to the command line
  std::optional<long>
      file_size_limit_bytes{};  // RLIMIT_FSIZE of the server (a full disk, as far as it knows)
  std::chrono::seconds start_timeout{30};
};

class ServerProcess {
 public:
  // Starts the server and waits for its "listening" line (or its exit).
  explicit ServerProcess(ServerOptions options);
  ~ServerProcess();
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  bool ok() const { return !grpc_address_.empty(); }
  const std::string& grpc_address() const { return grpc_address_; }
  int grpc_port() const;
  int http_port() const { return http_port_; }
  pid_t pid() const { return pid_; }
  std::unique_ptr<v1::CalibrationService::Stub> Stub() const;
  // SIGTERM drains and stops; SIGKILL is a crash. Returns the exit status (WEXITSTATUS), or -1 when it was
  // killed by a signal or had to be killed after timeout.
  int Stop(int signal, std::chrono::milliseconds timeout = std::chrono::seconds(10));
  // Waits for a server that exits by itself (a refused start); its exit code, or -1 after the timeout.
  int WaitForExit(std::chrono::milliseconds timeout = std::chrono::seconds(30));
  // What the server wrote on standard error so far.
  std::string Log() const;
  // Its first line on standard output ("astrocal-server: listening grpc=… http=… db=…").
  const std::string& listening_line() const { return listening_line_; }

 private:
  ServerOptions options_;
  pid_t pid_ = -1;
  std::string grpc_address_;
  std::string listening_line_;
  int http_port_ = 0;
  std::filesystem::path log_path_;
};

// A TCP port on 127.0.0.1 that was free a moment ago.
int FreeLoopbackPort();

// A fresh folder under the system's temporary folder, for this test process.
std::filesystem::path TestTempDir();

}  // namespace astrocal::testing
