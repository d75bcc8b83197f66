// The one place where a Status meets gRPC and REST (server/src/status_map.h, issue 26): the REST error body
// is Google's JSON error format, and its details are the messages gRPC's grpc-status-details-bin trailer
// carries for the same refusal (decoded here from the trailer's bytes by protobuf, independently of the REST
// rendering).
#include "status_map.h"

#include <google/protobuf/util/json_util.h>
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "google/rpc/error_details.pb.h"
#include "google/rpc/status.pb.h"

namespace astrocal::server {
namespace {

using nlohmann::json;

TEST(StatusMap, TheRestErrorBodyHasTheHttpCodeTheNameAndTheTrailersDetails) {
  const Status overloaded = Status(StatusCode::kUnavailable, "the server is busy: send it again in a moment")
                                .WithReason("OVERLOADED", 1.5);
  const json body = json::parse(ErrorBody(overloaded));
  const json& e = body["error"];
  EXPECT_EQ(e["code"], 503);
  EXPECT_EQ(e["status"], "UNAVAILABLE");
  EXPECT_EQ(e["message"], "the server is busy: send it again in a moment");
  EXPECT_EQ(e["reason"], "OVERLOADED");  // beside the details, as before
  EXPECT_EQ(e["retry_after_s"], 1.5);
  ASSERT_EQ(e["details"].size(), 2u) << body.dump();
  EXPECT_EQ(e["details"][0], json::parse(R"({"@type": "type.googleapis.com/google.rpc.ErrorInfo",
                                             "reason": "OVERLOADED", "domain": "astrocal.v1"})"));
  EXPECT_EQ(e["details"][1], json::parse(R"({"@type": "type.googleapis.com/google.rpc.RetryInfo",
                                             "retryDelay": "1.500s"})"));

  // The gRPC side: the same code and message, and the trailer's details are those messages.
  const grpc::Status g = ToGrpc(overloaded);
  EXPECT_EQ(g.error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(g.error_message(), e["message"]);
  google::rpc::Status trailer;
  ASSERT_TRUE(trailer.ParseFromString(g.error_details()));
  EXPECT_EQ(trailer.code(), static_cast<int>(grpc::StatusCode::UNAVAILABLE));
  ASSERT_EQ(trailer.details_size(), 2);
  google::rpc::ErrorInfo info;
  ASSERT_TRUE(trailer.details(0).UnpackTo(&info));
  EXPECT_EQ(info.reason(), e["details"][0]["reason"]);
  EXPECT_EQ(info.domain(), e["details"][0]["domain"]);
  google::rpc::RetryInfo retry;
  ASSERT_TRUE(trailer.details(1).UnpackTo(&retry));
  EXPECT_EQ(retry.retry_delay().seconds(), 1);
  EXPECT_EQ(retry.retry_delay().nanos(), 500000000);

  // Without a reason: no details (an empty list), nothing in the trailer.
  const Status missing(StatusCode::kNotFound, "no calibration of \"X\"");
  const json plain = json::parse(ErrorBody(missing))["error"];
  EXPECT_EQ(plain["code"], 404);
  EXPECT_EQ(plain["status"], "NOT_FOUND");
  EXPECT_TRUE(plain["details"].is_array() && plain["details"].empty()) << plain.dump();
  EXPECT_FALSE(plain.contains("reason"));
  EXPECT_TRUE(ToGrpc(missing).error_details().empty());
  // The estimator that did not converge is gRPC's ABORTED, HTTP 422; an answer of the HTTP layer keeps its
  // code.
  EXPECT_EQ(json::parse(ErrorBody(Status(StatusCode::kNotConverged, "x")))["error"]["status"], "ABORTED");
  EXPECT_EQ(json::parse(ErrorBody(Status(StatusCode::kNotConverged, "x")))["error"]["code"], 422);
  const json raw = json::parse(ErrorBody(405, "UNIMPLEMENTED", "POST is not a method of /healthz"))["error"];
  EXPECT_EQ(raw["code"], 405);
  EXPECT_EQ(raw["status"], "UNIMPLEMENTED");
  // The name of each gRPC code, as the metrics count them.
  EXPECT_STREQ(GrpcCodeName(grpc::StatusCode::UNAUTHENTICATED), "UNAUTHENTICATED");
  EXPECT_STREQ(GrpcCodeName(grpc::StatusCode::DEADLINE_EXCEEDED), "DEADLINE_EXCEEDED");
  // The code of the last body rendered on this thread, taken once.
  (void)ErrorBody(missing);
  EXPECT_EQ(TakeErrorBodyCode(), "NOT_FOUND");
  EXPECT_EQ(TakeErrorBodyCode(), "");
}

// A fault of one field (a REST body's, a path's or a query's): google.rpc.BadRequest with its field path and
// the message, in the trailer and in the REST body's details alike.
TEST(StatusMap, AFieldsFaultIsABadRequestFieldViolationOnBothTransports) {
  const Status bad =
      InvalidArgument("$.epochs[2].t_s: expected a number, found \"soon\"").WithField("epochs[2].t_s");
  const json e = json::parse(ErrorBody(bad))["error"];
  EXPECT_EQ(e["code"], 400);
  ASSERT_EQ(e["details"].size(), 1u) << e.dump();
  EXPECT_EQ(e["details"][0], json::parse(R"({"@type": "type.googleapis.com/google.rpc.BadRequest",
      "fieldViolations": [{"field": "epochs[2].t_s",
                           "description": "$.epochs[2].t_s: expected a number, found \"soon\""}]})"));
  google::rpc::Status trailer;
  ASSERT_TRUE(trailer.ParseFromString(ToGrpc(bad).error_details()));
  ASSERT_EQ(trailer.details_size(), 1);
  google::rpc::BadRequest request;
  ASSERT_TRUE(trailer.details(0).UnpackTo(&request));
  ASSERT_EQ(request.field_violations_size(), 1);
  EXPECT_EQ(request.field_violations(0).field(), "epochs[2].t_s");
  EXPECT_EQ(request.field_violations(0).description(), bad.message());
}

}  // namespace
}  // namespace astrocal::server
