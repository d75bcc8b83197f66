// The REST API: the same calibration with the keys of solve --json, health, metrics, a bad body.
#include <arpa/inet.h>
#include <fcntl.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/calibration.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

TEST(RestApi, RestGivesTheSameCalibrationWithTheKeysOfSolveJson) {
  ServerProcess server({.db = (TestTempDir() / "rest.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 2, "UNIT-REST", 20000);
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(30, 0);
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  std::string body;
  ASSERT_TRUE(google::protobuf::util::MessageToJsonString(OpenRequest(s, "rest-1"), &body, options).ok());
  auto res = http.Post("/v1/sessions", body, "application/json");
  ASSERT_TRUE(res);
  ASSERT_EQ(res->status, 200) << res->body;
  const std::string id = nlohmann::json::parse(res->body)["session_id"];
  for (const v1::IngestRequest& p : s.packets) {
    body.clear();
    ASSERT_TRUE(google::protobuf::util::MessageToJsonString(p, &body, options).ok());
    res = http.Post("/v1/sessions/" + id + ":ingest", body, "application/json");
    ASSERT_TRUE(res);
    ASSERT_EQ(res->status, 200) << res->body;
    EXPECT_EQ(nlohmann::json::parse(res->body)["acknowledged_sequence"].get<std::string>(),
              std::to_string(p.sequence()));
  }
  res = http.Post("/v1/sessions/" + id + ":finish", "", "application/json");
  ASSERT_TRUE(res);
  ASSERT_EQ(res->status, 200) << res->body;
  EXPECT_LT((BetaRadOf(res->body) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
  const auto doc = nlohmann::json::parse(http.Get("/v1/calibrations/UNIT-REST")->body);
  for (const char* key : {"serial", "version", "created_utc", "estimator", "beta_deg", "sigma_beta_arcsec",
                          "P_beta_rad2", "P_clb_rad2", "condition", "increments", "summary"})
    EXPECT_TRUE(doc.contains(key)) << key;
  EXPECT_EQ(doc["P_beta_rad2"].size(), 3u);
  EXPECT_TRUE(doc["condition"]["holds"].get<bool>());
  EXPECT_EQ(http.Get("/v1/calibrations/UNIT-REST/versions/1")->body,
            http.Get("/v1/calibrations/UNIT-REST")->body);
  EXPECT_EQ(http.Get("/v1/calibrations/UNIT-REST/versions/7")->status, 404);
  EXPECT_EQ(http.Get("/v1/calibrations/UNIT-REST/versions/99999999999999999999")->status, 400);
  EXPECT_EQ(http.Get("/v1/calibrations/NOBODY")->status, 404);
  const auto session = nlohmann::json::parse(http.Get("/v1/sessions/" + id)->body);
  EXPECT_EQ(session["state"], "CALIBRATED");
  EXPECT_EQ(http.Get("/v1/sessions/s-unknown")->status, 404);
  EXPECT_EQ(http.Get("/healthz")->status, 200);
  const std::string metrics = http.Get("/metrics")->body;
  EXPECT_NE(metrics.find("astrocal_samples_ingested_total " + std::to_string(s.file.sample_count())),
            std::string::npos);
  EXPECT_NE(metrics.find("astrocal_ack_latency_seconds_count"), std::string::npos);
  // Bad JSON is a 400 that says what is wrong.
  res = http.Post("/v1/sessions", "{\"header\": 5}", "application/json");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400);
  const auto error = nlohmann::json::parse(res->body)["error"];
  EXPECT_EQ(error["code"], 400) << res->body;  // Google's JSON error format: the HTTP status, the gRPC name
  EXPECT_EQ(error["status"], "INVALID_ARGUMENT") << res->body;
  EXPECT_NE(error.value("message", "").find("header"), std::string::npos) << res->body;
  EXPECT_TRUE(error["details"].is_array()) << res->body;
}

}  // namespace
}  // namespace astrocal::testing
