// GET /metrics (issue 26): every request answered with an error is counted by its gRPC status and transport
// where the answer leaves (a NOT_FOUND, a refused open, a route that does not exist, over gRPC and REST
// alike); what was built (astrocal_build_info, the same commit as --version); the process's own series
// (process_*), checked against what /proc says of the server's process.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <sstream>
#include <string>

#include "astrocal/core/version.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

// The value of the series whose line starts with `series` (name and labels, as the text format writes them),
// or -1 when there is none.
double Series(const std::string& text, const std::string& series) {
  std::istringstream lines(text);
  for (std::string line; std::getline(lines, line);)
    if (line.rfind(series + " ", 0) == 0) return std::stod(line.substr(series.size() + 1));
  return -1.0;
}

double Errors(const std::string& text, const std::string& code, const std::string& transport) {
  const double n =
      Series(text, "astrocal_errors_total{code=\"" + code + "\",transport=\"" + transport + "\"}");
  return n < 0 ? 0.0 : n;
}

TEST(Metrics, EveryErrorAnswerIsCountedByItsCodeAndTransport) {
  ServerProcess server({.db = (TestTempDir() / "metrics.db").string()});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(30, 0);
  auto stub = server.Stub();
  const Station s = MakeStation(sim::Scenario::kShort, 3, "UNIT-METRICS", 5000);

  // REST: a calibration nobody has, a route that does not exist, an open with a header that is wrong.
  EXPECT_EQ(http.Get("/v1/calibrations/NOBODY")->status, 404);
  EXPECT_EQ(http.Get("/v1/no-such-route")->status, 404);
  v1::OpenSessionRequest bad = OpenRequest(s, "metrics-bad");
  bad.mutable_header()->mutable_site()->set_latitude_rad(2.5);
  auto res = http.Post("/v1/sessions", ProtoJson(bad), "application/json");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400) << res->body;
  // gRPC: the same calibration, twice the same wrong open.
  v1::Calibration none;
  EXPECT_EQ(GetCalibration(*stub, "NOBODY", 0, &none).error_code(), grpc::StatusCode::NOT_FOUND);
  for (int i = 0; i < 2; ++i) {
    grpc::ClientContext ctx;
    v1::OpenSessionResponse out;
    EXPECT_EQ(stub->OpenSession(&ctx, bad, &out).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  }
  // A good open and its progress are not errors.
  const std::string id = OpenId(*stub, OpenRequest(s, "metrics-good"));
  ASSERT_FALSE(id.empty());
  EXPECT_EQ(http.Get("/v1/sessions/" + id)->status, 200);

  res = http.Get("/metrics");
  ASSERT_TRUE(res && res->status == 200);
  const std::string& m = res->body;
  EXPECT_EQ(Errors(m, "NOT_FOUND", "rest"), 2.0) << m;
  EXPECT_EQ(Errors(m, "INVALID_ARGUMENT", "rest"), 1.0) << m;
  EXPECT_EQ(Errors(m, "NOT_FOUND", "grpc"), 1.0) << m;
  EXPECT_EQ(Errors(m, "INVALID_ARGUMENT", "grpc"), 2.0) << m;
  EXPECT_EQ(m.find("code=\"OK\""), std::string::npos) << m;

  // What was built: the version and the commit that --version prints.
  std::string version;
  {
    FILE* p = popen((std::string(ASTROCAL_SERVER) + " --version").c_str(), "r");
    ASSERT_NE(p, nullptr);
    char buf[512];
    while (fgets(buf, sizeof buf, p) != nullptr) version += buf;
    ASSERT_EQ(pclose(p), 0) << version;
  }
  const size_t commit_at = version.find("(commit ");
  ASSERT_NE(commit_at, std::string::npos) << version;
  const std::string commit =
      version.substr(commit_at + 8, version.find_first_of(",)", commit_at) - commit_at - 8);
  const std::string info =
      "astrocal_build_info{version=\"" + std::string(kVersion) + "\",commit=\"" + commit + "\"";
  EXPECT_NE(m.find(info), std::string::npos) << info << "\n" << m;

  // The process: its resident memory as /proc/PID/statm has it (within what a read between them can change),
  // its start within the test's minute, its descriptors and threads.
  std::ifstream statm("/proc/" + std::to_string(server.pid()) + "/statm");
  double pages_total = 0, pages_resident = 0;
  statm >> pages_total >> pages_resident;
  const double rss_bytes = pages_resident * static_cast<double>(sysconf(_SC_PAGESIZE));
  const double reported_rss = Series(m, "process_resident_memory_bytes");
  EXPECT_GT(reported_rss, 1e6) << m;
  EXPECT_NEAR(reported_rss / rss_bytes, 1.0, 0.25) << reported_rss << " against " << rss_bytes;
  EXPECT_GT(Series(m, "process_virtual_memory_bytes"), reported_rss);
  const double now_s =
      std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  const double started_s = Series(m, "process_start_time_seconds");
  EXPECT_GT(started_s, now_s - 600.0) << m;
  EXPECT_LT(started_s, now_s + 2.0) << m;
  EXPECT_GT(Series(m, "process_cpu_seconds_total"), 0.0) << m;
  EXPECT_GE(Series(m, "process_open_fds"), 3.0) << m;
  EXPECT_GE(Series(m, "process_max_fds"), Series(m, "process_open_fds")) << m;
  EXPECT_GE(Series(m, "process_threads"), 2.0) << m;
}

}  // namespace
}  // namespace astrocal::testing
