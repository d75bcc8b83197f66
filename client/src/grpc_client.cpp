#include "grpc_client.h"

#include <chrono>
#include <iostream>

#include "exit_codes.h"

namespace astrocal::cli {

int ExitFor(const grpc::Status& s) {
  switch (s.error_code()) {
    case grpc::StatusCode::OK:
      return kExitOk;
    case grpc::StatusCode::FAILED_PRECONDITION:
      return kExitConditionFailed;
    case grpc::StatusCode::ABORTED:  // the estimator did not converge
      return kExitNotConverged;
    case grpc::StatusCode::INVALID_ARGUMENT:
    case grpc::StatusCode::NOT_FOUND:
    case grpc::StatusCode::ALREADY_EXISTS:
    case grpc::StatusCode::RESOURCE_EXHAUSTED:
      return kExitBadInput;
    case grpc::StatusCode::UNAVAILABLE:
    case grpc::StatusCode::DEADLINE_EXCEEDED:
      return kExitServerUnreachable;
    default:
      return kExitFailure;
  }
}

std::shared_ptr<grpc::Channel> Connect(const std::string& server, double timeout_s, std::string* error) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  auto channel = grpc::CreateCustomChannel(server, grpc::InsecureChannelCredentials(), args);
  if (!channel->WaitForConnected(std::chrono::system_clock::now() +
                                 std::chrono::milliseconds(static_cast<int64_t>(timeout_s * 1000)))) {
    *error = "cannot reach the server at " + server + " (is astrocal-server running there?)";
    return nullptr;
  }
  return channel;
}

int FetchCalibration(const std::string& command, const std::string& server, double timeout_s,
                     const std::string& serial, int version, v1::Calibration* out) {
  std::string error;
  auto channel = Connect(server, timeout_s, &error);
  if (!channel) {
    std::cerr << "astrocal " << command << ": " << error << "\n";
    return kExitServerUnreachable;
  }
  auto stub = v1::CalibrationService::NewStub(channel);
  grpc::ClientContext ctx;
  v1::GetCalibrationRequest req;
  req.set_serial(serial);
  req.set_version(version);
  const grpc::Status st = stub->GetCalibration(&ctx, req, out);
  if (!st.ok()) {
    std::cerr << "astrocal " << command << ": " << st.error_message() << "\n";
    return ExitFor(st);
  }
  return kExitOk;
}

}  // namespace astrocal::cli
