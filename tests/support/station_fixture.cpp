#include "station_fixture.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "service_client.h"

namespace astrocal::testing {

Station MakeStation(sim::Scenario scenario, uint64_t seed, const std::string& serial, int samples_per_packet,
                    double camera_error_scale, double gyro_misalignment_scale,
                    double sigma_misalignment_rad) {
  sim::SimulationOptions o;
  o.scenario = scenario;
  o.true_error_scale.camera_alpha = camera_error_scale;
  o.true_error_scale.gyro_misalignment = gyro_misalignment_scale;
  if (!std::isnan(sigma_misalignment_rad)) o.imu.sigma_misalignment_rad = sigma_misalignment_rad;
  o.seed = seed;
  o.serial = serial;
  auto station = sim::Station::Create(o);
  auto simulated = station->Simulate(sim::BuiltInSky());
  Station s{format::ToSessionFile(*simulated, o), {}, Vector3d::Zero()};
  s.packets = adapter::BuildPackets(s.file.device, s.file.epochs, s.file.imu, samples_per_packet);
  auto cal = IncrementalCalibration::Create(s.file.device);
  EXPECT_TRUE(ReplaySession(s.file.epochs, s.file.imu, *cal).ok());
  if (auto r = cal->Solve(); r.ok()) s.offline_beta_rad = r->estimate.beta_rad;
  return s;
}

v1::OpenSessionRequest OpenRequest(const Station& s, const std::string& key) {
  v1::OpenSessionRequest r;
  *r.mutable_header() = adapter::ToProto(s.file.device);
  r.set_session_key(key);
  return r;
}

std::string OpenId(v1::CalibrationService::Stub& stub, const v1::OpenSessionRequest& req,
                   v1::OpenSessionResponse* out) {
  v1::OpenSessionResponse r;
  const grpc::Status st = OpenSession(stub, req, &r);
  EXPECT_TRUE(st.ok()) << st.error_message();
  if (out) *out = r;
  return r.session_id();
}

grpc::Status SendOne(v1::CalibrationService::Stub& stub, v1::IngestRequest p, const std::string& id) {
  p.set_session_id(id);
  int64_t acked = 0;
  return SendPackets(stub, id, {p}, 0, 1, &acked);
}

Vector3d BetaRadOf(const std::string& document) {
  const auto j = nlohmann::json::parse(document);
  return Vector3d(j["beta_rad"][0], j["beta_rad"][1], j["beta_rad"][2]);
}

v1::Progress GetProgress(v1::CalibrationService::Stub& stub, const std::string& id) {
  grpc::ClientContext ctx;
  v1::GetSessionRequest req;
  req.set_session_id(id);
  v1::Progress p;
  EXPECT_TRUE(stub.GetSession(&ctx, req, &p).ok());
  return p;
}

v1::Progress GetProgressWithLiveEstimate(v1::CalibrationService::Stub& stub, const std::string& id) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::minutes(2);
  for (;;) {
    v1::Progress p = GetProgress(stub, id);
    const bool current = p.estimate().beta_deg_size() == 3 && p.increments_used() > 0 &&
                         p.estimate().increments() == p.increments_used() &&
                         p.paper_estimate().increments() == p.increments_used();
    if (current || std::chrono::steady_clock::now() > until) return p;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

}  // namespace astrocal::testing
