#include "service_client.h"

#include <google/protobuf/util/json_util.h>
#include <grpcpp/generic/generic_stub.h>
#include <sys/wait.h>

#include <atomic>
#include <cstdlib>
#include <fstream>
#include <future>

#include "server_process.h"

#ifndef ASTROCAL_CLI
#error "ASTROCAL_CLI (the path of the built astrocal) must be defined"
#endif

namespace astrocal::testing {

grpc::Status OpenSession(Stub& stub, const v1::OpenSessionRequest& request, v1::OpenSessionResponse* out) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  return stub.OpenSession(&ctx, request, out);
}

grpc::Status SendPackets(Stub& stub, const std::string& id, const std::vector<v1::IngestRequest>& packets,
                         size_t from, size_t to, int64_t* acked) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  auto stream = stub.Ingest(&ctx);
  v1::IngestResponse ack;
  for (size_t i = from; i < to; ++i) {
    v1::IngestRequest p = packets[i];
    p.set_session_id(id);
    if (!stream->Write(p) || !stream->Read(&ack)) break;
    *acked = ack.acknowledged_sequence();
  }
  stream->WritesDone();
  return stream->Finish();
}

grpc::Status Finish(Stub& stub, const std::string& id, v1::Calibration* out) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  v1::FinishSessionRequest req;
  req.set_session_id(id);
  return stub.FinishSession(&ctx, req, out);
}

grpc::Status GetCalibration(Stub& stub, const std::string& serial, int version, v1::Calibration* out) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  v1::GetCalibrationRequest req;
  req.set_serial(serial);
  req.set_version(version);
  return stub.GetCalibration(&ctx, req, out);
}

int HealthCheck(const std::string& address, const std::string& service) {
  auto channel = grpc::CreateChannel(address, grpc::InsecureChannelCredentials());
  grpc::GenericStub stub(channel);
  // HealthCheckRequest { string service = 1; }
  std::string request = {'\x0a', static_cast<char>(service.size())};
  request += service;
  grpc::Slice slice(request);
  grpc::ByteBuffer in(&slice, 1), out;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  std::promise<grpc::Status> done;
  stub.UnaryCall(&ctx, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &in, &out,
                 [&](grpc::Status st) { done.set_value(st); });
  const grpc::Status st = done.get_future().get();
  if (!st.ok()) return -static_cast<int>(st.error_code());
  std::vector<grpc::Slice> slices;
  (void)out.Dump(&slices);
  std::string response;
  for (const auto& s : slices) response.append(reinterpret_cast<const char*>(s.begin()), s.size());
  // HealthCheckResponse { ServingStatus status = 1; }: absent means 0 (UNKNOWN).
  return response.size() >= 2 && response[0] == '\x08' ? response[1] : 0;
}

std::string ProtoJson(const google::protobuf::Message& m) {
  google::protobuf::util::JsonPrintOptions o;
  o.preserve_proto_field_names = true;
  std::string out;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

int RunCli(const std::string& args, std::string* out, const std::string& prefix) {
  static std::atomic<int> calls{0};
  const std::string path = (TestTempDir() / ("cli" + std::to_string(calls++) + ".out")).string();
  const int status = std::system(
      (prefix + std::string(ASTROCAL_CLI) + " " + args + " >" + path + " 2>&1 </dev/null").c_str());
  std::ifstream in(path);
  *out = std::string(std::istreambuf_iterator<char>(in), {});
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

}  // namespace astrocal::testing
