// astrocal-server: the long-running calibration service (gRPC and REST, SQLite storage).
//
// Start: settings (flags over the config file) → both ports bound, exclusively (a port in use is exit 3
// before the database is touched) → the database locked and opened (exit 3 when another process holds it) →
// the open sessions recovered → serving. SIGTERM or SIGINT: the watches end with a final event, gRPC and REST
// drain, and the server exits 0.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <malloc.h>
#include <netdb.h>
#include <signal.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cerrno>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <optional>
#include <thread>

#include "astrocal/adapter/grpc_runtime.h"
#include "astrocal/core/build_info.h"
#include "auth.h"
#include "calibration_document.h"
#include "config.h"
#include "grpc_service.h"
#include "openapi.h"
#include "postgres_storage.h"
#include "reflection_v1.h"
#include "rest_gateway.h"
#include "rest_routes.h"
#include "session_manager.h"
#include "sqlite_storage.h"

namespace {

using astrocal::server::ServerConfig;

constexpr const char* kServiceName = "astrocal.v1.CalibrationService";
constexpr int kExitBadStart = 3;  // a setting, a port or the database stops the start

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

}  // namespace

int main(int argc, char** argv) {
  astrocal::adapter::PrepareGrpcRuntime();
  CLI::App app{"astrocal-server — calibration service for astro-inertial navigation units (gRPC and REST)"};
  ServerConfig defaults;
  std::string grpc_listen = defaults.grpc_listen, http_listen = defaults.http_listen, db = defaults.db,
              config;
  std::string log_level = "info";
  std::string estimator;
  astrocal::server::TlsSettings tls;
  std::string tokens_file;
  bool insecure = false;
  app.add_option("--config", config, "JSON config file (see deploy/astrocal-server.json); flags override it");
  // Given twice, the last wins (a wrapper's default, then the operator's own).
  app.add_option("--grpc-listen", grpc_listen, "gRPC address HOST:PORT (port 0: any free port)")
      ->capture_default_str()
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
  app.add_option("--http-listen", http_listen, "REST address HOST:PORT (port 0: any free port)")
      ->capture_default_str()
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
  app.add_option("--db", db,
                 "SQLite database file (created when missing), or postgresql://USER@HOST:PORT/DBNAME shared "
                 "by several nodes")
      ->capture_default_str();
  int db_connections = 0;
  app.add_option("--db-connections", db_connections,
                 "PostgreSQL: connections of the pool (default 4; the node keeps one more for its lease)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error")
      ->capture_default_str()
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
  app.add_option("--estimator", estimator,
                 "estimator of the stored calibrations: paper, weighted, robust or batch (default batch; the "
                 "paper's is always stored beside it)")
      ->check(CLI::IsMember(astrocal::EstimatorKindNames()));
  app.add_option("--tls-cert", tls.cert, "PEM certificate (chain) of both ports: TLS for gRPC and REST");
  app.add_option("--tls-key", tls.key, "PEM private key of --tls-cert");
  app.add_option("--tls-client-ca", tls.client_ca,
                 "PEM CA whose client certificates are required and verified (mutual TLS)");
  app.add_option("--auth-tokens", tokens_file,
                 "JSON tokens file {\"tokens\": [{\"name\", \"role\", \"sha256\"}]}: callers need a token "
                 "(reloaded on SIGHUP)");
  app.add_flag("--insecure", insecure,
               "allow an address beyond loopback without TLS and tokens (anyone reaching it may write)");
  app.set_version_flag("--version", "astrocal-server " + astrocal::VersionLine());
  bool openapi = false;
  app.add_flag("--openapi", openapi,
               "print the REST port's OpenAPI 3.0 description (what GET /openapi.json answers) and exit");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitBadStart;
  }
  if (openapi) {
    auto routes = astrocal::server::ServedRoutes();
    astrocal::Result<std::string> description = routes.status();
    if (routes.ok()) description = astrocal::server::OpenApiJson(*routes);
    if (!description.ok()) {
      std::fprintf(stderr, "astrocal-server: %s\n", description.status().message().c_str());
      return kExitBadStart;
    }
    std::fwrite(description->data(), 1, description->size(), stdout);
    std::fputc('\n', stdout);
    return 0;
  }
  spdlog::set_default_logger(spdlog::stderr_color_mt("astrocal"));
  spdlog::set_level(spdlog::level::from_str(log_level));

  // The config file first, then the flags given, which win.
  ServerConfig settings;
  if (!config.empty()) {
    auto read = astrocal::server::ReadConfigFile(config, settings);
    if (!read.ok()) {
      spdlog::error("{}", read.status().message());
      return kExitBadStart;
    }
    settings = *read;
  }
  if (app.count("--grpc-listen")) settings.grpc_listen = grpc_listen;
  if (app.count("--http-listen")) settings.http_listen = http_listen;
  if (app.count("--db")) settings.db = db;
  if (app.count("--db-connections")) settings.db_connections = db_connections;
  if (!estimator.empty()) settings.estimator = *astrocal::ParseEstimatorKind(estimator);
  if (app.count("--tls-cert")) settings.tls.cert = tls.cert;
  if (app.count("--tls-key")) settings.tls.key = tls.key;
  if (app.count("--tls-client-ca")) settings.tls.client_ca = tls.client_ca;
  if (app.count("--auth-tokens")) settings.tokens_file = tokens_file;
  if (insecure) settings.insecure = true;
  settings.estimator_version = "astrocal " + astrocal::VersionLine();  // what each stored calibration names
  if (astrocal::Status s = settings.Validate(); !s.ok()) {
    spdlog::error("config: {}", s.message());
    return kExitBadStart;
  }
  std::string http_host, grpc_host;
  int http_port = 0, grpc_port_asked = 0;
  if (!astrocal::server::SplitHostPort(settings.http_listen, &http_host, &http_port)) {
    spdlog::error("the REST address \"{}\" is not HOST:PORT", settings.http_listen);
    return kExitBadStart;
  }
  if (!astrocal::server::SplitHostPort(settings.grpc_listen, &grpc_host, &grpc_port_asked)) {
    spdlog::error("the gRPC address \"{}\" is not HOST:PORT", settings.grpc_listen);
    return kExitBadStart;
  }

  // Memory given back after a burst of large bodies (issue 23, item 2): a buffer of 256 KiB or more is its
  // own mapping, returned to the kernel when freed (glibc otherwise raises its mmap threshold to the largest
  // block freed, up to 32 MiB, and keeps every later one of that size in its arenas); at most 4 arenas (the
  // default 8 per core keeps a heap per request thread). The handlers trim what is left after a large body.
  mallopt(M_MMAP_THRESHOLD, 256 << 10);
  mallopt(M_ARENA_MAX, 4);
  // A file size limit (ulimit -f) or a full disk is an error of the write that meets it, never the end of the
  // process: the database then reports it, and the health service says NOT_SERVING.
  signal(SIGXFSZ, SIG_IGN);
  // A client that goes away while a TLS response is written (SSL_write has no MSG_NOSIGNAL) is an error of
  // that write, not the end of the server.
  signal(SIGPIPE, SIG_IGN);
  // SIGTERM and SIGINT are taken by sigwait below; every thread started from here inherits the mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  // The tokens and the TLS files, read before anything listens: a wrong file is exit 3 naming it.
  astrocal::server::Authenticator authenticator(settings.tokens_file);
  if (astrocal::Status s = authenticator.Reload(); !s.ok()) {
    spdlog::error("{}", s.message());
    return kExitBadStart;
  }
  std::shared_ptr<grpc::ServerCredentials> credentials = grpc::InsecureServerCredentials();
  if (settings.tls.enabled()) {
    auto made = astrocal::server::GrpcServerCredentials(settings.tls);
    if (!made.ok()) {
      spdlog::error("{}", made.status().message());
      return kExitBadStart;
    }
    credentials = *made;
  }
  if (settings.insecure)
    spdlog::warn(
        "--insecure: {} without {}: anyone who reaches the ports may open sessions and store "
        "calibrations",
        settings.grpc_listen,
        settings.tls.enabled()         ? "tokens"
        : settings.tokens_file.empty() ? "TLS and tokens"
                                       : "TLS");

  // Listen first, each port exclusively (no SO_REUSEPORT): a port in use stops the start before the database
  // is touched, and two servers never share a port.
  astrocal::server::HttpServer http(settings.limits);
  if (settings.tls.enabled()) {
    if (astrocal::Status s = http.EnableTls(settings.tls); !s.ok()) {
      spdlog::error("{}", s.message());
      return kExitBadStart;
    }
  }
  http.set_socket_options([](socket_t sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);  // a restart may take its port back at once
  });
  const int bound = http.Bind(http_host, http_port);
  if (bound <= 0) {
    spdlog::error("cannot listen for REST on {}: {}", settings.http_listen,
                  WhyCannotListen(http_host, http_port));
    return kExitBadStart;
  }
  astrocal::server::Metrics metrics;
  metrics.SetBuildInfo(astrocal::kVersion, astrocal::BuildCommit(), astrocal::BuildDirty(),
                       astrocal::BuildDate());
  http.OnErrorAnswered([&metrics](const std::string& code) { metrics.CountError(code, "rest"); });
  astrocal::server::BodyBudget body_budget(settings.limits.max_inflight_body_bytes,
                                           &metrics.body_bytes_in_flight);
  astrocal::server::CalibrationServiceImpl service(authenticator, body_budget);
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int grpc_port = 0;
  builder.AddListeningPort(settings.grpc_listen, credentials, &grpc_port);
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.SetMaxReceiveMessageSize(settings.limits.max_message_bytes);
  // gRPC's own buffers under a quota of the same budget (and the handlers' shares of it, grpc_service.cpp).
  grpc::ResourceQuota quota("astrocal-request-bodies");
  quota.Resize(static_cast<size_t>(settings.limits.max_inflight_body_bytes) * 2);
  builder.SetResourceQuota(quota);
  builder.RegisterService(&service);
  // Reflection v1 beside the plugin's v1alpha (reflection_v1.h); the services as both list them.
  astrocal::server::ReflectionV1Service reflection_v1(
      {"astrocal.v1.CalibrationService", "grpc.health.v1.Health", "grpc.reflection.v1.ServerReflection",
       "grpc.reflection.v1alpha.ServerReflection"});
  builder.RegisterService(&reflection_v1);
  std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> interceptors;
  interceptors.push_back(std::make_unique<astrocal::server::StatusMessageInterceptorFactory>(&metrics));
  builder.experimental().SetInterceptorCreators(std::move(interceptors));
  std::unique_ptr<grpc::Server> rpc_server = builder.BuildAndStart();
  if (!rpc_server || grpc_port == 0) {
    spdlog::error("cannot listen for gRPC on {}: {}", settings.grpc_listen,
                  WhyCannotListen(grpc_host, grpc_port_asked));
    return kExitBadStart;
  }
  grpc::HealthCheckServiceInterface* health = rpc_server->GetHealthCheckService();
  health->SetServingStatus(kServiceName, false);
  health->SetServingStatus(false);

  // --db postgresql://… is PostgreSQL (issue 15); a path is SQLite.
  const auto open_storage = [&]() -> astrocal::Result<std::unique_ptr<astrocal::server::Storage>> {
    const auto upcast = [](auto r) -> astrocal::Result<std::unique_ptr<astrocal::server::Storage>> {
      if (!r.ok()) return r.status();
      return std::unique_ptr<astrocal::server::Storage>(std::move(r).value());
    };
    if (astrocal::server::IsPostgresUrl(settings.db))
      return upcast(astrocal::server::PostgresStorage::Open(settings.db, settings.db_connections,
                                                            settings.cluster_lease_s, nullptr,
                                                            astrocal::server::ConvertStoredDocument));
    return upcast(
        astrocal::server::SqliteStorage::Open(settings.db, astrocal::server::ConvertStoredDocument));
  };
  auto storage = open_storage();
  if (!storage.ok()) {
    spdlog::error("{}", storage.status().message());
    rpc_server->Shutdown();
    return kExitBadStart;
  }
  astrocal::server::SessionManager manager(**storage, settings, metrics);
  if (astrocal::Status s = manager.Recover(); !s.ok()) {
    spdlog::error("recovering the open sessions failed: {}", s.message());
    rpc_server->Shutdown();
    return 1;
  }
  service.Attach(manager);
  if (astrocal::Status s =
          astrocal::server::InstallRoutes(http, manager, metrics, authenticator, body_budget);
      !s.ok()) {
    spdlog::error("the REST routes cannot be served: {}", s.message());
    rpc_server->Shutdown();
    return 1;
  }
  std::thread http_thread([&] { http.listen_after_bind(); });
  // Serving before the first line says so (and before a signal could find it not yet started, which stop()
  // would then miss).
  for (int i = 0; i < 5000 && !http.is_running(); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));

  // The health service follows the database: NOT_SERVING while it cannot be written.
  std::mutex health_mutex;
  std::condition_variable health_cv;
  bool stopping = false;
  // SERVING (or not) before the first line says the server listens: a client that reads that line and asks
  // the health service at once gets the database's state, never the NOT_SERVING of the start.
  std::optional<bool> serving = manager.Health().writable;
  health->SetServingStatus(kServiceName, *serving);
  health->SetServingStatus(*serving);
  std::thread health_thread([&] {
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

  const std::string shown_grpc_host = settings.grpc_listen.substr(0, settings.grpc_listen.rfind(':'));
  const std::string shown_db = astrocal::server::WithoutPassword(settings.db);  // never a password on a line
  std::cout << "astrocal-server: listening grpc=" << shown_grpc_host << ":" << grpc_port
            << " http=" << http_host << ":" << bound << " db=" << shown_db << std::endl;
  spdlog::info(
      "astrocal-server {}: gRPC {}:{}, REST {}:{}, database {}, estimator {}, {}, {}",
      astrocal::VersionLine(), shown_grpc_host, grpc_port, http_host, bound, shown_db,
      astrocal::EstimatorKindName(settings.estimator),
      !settings.tls.enabled()          ? "plaintext"
      : settings.tls.client_ca.empty() ? "TLS"
                                       : "TLS with client certificates",
      authenticator.enabled() ? "tokens from " + settings.tokens_file : "no tokens (every caller admin)");

  int sig = 0;
  for (;;) {
    sigwait(&signals, &sig);
    if (sig != SIGHUP) break;
    if (!authenticator.enabled()) {
      spdlog::info("SIGHUP: no tokens file to reload (--auth-tokens)");
    } else if (astrocal::Status s = authenticator.Reload(); !s.ok()) {
      spdlog::error("SIGHUP: the tokens file was not reloaded, the tokens in use stay: {}", s.message());
    } else {
      spdlog::info("SIGHUP: tokens reloaded from {}", settings.tokens_file);
    }
  }
  spdlog::info("signal {}: draining and stopping", sig);
  {
    std::lock_guard<std::mutex> lock(health_mutex);
    stopping = true;
  }
  health_cv.notify_all();
  health_thread.join();
  health->SetServingStatus(false);
  manager.Shutdown();  // the watches end now, each with a final event
  // In-flight calls get a moment to end (a packet being committed is acknowledged); then they are cancelled,
  // and a station resumes from its last acknowledgement.
  rpc_server->Shutdown(std::chrono::system_clock::now() + std::chrono::milliseconds(1500));
  http.Stop();
  http_thread.join();
  spdlog::info("stopped");
  return 0;
}
