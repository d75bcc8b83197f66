// What the service tests do as a station or an operator would: gRPC calls, REST bodies, the command line.
#pragma once

#include <google/protobuf/message.h>
#include <grpcpp/grpcpp.h>

#include <string>
#include <vector>

#include "astrocal/v1/calibration.grpc.pb.h"

namespace astrocal::testing {

using Stub = v1::CalibrationService::Stub;

grpc::Status OpenSession(Stub& stub, const v1::OpenSessionRequest& request, v1::OpenSessionResponse* out);
// Streams packets [from, to) on one Ingest stream (each given the session id); the last acknowledgement.
grpc::Status SendPackets(Stub& stub, const std::string& session_id,
                         const std::vector<v1::IngestRequest>& packets, size_t from, size_t to,
                         int64_t* acked);
grpc::Status Finish(Stub& stub, const std::string& session_id, v1::Calibration* out);
grpc::Status GetCalibration(Stub& stub, const std::string& serial, int version, v1::Calibration* out);

// The standard gRPC health check (grpc.health.v1.Health/Check, encoded by hand: Debian ships no stub for it):
// 1 SERVING, 2 NOT_SERVING, 3 SERVICE_UNKNOWN, or minus the gRPC status code when the call fails.
int HealthCheck(const std::string& address, const std::string& service);

// The Protobuf JSON mapping with proto field names, as REST clients send it.
std::string ProtoJson(const google::protobuf::Message& message);

// Runs the astrocal command line with `args` (prefix: e.g. "timeout 60 "); its standard output and error in
// *out; the exit code.
int RunCli(const std::string& args, std::string* out, const std::string& prefix = "");

}  // namespace astrocal::testing
