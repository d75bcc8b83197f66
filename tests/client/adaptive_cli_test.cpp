// `astrocal simulate --scenario adaptive --server` (issue 16): the simulated station streams live to a real
// astrocal-server, follows the plan in the server's progress turn by turn, finishes when the server says
// `enough`, and the stored calibration meets the target; offline, the same command follows the planner in
// process and writes the session with the stand.
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/packets.h"
#include "astrocal/format/session_file.h"
#include "sanitizer.h"
#include "server_process.h"
#include "service_client.h"
#include "session_key.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

using nlohmann::json;

TEST(AdaptiveCli, TheStationFollowsTheServersPlanAndFinishesAtTheTarget) {
  // Under a sanitizer the planner is ≈ 10 times slower: a looser target stops after five plans of nine.
  const std::string target = FullOrUnderSanitizer<std::string>("3.2", "3.8");
  // And a 50 Hz IMU there (a quarter of the samples: the same holds, plans and σ; ROBUSTNESS.md).
  const std::string imu_rate = FullOrUnderSanitizer<std::string>("", " --imu-rate-hz 50");
  ServerProcess server({.db = (TestTempDir() / "adaptive-cli.db").string()});
  ASSERT_TRUE(server.ok());
  const std::string file = (TestTempDir() / "adaptive-live.jsonl").string();
  std::string out;
  ASSERT_EQ(RunCli("simulate --scenario adaptive --seed 41 --serial UNIT-LIVE --target-sigma-arcsec " +
                       target + imu_rate + " --server " + server.grpc_address() + " -o " + file,
                   &out, "timeout 600 "),
            0)
      << out;
  EXPECT_NE(out.find("streaming to session"), std::string::npos) << out;
  EXPECT_NE(out.find("stored UNIT-LIVE version 1"), std::string::npos) << out;
  EXPECT_NE(out.find("at or below the target"), std::string::npos) << out;

  // The stored calibration meets the target on every angle.
  httplib::Client http("127.0.0.1", server.http_port());
  auto res = http.Get("/v1/calibrations/UNIT-LIVE");
  ASSERT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
  const json doc = json::parse(res->body);
  ASSERT_EQ(doc["sigma_beta_total_arcsec"].size(), 3u) << doc.dump();
  for (int i = 0; i < 3; ++i)
    EXPECT_LE(doc["sigma_beta_total_arcsec"][i].get<double>(), std::stod(target)) << i;

  // What was streamed is the file written: every epoch with the stand's angles, the stand in the header.
  const Result<format::SessionFile> f = format::ReadSessionFile(file);
  ASSERT_TRUE(f.ok()) << f.status().message();
  ASSERT_TRUE(f->device.stand.has_value());
  for (const EpochMeasurement& e : f->epochs) EXPECT_TRUE(e.stand_rad.has_value()) << e.n;
  res = http.Get("/v1/sessions");
  ASSERT_TRUE(res && res->status == 200);
  const json sessions = json::parse(res->body)["sessions"];
  ASSERT_EQ(sessions.size(), 1u) << sessions.dump();
  EXPECT_EQ(sessions[0]["epochs"].get<std::string>(), std::to_string(f->epochs.size())) << sessions.dump();

  // Offline, the same command plans in process; the files have the same epochs as long as both plans agree.
  const std::string offline = (TestTempDir() / "adaptive-offline.jsonl").string();
  ASSERT_EQ(RunCli("simulate --scenario adaptive --seed 41 --serial UNIT-LIVE --target-sigma-arcsec " +
                       target + imu_rate + " -o " + offline,
                   &out),
            0)
      << out;
  const Result<format::SessionFile> g = format::ReadSessionFile(offline);
  ASSERT_TRUE(g.ok());
  EXPECT_NEAR(static_cast<double>(g->epochs.size()), static_cast<double>(f->epochs.size()), 4.0);

  // The written session streamed again (its header has the stand, no target: the gain alone stops it) while
  // `astrocal watch` follows it piped: the watcher's lines carry the plan. The plan is the live estimate's
  // (issue 24), made on the solve pool after new data, so it is published some time after the packets that
  // brought the data (seconds on a loaded machine): the test sends half the packets, waits until the watcher
  // has printed a plan, then sends the rest and finishes, so that nothing it checks depends on who is faster.
  const std::vector<v1::IngestRequest> packets =
      adapter::BuildPackets(f->device, f->epochs, f->imu, /*samples_per_packet=*/2000);
  ASSERT_GE(packets.size(), 4u);
  Station read_back{*f, packets, Vector3d::Zero()};
  auto stub = server.Stub();
  const std::string id = OpenId(*stub, OpenRequest(read_back, cli::DefaultSessionKey(*f)));
  const std::string lines = (TestTempDir() / "adaptive-watch.txt").string();
  // The watcher's lines in a file as it prints them (it flushes each line), read while it runs.
  std::thread watcher([&] {
    (void)std::system(("timeout 600 " + std::string(ASTROCAL_CLI) + " watch --serial UNIT-LIVE --server " +
                       server.grpc_address() + " >" + lines + " 2>&1 </dev/null")
                          .c_str());
  });
  // On a failed assertion below, the session is cancelled (so that the watch ends) and the watcher joined.
  struct JoinWatcher {
    std::function<void()> stop;
    std::thread& t;
    ~JoinWatcher() {
      if (t.joinable()) {
        stop();
        t.join();
      }
    }
  } join_watcher{[&] {
                   grpc::ClientContext ctx;
                   ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
                   v1::CancelSessionRequest req;
                   req.set_session_id(id);
                   req.set_reason("the test failed");
                   v1::Progress p;
                   (void)stub->CancelSession(&ctx, req, &p);
                 },
                 watcher};
  const auto read_lines = [&] {
    std::ifstream in(lines);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  const auto printed = [&](const std::string& what) { return read_lines().find(what) != std::string::npos; };
  int64_t acked = 0;
  const size_t half = packets.size() / 2;
  ASSERT_TRUE(SendPackets(*stub, id, packets, 0, half, &acked).ok());
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(300);
  while (!printed(" next_azimuth_deg=") && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_TRUE(printed(" next_azimuth_deg="))
      << "the watcher printed no plan within 300 s of half the packets";
  ASSERT_TRUE(SendPackets(*stub, id, packets, half, packets.size(), &acked).ok());
  v1::Calibration calibrated;
  ASSERT_TRUE(Finish(*stub, id, &calibrated).ok());
  watcher.join();
  const std::string watched = read_lines();
  const std::string tail = watched.substr(watched.size() > 3000 ? watched.size() - 3000 : 0);
  EXPECT_NE(watched.find(" next_azimuth_deg="), std::string::npos) << tail;
  EXPECT_NE(watched.find("plan_enough="), std::string::npos) << tail;
  EXPECT_NE(watched.find("state=CALIBRATED"), std::string::npos) << watched.substr(0, 3000);

  // A target of two numbers is refused before anything is simulated.
  EXPECT_EQ(RunCli("simulate --scenario adaptive --target-sigma-arcsec 3 3 -o " + offline, &out), 3) << out;
  EXPECT_NE(out.find("one number or three"), std::string::npos) << out;
}

}  // namespace
}  // namespace astrocal::testing
