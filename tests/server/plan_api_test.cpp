// The planner through the service (issue 16, SPEC §16): a session whose header describes its stand and whose
// epochs carry the stand's angles gets Progress.plan over REST (the keys of the proto), with the target of
// its OpenSession; at the end of an adaptive session the server's plan says `enough` as the in-process
// planner did; a session without a stand has no plan; a malformed target is refused with the field named.
#include <gtest/gtest.h>

#include <chrono>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/packets.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/adaptive.h"
#include "astrocal/sim/catalog.h"
#include "sanitizer.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

using nlohmann::json;
using so3::kArcsecToRad;

// Opens with the target and sends the first `packets` packets; the session id.
std::string OpenAndSend(httplib::Client& http, const Station& s, const std::string& key, size_t packets,
                        const std::vector<double>& target_arcsec) {
  v1::OpenSessionRequest open = OpenRequest(s, key);
  for (double t : target_arcsec) open.add_target_sigma_arcsec(t);
  auto res = http.Post("/v1/sessions", ProtoJson(open), "application/json");
  EXPECT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
  if (!res || res->status != 200) return "";
  const std::string id = json::parse(res->body)["session_id"];
  for (size_t i = 0; i < packets && i < s.packets.size(); ++i) {
    v1::IngestRequest p = s.packets[i];
    p.set_session_id(id);
    res = http.Post("/v1/sessions/" + id + ":ingest", ProtoJson(p), "application/json");
    EXPECT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
  }
  return id;
}

// The session's progress once its plan is made after `epoch_n` (the refresh runs at the end of a burst).
json PlanAfter(httplib::Client& http, const std::string& id, int64_t epoch_n) {
  json p;
  for (int i = 0; i < 1200; ++i) {  // a guard of 60 s (a sanitizer build on a loaded machine), not a time
    auto res = http.Get("/v1/sessions/" + id);
    if (res && res->status == 200) {
      p = json::parse(res->body);
      if (p.contains("plan") && p["plan"].value("epoch_n", std::string("0")) == std::to_string(epoch_n))
        return p;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ADD_FAILURE() << "no plan after epoch " << epoch_n << ": " << p.dump();
  return p;
}

TEST(PlanApi, TheServerPlansTheNextHoldAndSaysEnoughAtTheTarget) {
  // An adaptive session of the simulator, as a station would have streamed it.
  sim::SimulationOptions o;
  o.seed = 31;
  o.serial = "UNIT-ADAPTIVE";
  o.imu.period_s = FullOrUnderSanitizer(0.005, 0.02);  // ROBUSTNESS.md: a 50 Hz IMU under a sanitizer
  sim::AdaptiveOptions a;
  // Under a sanitizer (the planner ≈ 10 times slower) a looser target: five plans of nine, the fourth still a
  // turn.
  const std::vector<double> target =
      FullOrUnderSanitizer<std::vector<double>>({3.11, 3.12, 2.84}, {3.75, 3.3, 2.9});
  a.planner.target_sigma_rad = Vector3d(target[0], target[1], target[2]) * kArcsecToRad;
  const Result<sim::AdaptiveSession> adaptive = sim::SimulateAdaptive(o, a, sim::BuiltInSky());
  ASSERT_TRUE(adaptive.ok()) << adaptive.status().message();
  ASSERT_TRUE(adaptive->stopped_by_planner);
  o.scenario = sim::Scenario::kAdaptive;
  Station s{format::ToSessionFile(adaptive->session, o), {}, Vector3d::Zero()};
  // One packet per epoch's interval, so that a prefix of the packets ends with an epoch closed.
  s.packets = adapter::BuildPackets(s.file.device, s.file.epochs, s.file.imu, 2000);

  ServerProcess server({.db = (TestTempDir() / "plan.db").string()});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(60, 0);

  const std::string id = OpenAndSend(http, s, "adaptive", s.packets.size(), target);
  ASSERT_FALSE(id.empty());
  const json end = PlanAfter(http, id, s.file.epochs.back().n);
  const json& plan = end["plan"];
  EXPECT_TRUE(plan.value("enough", false)) << plan.dump();
  EXPECT_NE(plan.value("reason", "").find("at or below the target"), std::string::npos) << plan.dump();
  ASSERT_EQ(plan["target_sigma_arcsec"].size(), 3u);
  EXPECT_DOUBLE_EQ(plan["target_sigma_arcsec"][2].get<double>(), target[2]);
  // The server's σ now (at its live estimate) against the in-process planner's last (at the hand-eye start).
  const HoldPlan& last = adaptive->steps.back().plan;
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(plan["sigma_total_arcsec"][i].get<double>() / (last.sigma_total_rad[i] / kArcsecToRad), 1.0,
                0.02)
        << i;

  // Midway (after the packets of the fourth plan's epoch), the plan is a turn within the stand's limits.
  size_t mid_packets = 0;
  int64_t mid_n = 0;
  for (size_t i = 0; i < s.packets.size(); ++i)
    for (const v1::Epoch& e : s.packets[i].epochs())
      if (e.t_s() <= adaptive->steps[3].t_s + 1e-9) {
        mid_packets = i + 2;  // and the next packet, whose samples close its interval
        mid_n = e.n();
      }
  const std::string mid = OpenAndSend(http, s, "adaptive-midway", mid_packets, target);
  const json mid_progress = PlanAfter(http, mid, mid_n);
  const json& mid_plan = mid_progress["plan"];
  EXPECT_FALSE(mid_plan.value("enough", true)) << mid_plan.dump();
  EXPECT_GE(mid_plan.value("hold_epochs", 0), 2);
  EXPECT_LE(std::abs(mid_plan.value("next_tilt_deg", 0.0)), 45.0 + 1e-9);
  ASSERT_EQ(mid_plan["predicted_sigma_total_arcsec"].size(), 3u);
  EXPECT_FALSE(mid_plan.value("reason", "").empty());
  // The same advice as the in-process planner gave at that epoch.
  EXPECT_NEAR(mid_plan.value("next_tilt_deg", 0.0), adaptive->steps[3].plan.next_tilt_rad / so3::kDegToRad,
              1e-6);
  EXPECT_NEAR(mid_plan.value("next_azimuth_deg", 0.0),
              adaptive->steps[3].plan.next_azimuth_rad / so3::kDegToRad, 1e-6);

  // A header without a stand: no plan. A target of two numbers: refused, the field named.
  const Station plain = MakeStation(sim::Scenario::kShort, 32, "UNIT-PLAIN", 50000);
  const std::string plain_id = OpenAndSend(http, plain, "plain", plain.packets.size(), {});
  auto res = http.Get("/v1/sessions/" + plain_id);
  ASSERT_TRUE(res && res->status == 200);
  EXPECT_FALSE(json::parse(res->body).contains("plan")) << res->body;  // an unset message is left out
  v1::OpenSessionRequest bad = OpenRequest(plain, "bad-target");
  bad.add_target_sigma_arcsec(3.0);
  bad.add_target_sigma_arcsec(3.0);
  res = http.Post("/v1/sessions", ProtoJson(bad), "application/json");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400) << res->body;
  EXPECT_NE(res->body.find("target_sigma_arcsec"), std::string::npos) << res->body;
}

}  // namespace
}  // namespace astrocal::testing
