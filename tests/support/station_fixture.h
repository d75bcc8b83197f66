// Simulated stations for the server and client tests: a session of the project's simulator as a file, its
// packets, and the β of the offline solve to compare with (the server computes it bit for bit).
#pragma once

#include <grpcpp/grpcpp.h>

#include <limits>
#include <string>
#include <vector>

#include "astrocal/core/calibration.h"
#include "astrocal/format/session_file.h"
#include "astrocal/sim/station.h"
#include "astrocal/v1/calibration.grpc.pb.h"

namespace astrocal::testing {

struct Station {
  format::SessionFile file;
  std::vector<v1::IngestRequest> packets;
  Vector3d offline_beta_rad;
};

// camera_error_scale: the cameras' true stage-one errors are this many times the σ their header declares
// (the model check of SPEC §15 is to find it).
// gyro_misalignment_scale: the unit's misalignment K× the σ_φG its header declares; sigma_misalignment_rad:
// the declared σ_φG (NaN: the scenario's).
Station MakeStation(sim::Scenario scenario, uint64_t seed, const std::string& serial,
                    int samples_per_packet = 2000, double camera_error_scale = 1.0,
                    double gyro_misalignment_scale = 1.0,
                    double sigma_misalignment_rad = std::numeric_limits<double>::quiet_NaN());
v1::OpenSessionRequest OpenRequest(const Station& s, const std::string& key);
// Opens (expecting success); the session id.
std::string OpenId(v1::CalibrationService::Stub& stub, const v1::OpenSessionRequest& req,
                   v1::OpenSessionResponse* out = nullptr);
grpc::Status SendOne(v1::CalibrationService::Stub& stub, v1::IngestRequest p, const std::string& id);
Vector3d BetaRadOf(const std::string& document);
v1::Progress GetProgress(v1::CalibrationService::Stub& stub, const std::string& id);
// The progress once its live estimate covers every increment received (the last packet's refresh runs after
// its acknowledgement, off the session's strand: on a loaded machine a read just after the last ack can come
// before it). Polls GetSession; after two minutes (a guard against a hang, not a measured time) the progress
// as it is, for the test's own assertions to fail on.
v1::Progress GetProgressWithLiveEstimate(v1::CalibrationService::Stub& stub, const std::string& id);

}  // namespace astrocal::testing
