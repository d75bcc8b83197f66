// What the server commands share: connecting, and exit codes for gRPC statuses (README "Exit codes").
#pragma once

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

namespace astrocal::cli {

// A channel to the server, or nullptr (with *error saying why) when it cannot be reached within timeout_s.
std::shared_ptr<grpc::Channel> Connect(const std::string& server, double timeout_s, std::string* error);
int ExitFor(const grpc::Status& status);

}  // namespace astrocal::cli
