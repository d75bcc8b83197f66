// `astrocal simulate --scenario adaptive --server` (issue 16): the simulated station streams live to a real
// astrocal-server, follows the plan in the server's progress turn by turn, finishes when the server says
// `enough`, and the stored calibration meets the target; offline, the same command follows the planner in
// process and writes the session with the stand.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <thread>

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
  ServerProcess server({.db = (TestTempDir() / "adaptive-cli.db").string()});
  ASSERT_TRUE(server.ok());
  const std::string file = (TestTempDir() / "adaptive-live.jsonl").string();
  std::string out;
  ASSERT_EQ(RunCli("simulate --scenario adaptive --seed 41 --serial UNIT-LIVE --target-sigma-arcsec " +
                       target + " --server " + server.grpc_address() + " -o " + file,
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
                       target + " -o " + offline,
                   &out),
            0)
      << out;
  const Result<format::SessionFile> g = format::ReadSessionFile(offline);
  ASSERT_TRUE(g.ok());
  EXPECT_NEAR(static_cast<double>(g->epochs.size()), static_cast<double>(f->epochs.size()), 4.0);

  // The written session streamed again by `astrocal stream` (its header has the stand, no target: the gain
  // alone stops it), watched piped: the watcher's lines carry the plan.
  Station read_back{*f, {}, Vector3d::Zero()};
  read_back.file.device.serial = f->device.serial;
  auto stub = server.Stub();
  OpenId(*stub, OpenRequest(read_back, cli::DefaultSessionKey(*f)));
  std::string watched;
  std::thread watcher([&] {
    RunCli("watch --serial UNIT-LIVE --server " + server.grpc_address(), &watched, "timeout 600 ");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  // Under a sanitizer the planner on the solve pool is ≈ 10 times slower: the stream is slower too (≈ 27 s).
  const std::string rate = FullOrUnderSanitizer<std::string>(" --rate 200", " --rate 20");
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + rate, &out), 0) << out;
  watcher.join();
  // The plan is the live estimate's (issue 24): made on the solve pool after new data, so the stream runs at
  // 200x real time (≈ 2.7 s), not as fast as it can: a stream of 0.3 s may be finished and CALIBRATED before
  // the pool's first estimate is published (then there is no plan to show); the lines carry whichever it
  // says.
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
