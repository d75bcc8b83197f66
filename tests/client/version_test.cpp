// Versions that say what was built (issue 27): `--version` of both programs names the version, the git commit
// of the sources (and "dirty" when the tracked files differ from it) and the build date; a stored
// calibration's estimator_version is the server's line.
#include "astrocal/core/version.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>

#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"

// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

// The first line a command prints on its standard output.
std::string FirstLine(const std::string& command) {
  std::string out;
  if (FILE* p = popen((command + " 2>/dev/null").c_str(), "r")) {
    char buf[512];
    if (fgets(buf, sizeof buf, p)) out = buf;
    pclose(p);
  }
  while (!out.empty() && (out.back() == '\n' || out.back() == '\r')) out.pop_back();
  return out;
}

TEST(Version, BothProgramsNameTheCommitAndTheDateAndTheStoredCalibrationCarriesThem) {
  const std::string source = ASTROCAL_SOURCE_DIR;
  const std::string commit = FirstLine("git -C " + source + " rev-parse --short=12 HEAD");
  const std::string changes = FirstLine("git -C " + source + " status --porcelain --untracked-files=no");
  const std::regex line(
      R"(^(astrocal|astrocal-server) (\d+\.\d+\.\d+) \(commit ([0-9a-f]{12,}|unknown)(, dirty)?, )"
      R"(built (\d{4}-\d{2}-\d{2})\)$)");
  std::string server_line;
  for (const std::string& program : {std::string(ASTROCAL_CLI), std::string(ASTROCAL_SERVER)}) {
    const std::string shown = FirstLine(program + " --version");
    SCOPED_TRACE(shown);
    std::smatch m;
    ASSERT_TRUE(std::regex_match(shown, m, line));
    EXPECT_EQ(m[2].str(), kVersion);
    if (!commit.empty()) {  // built from this git checkout
      // A commit of this repository, HEAD or one before it (a build not redone since a later commit).
      const std::string named = m[3].str();
      EXPECT_EQ(FirstLine("git -C " + source + " merge-base --is-ancestor " + named + " HEAD && echo yes"),
                "yes")
          << named << " is not HEAD (" << commit << ") nor one of its ancestors";
      // Of HEAD itself from a clean checkout (CI's build): not dirty.
      if (named == commit && changes.empty()) {
        EXPECT_FALSE(m[4].matched) << "a clean checkout is not dirty";
      }
    }
    if (program == ASTROCAL_SERVER) server_line = shown;
  }
  EXPECT_EQ(server_line.substr(std::string("astrocal-server ").size()),
            FirstLine(std::string(ASTROCAL_CLI) + " --version").substr(std::string("astrocal ").size()))
      << "the two programs of one build say the same";

  // The stored calibration's estimator_version is the server's --version line (as "astrocal …").
  ServerProcess server({.db = (TestTempDir() / "version.db").string()});
  ASSERT_TRUE(server.ok()) << server.Log();
  const Station s = MakeStation(sim::Scenario::kShort, 61, "UNIT-VERSION");
  auto stub = server.Stub();
  const std::string id = OpenId(*stub, OpenRequest(s, "version"));
  ASSERT_FALSE(id.empty());
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  httplib::Client http("127.0.0.1", server.http_port());
  auto res = http.Get("/v1/calibrations/UNIT-VERSION");
  ASSERT_TRUE(res && res->status == 200);
  const nlohmann::json doc = nlohmann::json::parse(res->body);
  EXPECT_EQ(doc.value("estimator_version", ""),
            "astrocal " + server_line.substr(std::string("astrocal-server ").size()));
}

}  // namespace
}  // namespace astrocal::testing
