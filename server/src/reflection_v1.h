// gRPC server reflection v1 (grpc.reflection.v1.ServerReflection, issue 26) beside gRPC's own v1alpha plugin,
// which is all that Debian's gRPC 1.51 has: today's grpcurl and Python's reflection client ask v1 first. It
// answers from the generated descriptor pool, as v1alpha does: the services listed, a file by name, the file
// that holds a symbol or an extension (each with every file it imports, as v1alpha sends them), and
// a message's extension numbers. The health service (grpc.health.v1.Health) resolves too: its proto is
// compiled into the server (proto/CMakeLists.txt), gRPC's own health service having no descriptor.
#pragma once

#include <grpcpp/grpcpp.h>

#include <string>
#include <vector>

#include "grpc/reflection/v1/reflection.grpc.pb.h"

namespace astrocal::server {

class ReflectionV1Service final : public grpc::reflection::v1::ServerReflection::Service {
 public:
  // `services`: the full names of the services the server serves, as list_services answers them.
  // The health service's descriptor is made part of the pool here (health.pb.cc, linked by this reference).
  explicit ReflectionV1Service(std::vector<std::string> services);

  grpc::Status ServerReflectionInfo(
      grpc::ServerContext* context,
      grpc::ServerReaderWriter<grpc::reflection::v1::ServerReflectionResponse,
                               grpc::reflection::v1::ServerReflectionRequest>* stream) override;

  // One request's answer.
  grpc::reflection::v1::ServerReflectionResponse Answer(
      const grpc::reflection::v1::ServerReflectionRequest& request) const;

 private:
  std::vector<std::string> services_;
};

}  // namespace astrocal::server
