// astrocal-server: the long-running calibration service (gRPC and REST, SQLite storage).
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <netdb.h>
#include <signal.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cerrno>
#include <condition_variable>
#include <cstring>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <thread>

#include "grpc_service.h"
#include "rest_gateway.h"
#include "session_manager.h"
#include "sqlite_storage.h"

namespace {

using astrocal::server::Limits;

constexpr const char* kServiceName = "astrocal.v1.CalibrationService";

// Why HOST:PORT cannot be listened on, found by trying (exclusively, as the server does).
std::string WhyCannotListen(const std::string& host, int port) {
  addrinfo hints{};
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_PASSIVE;
  addrinfo* found = nullptr;
  const std::string h = host.size() > 2 && host.front() == '[' ? host.substr(1, host.size() - 2) : host;
  if (getaddrinfo(h.c_str(), std::to_string(port).c_str(), &hints, &found) != 0 || found == nullptr)
    return "\"" + host + "\" is not a host name or address of this machine";
  std::string why = "the address is not usable";
  const int fd = socket(found->ai_family, found->ai_socktype, found->ai_protocol);
  if (fd >= 0) {
    if (bind(fd, found->ai_addr, found->ai_addrlen) != 0)
      why = errno == EADDRINUSE
                ? "the port is in use (another astrocal-server? `ss -ltnp` names the holder); "
                  "stop it or choose another port"
                : std::string(std::strerror(errno));
    close(fd);
  }
  freeaddrinfo(found);
  return why;
}

bool SplitHostPort(const std::string& s, std::string* host, int* port) {
  const size_t colon = s.rfind(':');
  if (colon == std::string::npos) return false;
  *host = s.substr(0, colon);
  try {
    *port = std::stoi(s.substr(colon + 1));
  } catch (...) {
    return false;
  }
  return *port >= 0 && *port < 65536 && !host->empty();
}

// Reads the config file (deploy/astrocal-server.json documents every key). Unknown keys are errors.
bool ReadConfig(const std::string& path, std::string* grpc_listen, std::string* http_listen, std::string* db,
                Limits* limits, std::string* error) {
  std::ifstream in(path);
  if (!in) {
    *error = "cannot read the config file " + path;
    return false;
  }
  const auto j = nlohmann::json::parse(in, nullptr, false);
  if (j.is_discarded() || !j.is_object()) {
    *error = path + ": not a JSON object";
    return false;
  }
  try {
    for (auto it = j.begin(); it != j.end(); ++it) {
      const std::string& k = it.key();
      if (k == "grpc_listen")
        *grpc_listen = it->get<std::string>();
      else if (k == "http_listen")
        *http_listen = it->get<std::string>();
      else if (k == "db")
        *db = it->get<std::string>();
      else if (k == "estimator") {
        const auto kind = astrocal::ParseEstimatorKind(it->get<std::string>());
        if (!kind) {
          *error = path + ": \"estimator\" must be paper, weighted, robust or batch";
          return false;
        }
        limits->estimator = *kind;
      } else if (k == "limits") {
        for (auto l = it->begin(); l != it->end(); ++l) {
          const std::string& n = l.key();
          if (n == "max_message_bytes")
            limits->max_message_bytes = l->get<int>();
          else if (n == "max_samples_per_packet")
            limits->max_samples_per_packet = l->get<int>();
          else if (n == "max_epochs_per_packet")
            limits->max_epochs_per_packet = l->get<int>();
          else if (n == "max_stars_per_epoch")
            limits->max_stars_per_epoch = l->get<int>();
          else if (n == "max_open_sessions")
            limits->max_open_sessions = l->get<int>();
          else if (n == "estimate_refresh_s")
            limits->estimate_refresh_s = l->get<double>();
          else {
            *error = path + ": unknown key limits." + n;
            return false;
          }
        }
      } else if (k.rfind("_", 0) == 0) {
        continue;  // comments
      } else {
        *error = path + ": unknown key " + k;
        return false;
      }
    }
  } catch (const std::exception& e) {
    *error = path + ": a value has the wrong type (" + e.what() + ")";
    return false;
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"astrocal-server — calibration service for astro-inertial navigation units (gRPC and REST)"};
  std::string grpc_listen = "127.0.0.1:50051", http_listen = "127.0.0.1:8080", db = "./astrocal.db", config;
  std::string log_level = "info";
  std::string estimator;
  app.add_option("--config", config, "JSON config file (see deploy/astrocal-server.json); flags override it");
  app.add_option("--grpc-listen", grpc_listen, "gRPC address HOST:PORT (port 0: any free port)")
      ->capture_default_str();
  app.add_option("--http-listen", http_listen, "REST address HOST:PORT (port 0: any free port)")
      ->capture_default_str();
  app.add_option("--db", db, "SQLite database file (created when missing)")->capture_default_str();
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error")->capture_default_str();
  app.add_option("--estimator", estimator,
                 "estimator of the stored calibrations: paper, weighted, robust or batch (default batch; the "
                 "paper's is always stored beside it)")
      ->check(CLI::IsMember({"paper", "weighted", "robust", "batch"}));
  app.set_version_flag("--version", "astrocal-server 0.2.0");
  // Parse once for --config, then apply the config, then the flags again so they win.
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 3;
  }
  Limits limits;
  if (!config.empty()) {
    std::string error;
    std::string cg = grpc_listen, ch = http_listen, cd = db;
    if (!ReadConfig(config, &cg, &ch, &cd, &limits, &error)) {
      std::cerr << "astrocal-server: " << error << "\n";
      return 3;
    }
    if (app.count("--grpc-listen") == 0) grpc_listen = cg;
    if (app.count("--http-listen") == 0) http_listen = ch;
    if (app.count("--db") == 0) db = cd;
  }
  if (!estimator.empty()) limits.estimator = *astrocal::ParseEstimatorKind(estimator);
  spdlog::set_default_logger(spdlog::stderr_color_mt("astrocal"));
  spdlog::set_level(spdlog::level::from_str(log_level));
  if (astrocal::Status s = limits.Validate(); !s.ok()) {
    spdlog::error("config: {}", s.message());
    return 3;
  }
  std::string http_host;
  int http_port = 0;
  if (!SplitHostPort(http_listen, &http_host, &http_port)) {
    spdlog::error("--http-listen \"{}\" is not HOST:PORT", http_listen);
    return 3;
  }

