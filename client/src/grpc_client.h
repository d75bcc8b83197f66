// What the server commands share: connecting, and exit codes for gRPC statuses (README "Exit codes").
#pragma once

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

#include "astrocal/v1/calibration.grpc.pb.h"

namespace astrocal::cli {

// A channel to the server, or nullptr (with *error saying why) when it cannot be reached within timeout_s.
std::shared_ptr<grpc::Channel> Connect(const std::string& server, double timeout_s, std::string* error);
int ExitFor(const grpc::Status& status);

// Fetches a stored calibration (version 0: the latest) into *out. On failure it prints
// "astrocal <command>: <why>" on standard error and returns the exit code; kExitOk otherwise.
int FetchCalibration(const std::string& command, const std::string& server, double timeout_s,
                     const std::string& serial, int version, v1::Calibration* out);

}  // namespace astrocal::cli
