#include "reflection_v1.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>

#include <algorithm>

#include "grpc/health/v1/health.pb.h"

namespace astrocal::server {

namespace {

using google::protobuf::DescriptorPool;
using google::protobuf::FileDescriptor;
using grpc::reflection::v1::ServerReflectionRequest;
using grpc::reflection::v1::ServerReflectionResponse;

void Refuse(ServerReflectionResponse* out, grpc::StatusCode code, const std::string& message) {
  out->mutable_error_response()->set_error_code(code);
  out->mutable_error_response()->set_error_message(message);
}

// The file, then each file it imports (depth first), each once in the answer (as gRPC's v1alpha answers).
void AddFile(const FileDescriptor& file, std::vector<std::string>* sent, ServerReflectionResponse* out) {
  if (std::find(sent->begin(), sent->end(), file.name()) != sent->end()) return;
  sent->push_back(file.name());
  google::protobuf::FileDescriptorProto proto;
  file.CopyTo(&proto);
  proto.SerializeToString(out->mutable_file_descriptor_response()->add_file_descriptor_proto());
  for (int i = 0; i < file.dependency_count(); ++i) AddFile(*file.dependency(i), sent, out);
}

}  // namespace

ReflectionV1Service::ReflectionV1Service(std::vector<std::string> services) : services_(std::move(services)) {
  // gRPC's health service answers without a protobuf descriptor: the compiled one stands for it in the pool
  // (both reflection versions read the generated pool), so that grpcurl can describe and call it.
  (void)grpc::health::v1::HealthCheckRequest::descriptor();
}

ServerReflectionResponse ReflectionV1Service::Answer(const ServerReflectionRequest& request) const {
  ServerReflectionResponse out;
  std::vector<std::string> sent;
  out.set_valid_host(request.host());
  *out.mutable_original_request() = request;
  const DescriptorPool& pool = *DescriptorPool::generated_pool();
  const auto file_or_refuse = [&](const FileDescriptor* file, const std::string& what) {
    if (file == nullptr)
      return Refuse(&out, grpc::StatusCode::NOT_FOUND, what + " is not known to this server");
    AddFile(*file, &sent, &out);
  };
  switch (request.message_request_case()) {
    case ServerReflectionRequest::kListServices:
      for (const std::string& name : services_)
        out.mutable_list_services_response()->add_service()->set_name(name);
      break;
    case ServerReflectionRequest::kFileByFilename:
      file_or_refuse(pool.FindFileByName(request.file_by_filename()),
                     "the file " + request.file_by_filename());
      break;
    case ServerReflectionRequest::kFileContainingSymbol:
      file_or_refuse(pool.FindFileContainingSymbol(request.file_containing_symbol()),
                     "the symbol " + request.file_containing_symbol());
      break;
    case ServerReflectionRequest::kFileContainingExtension: {
      const auto& e = request.file_containing_extension();
      const google::protobuf::Descriptor* type = pool.FindMessageTypeByName(e.containing_type());
      const google::protobuf::FieldDescriptor* extension =
          type == nullptr ? nullptr : pool.FindExtensionByNumber(type, e.extension_number());
      file_or_refuse(extension == nullptr ? nullptr : extension->file(),
                     "the extension " + std::to_string(e.extension_number()) + " of " + e.containing_type());
      break;
    }
    case ServerReflectionRequest::kAllExtensionNumbersOfType: {
      const google::protobuf::Descriptor* type =
          pool.FindMessageTypeByName(request.all_extension_numbers_of_type());
      if (type == nullptr) {
        Refuse(&out, grpc::StatusCode::NOT_FOUND,
               "the type " + request.all_extension_numbers_of_type() + " is not known to this server");
        break;
      }
      std::vector<const google::protobuf::FieldDescriptor*> extensions;
      pool.FindAllExtensions(type, &extensions);
      auto* numbers = out.mutable_all_extension_numbers_response();
      numbers->set_base_type_name(type->full_name());
      for (const auto* f : extensions) numbers->add_extension_number(f->number());
      break;
    }
    default:
      Refuse(&out, grpc::StatusCode::INVALID_ARGUMENT,
             "the request asks for nothing this server answers (list_services, file_by_filename, "
             "file_containing_symbol, file_containing_extension, all_extension_numbers_of_type)");
  }
  return out;
}

grpc::Status ReflectionV1Service::ServerReflectionInfo(
    grpc::ServerContext*,
    grpc::ServerReaderWriter<ServerReflectionResponse, ServerReflectionRequest>* stream) {
  ServerReflectionRequest request;
  while (stream->Read(&request))
    if (!stream->Write(Answer(request))) break;
  return grpc::Status::OK;
}

}  // namespace astrocal::server
