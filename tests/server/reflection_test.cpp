// gRPC server reflection against a real server (issue 26), as grpcurl uses it: `list` (list_services),
// `describe` (file_containing_symbol, the files built into a descriptor pool of the client's own), and a call
// made from the descriptors alone (the health service's Check, its messages dynamic). Both reflection v1
// (server/src/reflection_v1.cpp) and gRPC's v1alpha (the same messages on the wire, asked here by its method
// name) answer.
#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/descriptor_database.h>
#include <google/protobuf/dynamic_message.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/codegen/client_unary_call.h>
#include <gtest/gtest.h>

#include <set>

#include "astrocal/v1/calibration.pb.h"
#include "grpc/reflection/v1/reflection.grpc.pb.h"
#include "server_process.h"

namespace astrocal::testing {
namespace {

using grpc::reflection::v1::ServerReflectionRequest;
using grpc::reflection::v1::ServerReflectionResponse;

// One reflection request and its answer, over v1 or v1alpha.
class Reflection {
 public:
  Reflection(std::shared_ptr<grpc::Channel> channel, bool v1alpha) : channel_(std::move(channel)) {
    const char* method = v1alpha ? "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"
                                 : "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo";
    context_.set_deadline(std::chrono::system_clock::now() + std::chrono::minutes(1));
    stream_.reset(
        grpc::internal::ClientReaderWriterFactory<ServerReflectionRequest, ServerReflectionResponse>::Create(
            channel_.get(),
            grpc::internal::RpcMethod(method, grpc::internal::RpcMethod::BIDI_STREAMING, channel_),
            &context_));
  }
  ~Reflection() {
    stream_->WritesDone();
    EXPECT_TRUE(stream_->Finish().ok());
  }

  ServerReflectionResponse Ask(const ServerReflectionRequest& request) {
    ServerReflectionResponse response;
    EXPECT_TRUE(stream_->Write(request));
    EXPECT_TRUE(stream_->Read(&response));
    return response;
  }

  std::set<std::string> Services() {
    ServerReflectionRequest r;
    r.set_list_services("");
    const ServerReflectionResponse answer = Ask(r);  // kept: the loop reads into it
    std::set<std::string> names;
    for (const auto& s : answer.list_services_response().service()) names.insert(s.name());
    return names;
  }

  // The files that describe `symbol`, into `db`; false when the server does not know it.
  bool Describe(const std::string& symbol, google::protobuf::SimpleDescriptorDatabase* db) {
    ServerReflectionRequest r;
    r.set_file_containing_symbol(symbol);
    const ServerReflectionResponse answer = Ask(r);
    if (answer.has_error_response()) {
      EXPECT_EQ(answer.error_response().error_code(), grpc::StatusCode::NOT_FOUND);
      return false;
    }
    for (const std::string& bytes : answer.file_descriptor_response().file_descriptor_proto()) {
      google::protobuf::FileDescriptorProto file;
      EXPECT_TRUE(file.ParseFromString(bytes));
      db->Add(file);  // a file sent twice is the same file: Add keeps the first
    }
    return answer.file_descriptor_response().file_descriptor_proto_size() > 0;
  }

 private:
  std::shared_ptr<grpc::Channel> channel_;
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriter<ServerReflectionRequest, ServerReflectionResponse>> stream_;
};

TEST(Reflection, ListDescribeAndAHealthCallFromTheDescriptorsAloneOverV1AndV1alpha) {
  ServerProcess server({.db = (TestTempDir() / "reflection.db").string()});
  ASSERT_TRUE(server.ok());
  auto channel = grpc::CreateChannel(server.grpc_address(), grpc::InsecureChannelCredentials());
  for (const bool v1alpha : {false, true}) {
    SCOPED_TRACE(v1alpha ? "v1alpha" : "v1");
    Reflection reflection(channel, v1alpha);
    const std::set<std::string> services = reflection.Services();
    for (const char* name : {"astrocal.v1.CalibrationService", "grpc.health.v1.Health",
                             "grpc.reflection.v1alpha.ServerReflection"})
      EXPECT_TRUE(services.contains(name)) << name;

    // describe: the service and every file it imports, enough for a pool of the client's own.
    google::protobuf::SimpleDescriptorDatabase db;
    ASSERT_TRUE(reflection.Describe("astrocal.v1.CalibrationService", &db));
    ASSERT_TRUE(reflection.Describe("grpc.health.v1.Health", &db));
    EXPECT_FALSE(reflection.Describe("astrocal.v1.NoSuchService", &db));
    google::protobuf::DescriptorPool pool(&db);
    const google::protobuf::MethodDescriptor* open =
        pool.FindMethodByName("astrocal.v1.CalibrationService.OpenSession");
    ASSERT_NE(open, nullptr);
    // The message as the server describes it is the one compiled here, field for field.
    const google::protobuf::Descriptor& compiled = *v1::OpenSessionRequest::descriptor();
    ASSERT_EQ(open->input_type()->field_count(), compiled.field_count());
    for (int i = 0; i < compiled.field_count(); ++i) {
      EXPECT_EQ(open->input_type()->field(i)->name(), compiled.field(i)->name());
      EXPECT_EQ(open->input_type()->field(i)->number(), compiled.field(i)->number());
    }
    EXPECT_EQ(pool.FindMethodByName("astrocal.v1.CalibrationService.Ingest")->client_streaming(), true);

    // A health call from the descriptors alone (grpcurl's `grpc.health.v1.Health/Check`).
    const google::protobuf::MethodDescriptor* check = pool.FindMethodByName("grpc.health.v1.Health.Check");
    ASSERT_NE(check, nullptr);
    google::protobuf::DynamicMessageFactory factory(&pool);
    std::unique_ptr<google::protobuf::Message> request(factory.GetPrototype(check->input_type())->New());
    std::unique_ptr<google::protobuf::Message> response(factory.GetPrototype(check->output_type())->New());
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    const grpc::Status st =
        grpc::internal::BlockingUnaryCall<google::protobuf::Message, google::protobuf::Message>(
            channel.get(),
            grpc::internal::RpcMethod("/grpc.health.v1.Health/Check", grpc::internal::RpcMethod::NORMAL_RPC,
                                      channel),
            &context, *request, response.get());
    ASSERT_TRUE(st.ok()) << st.error_message();
    const google::protobuf::FieldDescriptor* status = check->output_type()->FindFieldByName("status");
    ASSERT_NE(status, nullptr);
    EXPECT_EQ(response->GetReflection()->GetEnum(*response, status)->name(), "SERVING");
  }
  // v1 lists itself too.
  EXPECT_TRUE(Reflection(channel, false).Services().contains("grpc.reflection.v1.ServerReflection"));
}

}  // namespace
}  // namespace astrocal::testing