  // A file size limit (ulimit -f) or a full disk is an error of the write that meets it, never the end of the
  // process: the database then reports it, and the health service says NOT_SERVING.
  signal(SIGXFSZ, SIG_IGN);
  // SIGTERM and SIGINT are taken by sigwait below; every thread started from here inherits the mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  // Listen first, each port exclusively (no SO_REUSEPORT): a port in use stops the start before the database
  // is touched, and two servers never share a port.
  httplib::Server http;
  http.set_socket_options([](socket_t sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);  // a restart may take its port back at once
  });
  const int bound = http_port == 0 ? http.bind_to_any_port(http_host)
                                   : (http.bind_to_port(http_host, http_port) ? http_port : -1);
  if (bound <= 0) {
    spdlog::error("cannot listen for REST on {}: {}", http_listen, WhyCannotListen(http_host, http_port));
    return 3;
  }
  astrocal::server::CalibrationServiceImpl service;
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int grpc_port = 0;
  builder.AddListeningPort(grpc_listen, grpc::InsecureServerCredentials(), &grpc_port);
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.SetMaxReceiveMessageSize(limits.max_message_bytes);
  builder.RegisterService(&service);
  std::unique_ptr<grpc::Server> rpc_server = builder.BuildAndStart();
  if (!rpc_server || grpc_port == 0) {
    std::string host;
    int port = 0;
    spdlog::error("cannot listen for gRPC on {}: {}", grpc_listen,
                  SplitHostPort(grpc_listen, &host, &port) ? WhyCannotListen(host, port) : "not HOST:PORT");
    return 3;
  }
  grpc::HealthCheckServiceInterface* health = rpc_server->GetHealthCheckService();
  health->SetServingStatus(kServiceName, false);
  health->SetServingStatus(false);

  auto storage = astrocal::server::SqliteStorage::Open(db);
  if (!storage.ok()) {
    spdlog::error("{}", storage.status().message());
    rpc_server->Shutdown();
    return 3;
  }
  astrocal::server::Metrics metrics;
  astrocal::server::SessionManager manager(**storage, limits, metrics);
  if (astrocal::Status s = manager.Recover(); !s.ok()) {
    spdlog::error("recovering the open sessions failed: {}", s.message());
    rpc_server->Shutdown();
    return 1;
  }
  service.Attach(manager);
  astrocal::server::InstallRoutes(http, manager, metrics);
  std::thread http_thread([&] { http.listen_after_bind(); });

  // The health service follows the database: NOT_SERVING while it cannot be written.
  std::mutex health_mutex;
  std::condition_variable health_cv;
  bool stopping = false;
  std::thread health_thread([&] {
    std::optional<bool> serving;
    std::unique_lock<std::mutex> lock(health_mutex);
    while (!stopping) {
      const bool writable = manager.Health().writable;
      if (serving != writable) {
        health->SetServingStatus(kServiceName, writable);
        health->SetServingStatus(writable);
        serving = writable;
      }
      health_cv.wait_for(lock, std::chrono::milliseconds(200));
    }
  });

  const std::string grpc_host = grpc_listen.substr(0, grpc_listen.rfind(':'));
  std::cout << "astrocal-server: listening grpc=" << grpc_host << ":" << grpc_port << " http=" << http_host
            << ":" << bound << " db=" << db << std::endl;
  spdlog::info("listening: gRPC {}:{}, REST {}:{}, database {}, estimator {}", grpc_host, grpc_port,
               http_host, bound, db, astrocal::EstimatorKindName(limits.estimator));

  int sig = 0;
  sigwait(&signals, &sig);
  spdlog::info("signal {}: draining and stopping", sig);
  {
    std::lock_guard<std::mutex> lock(health_mutex);
    stopping = true;
  }
  health_cv.notify_all();
  health_thread.join();
  health->SetServingStatus(false);
  manager.Shutdown();
  rpc_server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(10));
  http.stop();
  http_thread.join();
  spdlog::info("stopped");
  return 0;
}
