#include "server_process.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <fstream>
#include <functional>
#include <future>
#include <mutex>
#include <thread>

#ifndef ASTROCAL_SERVER
#error "ASTROCAL_SERVER (the path of the built astrocal-server) must be defined"
#endif

namespace astrocal::testing {

namespace fs = std::filesystem;

namespace {

// A test's client that writes to a connection its server closed (a refused body, a server stopped) gets EPIPE
// from the write, as every client library does, instead of the end of the test process.
[[maybe_unused]] const bool kBrokenPipesAreErrors = [] {
  signal(SIGPIPE, SIG_IGN);
  return true;
}();

// Forks on one thread that lives as long as the test process. A server in a test stops by itself when its
// test dies (a crash, ctest's timeout): the child asks the kernel for SIGKILL when its parent goes, and
// "parent" for PR_SET_PDEATHSIG is the forking *thread*, so forking from a station or killer thread that ends
// early would take the server down with it.
pid_t ForkOnLongLivedThread(std::function<void()> in_child) {
  struct Job {
    std::function<void()> in_child;
    std::promise<pid_t> pid;
  };
  // Never destroyed: the spawner thread waits on them until the process ends (glibc's condition variable
  // destructor would wait for it at exit).
  static std::mutex& mutex = *new std::mutex;
  static std::condition_variable& wake = *new std::condition_variable;
  static std::deque<Job>* jobs = new std::deque<Job>;
  static std::once_flag started;
  std::call_once(started, [] {
    std::thread([] {
      for (;;) {
        std::unique_lock lock(mutex);
        wake.wait(lock, [] { return !jobs->empty(); });
        Job job = std::move(jobs->front());
        jobs->pop_front();
        lock.unlock();
        const pid_t parent = getpid();
        const pid_t pid = fork();
        if (pid == 0) {
          prctl(PR_SET_PDEATHSIG, SIGKILL);
          if (getppid() != parent) _exit(127);  // the test ended between fork and prctl
          job.in_child();
          _exit(127);
        }
        job.pid.set_value(pid);
      }
    }).detach();
  });
  std::future<pid_t> pid;
  {
    std::lock_guard lock(mutex);
    jobs->push_back({std::move(in_child), {}});
    pid = jobs->back().pid.get_future();
  }
  wake.notify_one();
  return pid.get();
}

}  // namespace

fs::path TestTempDir() {
  // A folder made new for this process (mkdtemp), never one an earlier process of the same pid left: a test
  // that found another run's database there would open its sessions again (seen on a machine with thousands
  // of old folders). Removed when the process ends with every test passed; kept for a look after a failure.
  static const fs::path* const dir = [] {
    std::string pattern =
        (fs::temp_directory_path() / ("astrocal_test_" + std::to_string(::getpid()) + "_XXXXXX")).string();
    if (::mkdtemp(pattern.data()) == nullptr) {
      std::perror("astrocal tests: mkdtemp");
      std::abort();
    }
    return new fs::path(pattern);  // never destroyed: the removal at exit reads it
  }();
  static const bool removed_at_exit = [] {
    return std::atexit([] {
             if (::testing::UnitTest::GetInstance()->Passed()) {
               std::error_code ignored;
               fs::remove_all(*dir, ignored);
             }
           }) == 0;
  }();
  (void)removed_at_exit;
  return *dir;
}

int FreeLoopbackPort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    close(fd);
    return 0;
  }
  socklen_t len = sizeof addr;
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  close(fd);
  return ntohs(addr.sin_port);
}

ServerProcess::ServerProcess(ServerOptions options) : options_(std::move(options)) {
  static std::atomic<int> count{0};
  log_path_ = TestTempDir() / ("server" + std::to_string(count++) + ".log");
  int out[2];
  if (pipe(out) != 0) return;
  pid_ = ForkOnLongLivedThread([&] {
    dup2(out[1], 1);
    const int log = open(log_path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(log, 2);
    close(out[0]);
    if (options_.file_size_limit_bytes) {
      // The soft limit only: a test may raise it again on the running server (prlimit) without privileges.
      rlimit limit{static_cast<rlim_t>(*options_.file_size_limit_bytes), RLIM_INFINITY};
      setrlimit(RLIMIT_FSIZE, &limit);
    }
    std::vector<std::string> args = {ASTROCAL_SERVER,
                                     "--grpc-listen",
                                     "127.0.0.1:" + std::to_string(options_.grpc_port),
                                     "--http-listen",
                                     "127.0.0.1:" + std::to_string(options_.http_port),
                                     "--db",
                                     options_.db,
                                     "--log-level",
                                     options_.log_level};
    if (!options_.config.empty()) args.insert(args.end(), {"--config", options_.config});
    args.insert(args.end(), options_.extra_args.begin(), options_.extra_args.end());
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
  });
  close(out[1]);
  // The first line names the ports: "astrocal-server: listening grpc=H:P http=H:P db=…".
  std::string line;
  pollfd p{out[0], POLLIN, 0};
  char c;
  const int timeout_ms = static_cast<int>(options_.start_timeout.count() * 1000);
  while (line.find('\n') == std::string::npos && poll(&p, 1, timeout_ms) > 0 && read(out[0], &c, 1) == 1)
    line += c;
  close(out[0]);
  listening_line_ = line;
  const size_t g = line.find("grpc="), h = line.find("http=");
  if (g == std::string::npos || h == std::string::npos) return;
  grpc_address_ = line.substr(g + 5, line.find(' ', g) - g - 5);
  const std::string http = line.substr(h + 5, line.find(' ', h) - h - 5);
  http_port_ = std::stoi(http.substr(http.rfind(':') + 1));
}

ServerProcess::~ServerProcess() {
  Stop(SIGTERM);
}

int ServerProcess::grpc_port() const {
  return grpc_address_.empty() ? 0 : std::stoi(grpc_address_.substr(grpc_address_.rfind(':') + 1));
}

std::unique_ptr<v1::CalibrationService::Stub> ServerProcess::Stub() const {
  return v1::CalibrationService::NewStub(
      grpc::CreateChannel(grpc_address_, grpc::InsecureChannelCredentials()));
}

int ServerProcess::WaitForExit(std::chrono::milliseconds timeout) {
  if (pid_ <= 0) return -1;
  const auto until = std::chrono::steady_clock::now() + timeout;
  int status = 0;
  while (std::chrono::steady_clock::now() < until) {
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      pid_ = -1;
      return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return -1;
}

int ServerProcess::Stop(int signal, std::chrono::milliseconds timeout) {
  if (pid_ <= 0) return -1;
  kill(pid_, signal);
  if (const int code = WaitForExit(timeout); pid_ <= 0) return code;
  kill(pid_, SIGKILL);
  waitpid(pid_, nullptr, 0);
  pid_ = -1;
  return -1;
}

std::string ServerProcess::Log() const {
  std::ifstream in(log_path_);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

}  // namespace astrocal::testing
