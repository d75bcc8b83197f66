// A station resumes: after a dropped stream, and after the server was killed.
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
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

TEST(Resume, ADroppedStreamResumesFromTheLastAck) {
  ServerProcess server({.db = (TestTempDir() / "resume.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 3, "UNIT-RESUME");
  auto stub = server.Stub();
  const v1::OpenSessionRequest open = OpenRequest(s, "resume-1");
  const std::string id = OpenId(*stub, open);
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, 100, &acked).ok());
  ASSERT_EQ(acked, 100);
  // The station reconnects: same key, same session, resume after 100; repeats of 99 and 100 change nothing.
  v1::OpenSessionResponse again;
  EXPECT_EQ(OpenId(*stub, open, &again), id);
  EXPECT_FALSE(again.created());
  EXPECT_EQ(again.last_acknowledged_sequence(), 100);
  const v1::Progress before = GetProgress(*stub, id);
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 98, 100, &acked).ok());
  EXPECT_EQ(acked, 100);
  EXPECT_EQ(GetProgress(*stub, id).samples(), before.samples());
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 100, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  EXPECT_LT((BetaRadOf(cal.calibration_json()) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
  // A retried finish answers with the same calibration.
  v1::Calibration retried;
  ASSERT_TRUE(Finish(*stub, id, &retried).ok());
  EXPECT_EQ(retried.version(), cal.version());
}

TEST(Resume, AKilledServerRestartsWithoutLosingAcknowledgedData) {
  const std::string db = (TestTempDir() / "kill.db").string();
  const Station s = MakeStation(sim::Scenario::kPaper, 4, "UNIT-KILL");
  std::string id;
  int64_t acked = 0, samples_acked = 0;
  {
    ServerProcess server({.db = db});
    ASSERT_TRUE(server.ok());
    auto stub = server.Stub();
    id = OpenId(*stub, OpenRequest(s, "kill-1"));
    ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, 120, &acked).ok());
    samples_acked = GetProgress(*stub, id).samples();
    server.Stop(SIGKILL);  // no chance to flush anything
  }
  ServerProcess server({.db = db});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  v1::OpenSessionResponse reopened;
  EXPECT_EQ(OpenId(*stub, OpenRequest(s, "kill-1"), &reopened), id);
  EXPECT_EQ(reopened.last_acknowledged_sequence(), acked);
  EXPECT_EQ(GetProgress(*stub, id).samples(), samples_acked);
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, static_cast<size_t>(acked), s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  EXPECT_LT((BetaRadOf(cal.calibration_json()) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
}

}  // namespace
}  // namespace astrocal::testing
