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
#include "astrocal/core/so3.h"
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

// SPEC §18 (issue 28, item 3): each calibration against the unit's last. A unit calibrated again on the same
// mount is within its σ; then its IMU turned by 30″ about its z axis (a mount that slipped: every gyro
// increment seen in the turned frame) moves β by that much, and the new version says so.
TEST(RestApi, ANewVersionIsComparedWithTheUnitsLastAndAMountThatSlippedIsFlagged) {
  ServerProcess server({.db = (TestTempDir() / "versions.db").string()});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(60, 0);
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  const auto calibrate = [&](const Station& s, const std::string& key) {
    std::string body;
    EXPECT_TRUE(google::protobuf::util::MessageToJsonString(OpenRequest(s, key), &body, options).ok());
    auto res = http.Post("/v1/sessions", body, "application/json");
    EXPECT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
    const std::string id = nlohmann::json::parse(res->body)["session_id"];
    for (v1::IngestRequest p : s.packets) {
      p.set_session_id(id);
      body.clear();
      EXPECT_TRUE(google::protobuf::util::MessageToJsonString(p, &body, options).ok());
      res = http.Post("/v1/sessions/" + id + ":ingest", body, "application/json");
      EXPECT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
    }
    res = http.Post("/v1/sessions/" + id + ":finish", "", "application/json");
    EXPECT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
    return res ? nlohmann::json::parse(res->body, nullptr, false) : nlohmann::json();
  };
  const nlohmann::json first =
      calibrate(MakeStation(sim::Scenario::kShort, 61, "UNIT-AGAIN", 50000), "again-1");
  EXPECT_FALSE(first.contains("version_change"));  // a unit's first version has none
  const nlohmann::json again =
      calibrate(MakeStation(sim::Scenario::kShort, 62, "UNIT-AGAIN", 50000), "again-2");
  ASSERT_TRUE(again.contains("version_change")) << again.dump().substr(0, 300);
  const nlohmann::json& same = again["version_change"];
  EXPECT_EQ(same["from_version"], 1);
  EXPECT_EQ(same["from_created_utc"], first["created_utc"]);
  EXPECT_FALSE(same["shifted"].get<bool>()) << same.dump();
  for (int i = 0; i < 3; ++i)  // the numbers are the two documents' (this β − that β)
    EXPECT_NEAR(same["delta_arcsec"][i].get<double>(),
                (again["beta_deg"][i].get<double>() - first["beta_deg"][i].get<double>()) * 3600.0, 1e-6);
  Station slipped = MakeStation(sim::Scenario::kShort, 63, "UNIT-AGAIN", 50000);
  const Matrix3d turn = so3::Exp(Vector3d(0, 0, 30.0 * so3::kArcsecToRad));
  for (v1::IngestRequest& p : slipped.packets)
    for (int k = 0; k + 2 < p.imu().rho_rad_size(); k += 3) {
      const Vector3d rho =
          turn * Vector3d(p.imu().rho_rad(k), p.imu().rho_rad(k + 1), p.imu().rho_rad(k + 2));
      for (int c = 0; c < 3; ++c) p.mutable_imu()->set_rho_rad(k + c, rho[c]);
    }
  const nlohmann::json moved = calibrate(slipped, "again-3");
  const nlohmann::json& change = moved["version_change"];
  EXPECT_EQ(change["from_version"], 2);
  EXPECT_TRUE(change["shifted"].get<bool>()) << change.dump();
  EXPECT_GT(change["distance_sigma"].get<double>(), 4.03);
  EXPECT_LT(change["p_value"].get<double>(), 1e-3);
  double moved_arcsec = 0;
  for (int i = 0; i < 3; ++i) moved_arcsec += std::pow(change["delta_arcsec"][i].get<double>(), 2);
  EXPECT_NEAR(std::sqrt(moved_arcsec), 30.0, 6.0)
      << change.dump();  // the turn, within a few σ of the session
  EXPECT_NE(change["advice"].get<std::string>().find("check the star unit's mounting"), std::string::npos);
  std::printf("again: %s\nslipped: %s\n", same["advice"].get<std::string>().c_str(),
              change["advice"].get<std::string>().c_str());
  // The report says so beside the verdict.
  const std::string report = http.Get("/v1/calibrations/UNIT-AGAIN/report")->body;
  EXPECT_NE(report.find("<th>since the unit's last (§18)"), std::string::npos);
  EXPECT_NE(report.find("SHIFTED</span> β moved by"), std::string::npos);
  // The same in the versions list, and none for the first.
  const auto list =
      nlohmann::json::parse(http.Get("/v1/calibrations/UNIT-AGAIN/versions")->body)["calibrations"];
  ASSERT_EQ(list.size(), 3u);
  EXPECT_FALSE(list[0].contains("version_change"));
  EXPECT_EQ(list[2]["version_change"], change);
}

}  // namespace
}  // namespace astrocal::testing
