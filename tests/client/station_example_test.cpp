// client/examples/station.py, the Python station, against a live server.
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

TEST(StationExample, ThePythonStationExampleStreamsASession) {
  // client/examples/station.py with Debian's python3-grpcio and python3-protobuf (installed by
  // install-deps.sh).
  ServerProcess server({.db = (TestTempDir() / "python.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 13, "UNIT-PY");
  const std::string file = (TestTempDir() / "python.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  // The offline solve of the file as written (the file's deg/arcsec are what the script reads).
  auto written = format::ReadSessionFile(file);
  ASSERT_TRUE(written.ok());
  auto cal = IncrementalCalibration::Create(written->device);
  ASSERT_TRUE(ReplaySession(written->epochs, written->imu, *cal).ok());
  const auto offline = cal->Solve();
  ASSERT_TRUE(offline.ok());
  const std::string out_path = (TestTempDir() / "python.out").string();
  // The first address answers nobody (issue 15's --server A,B): the script goes on to the next.
  const std::string nobody = "127.0.0.1:" + std::to_string(FreeLoopbackPort());
  const std::string cmd = std::string("/usr/bin/python3 ") + ASTROCAL_SOURCE_DIR +
                          "/client/examples/station.py --stubs " + ASTROCAL_PY_STUBS +
                          " --connect-timeout-s 2 --server " + nobody + "," + server.grpc_address() + " " +
                          file + " >" + out_path + " 2>&1 </dev/null";
  const int status = std::system(cmd.c_str());
  std::ifstream in(out_path);
  const std::string out((std::istreambuf_iterator<char>(in)), {});
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << out;
  EXPECT_NE(out.find("cannot reach the server at " + nobody), std::string::npos) << out;
  EXPECT_NE(out.find("connected to " + server.grpc_address()), std::string::npos) << out;
  const std::string json = out.substr(out.find('{'));
  EXPECT_LT((BetaRadOf(json) - offline->estimate.beta_rad).cwiseAbs().maxCoeff(), 1e-12);
}

}  // namespace
}  // namespace astrocal::testing
