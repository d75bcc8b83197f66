#include "postgres_cluster.h"

#include <fmt/format.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <pqxx/pqxx>

#include "server_process.h"

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

// The newest /usr/lib/postgresql/<version>/bin with initdb.
fs::path PostgresBin() {
  fs::path best;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator("/usr/lib/postgresql", ec))
    if (fs::exists(e.path() / "bin" / "initdb") && e.path().filename() > best.parent_path().filename())
      best = e.path() / "bin";
  return best;
}

class Cluster {
 public:
  static Cluster* Get(std::string* error) {
    static std::once_flag once;
    static std::unique_ptr<Cluster> cluster;
    static std::string why;
    std::call_once(once, [] {
      auto c = std::unique_ptr<Cluster>(new Cluster);
      if (c->Start(&why)) cluster = std::move(c);
    });
    if (!cluster) *error = why;
    return cluster.get();
  }
  ~Cluster() {
    if (started_) Run(fmt::format("{}/pg_ctl -D {}/data -m immediate stop", bin_.string(), dir_.string()));
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string Url(const std::string& db) const {
    return fmt::format("postgresql://astrocal@127.0.0.1:{}/{}", port_, db);
  }

 private:
  // A command as the cluster's user, its output to the cluster's log; whether it succeeded.
  int Run(const std::string& command) const {
    const std::string as = ::geteuid() == 0 ? "runuser -u nobody -- " : "";
    return std::system((as + command + " >>" + (dir_ / "setup.log").string() + " 2>&1").c_str());
  }
  bool Start(std::string* error) {
    bin_ = PostgresBin();
    if (bin_.empty()) {
      *error =
          "PostgreSQL is not installed (/usr/lib/postgresql/*/bin/initdb): deploy/install-deps.sh installs "
          "it";
      return false;
    }
    char tmpl[] = "/tmp/astrocal-pg-XXXXXX";
    if (::mkdtemp(tmpl) == nullptr) {
      *error = "cannot make a folder under /tmp";
      return false;
    }
    dir_ = tmpl;
    if (::geteuid() == 0 && std::system(("chown nobody: " + dir_.string()).c_str()) != 0) {
      *error = "cannot give " + dir_.string() + " to the user nobody";
      return false;
    }
    port_ = FreeLoopbackPort();
    const std::string log = (dir_ / "setup.log").string();
    if (Run(fmt::format("{}/initdb -D {}/data -U astrocal -A trust -E UTF8 --no-sync", bin_.string(),
                        dir_.string())) != 0) {
      *error = "initdb failed: see " + log;
      return false;
    }
    // fsync off: a test cluster, thrown away; the server's own durability is SQLite's and PostgreSQL's.
    if (Run(fmt::format(
            "{}/pg_ctl -D {}/data -l {}/server.log -w -t 60 -o \"-p {} -c listen_addresses=127.0.0.1 "
            "-k {} -c fsync=off -c max_connections=200\" start",
            bin_.string(), dir_.string(), dir_.string(), port_, dir_.string())) != 0) {
      *error = "pg_ctl start failed: see " + log + " and " + (dir_ / "server.log").string();
      return false;
    }
    started_ = true;
    return true;
  }

  fs::path bin_, dir_;
  int port_ = 0;
  bool started_ = false;
};

}  // namespace

std::string FreshPostgresDatabase(const std::string& name, std::string* error) {
  Cluster* cluster = Cluster::Get(error);
  if (cluster == nullptr) return {};
  try {
    pqxx::connection admin(cluster->Url("postgres"));
    pqxx::nontransaction n(admin);
    n.exec("DROP DATABASE IF EXISTS " + n.quote_name(name) + " WITH (FORCE)");
    n.exec("CREATE DATABASE " + n.quote_name(name));
  } catch (const std::exception& e) {
    *error = std::string("cannot create the database ") + name + ": " + e.what();
    return {};
  }
  return cluster->Url(name);
}

}  // namespace astrocal::testing
