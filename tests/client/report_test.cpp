// astrocal report: the paper's figures from a stored calibration and from a file, rendered in Chromium.
#include <arpa/inet.h>
#include <fcntl.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/calibration.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "server_process.h"
#include "service_client.h"
#include "session_key.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

TEST(Report, TheReportHasThePapersFiguresAndRendersInChromium) {
  ServerProcess server({.db = (TestTempDir() / "report.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 14, "UNIT-REPORT");
  const std::string file = (TestTempDir() / "report.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address(), &out), 0) << out;
  const std::string html = (TestTempDir() / "report.html").string();
  ASSERT_EQ(RunCli("report UNIT-REPORT --server " + server.grpc_address() + " -o " + html, &out), 0) << out;
  const std::string offline_html = (TestTempDir() / "report_offline.html").string();
  ASSERT_EQ(RunCli("report " + file + " -o " + offline_html, &out), 0) << out;
  std::ifstream in(html);
  const std::string page((std::istreambuf_iterator<char>(in)), {});
  // Self-contained: nothing loaded from elsewhere.
  EXPECT_EQ(page.find("src="), std::string::npos);
  EXPECT_EQ(page.find("href="), std::string::npos);
  // The four figures of the paper (Fig. 3 as one figure per axis), each with data drawn.
  for (const char* id : {"fig1b", "fig2a", "fig2b", "fig3x", "fig3y", "fig3z"}) {
    const size_t at = page.find(std::string("<svg id=\"") + id + "\"");
    ASSERT_NE(at, std::string::npos) << id;
    const std::string figure = page.substr(at, page.find("</svg>", at) - at);
    size_t data = 0;
    for (size_t p = figure.find("class=\"datum\""); p != std::string::npos;
         p = figure.find("class=\"datum\"", p + 1))
      ++data;
    EXPECT_GE(data, std::string(id) == "fig3x" || std::string(id) == "fig3y" || std::string(id) == "fig3z"
                        ? 1u
                        : 50u)
        << id;
  }
  EXPECT_NE(page.find("UNIT-REPORT"), std::string::npos);
  // Headless Chromium renders it (Debian's chromium, installed by deploy/install-deps.sh).
  if (access("/usr/bin/chromium", X_OK) != 0)
    GTEST_SKIP() << "chromium is not installed: run deploy/install-deps.sh";
  const std::string png = (TestTempDir() / "report.png").string();
  const std::string cmd =
      "timeout 120 /usr/bin/chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run "
      "--disable-background-networking --disable-component-update --disable-sync --user-data-dir=" +
      (TestTempDir() / "chromium").string() + " --window-size=900,2600 --screenshot=" + png + " file://" +
      html + " >/dev/null 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  ASSERT_TRUE(fs::exists(png));
  EXPECT_GT(fs::file_size(png), 50000u);  // a blank page of that size is a few kB
  const std::string dom = (TestTempDir() / "dom.html").string();
  const std::string dump =
      "timeout 120 /usr/bin/chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run "
      "--disable-background-networking --disable-component-update --disable-sync --user-data-dir=" +
      (TestTempDir() / "chromium2").string() + " --dump-dom file://" + html + " >" + dom + " 2>/dev/null";
  ASSERT_EQ(std::system(dump.c_str()), 0);
  std::ifstream din(dom);
  const std::string rendered((std::istreambuf_iterator<char>(din)), {});
  for (const char* id : {"fig1b", "fig2a", "fig2b", "fig3x"})
    EXPECT_NE(rendered.find(std::string("id=\"") + id + "\""), std::string::npos) << id;
}

}  // namespace
}  // namespace astrocal::testing
