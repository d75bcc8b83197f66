// The model check of SPEC §15 through the service (issue 17): a unit whose cameras' errors are 20× what its
// header declares is flagged in the stored calibration (document and proto), the metrics and the report; a
// unit as declared is not.
#include <google/protobuf/util/json_util.h>
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

using nlohmann::json;

void Stream(httplib::Client& http, const Station& s, const std::string& key) {
  auto res = http.Post("/v1/sessions", ProtoJson(OpenRequest(s, key)), "application/json");
  ASSERT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
  const std::string id = json::parse(res->body)["session_id"];
  for (v1::IngestRequest p : s.packets) {
    p.set_session_id(id);
    res = http.Post("/v1/sessions/" + id + ":ingest", ProtoJson(p), "application/json");
    ASSERT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
  }
  res = http.Post("/v1/sessions/" + id + ":finish", "", "application/json");
  ASSERT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
}

TEST(ModelCheckApi, AnUnderstatedCameraIsFlaggedInTheCalibrationTheMetricsAndTheReport) {
  ServerProcess server({.db = (TestTempDir() / "model-check.db").string()});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(60, 0);
  Stream(http, MakeStation(sim::Scenario::kShort, 21, "UNIT-DECLARED", 50000), "declared");
  Stream(http, MakeStation(sim::Scenario::kShort, 22, "UNIT-CAMERA-20X", 50000, 20.0), "camera-20x");

  // The stored documents (the keys of solve --json) and the list's summaries (the proto) agree.
  for (const auto& [serial, consistent] :
       std::vector<std::pair<std::string, bool>>{{"UNIT-DECLARED", true}, {"UNIT-CAMERA-20X", false}}) {
    const json doc = json::parse(http.Get("/v1/calibrations/" + serial)->body);
    ASSERT_TRUE(doc.contains("model_check")) << serial;
    EXPECT_EQ(doc["model_check"]["consistent"].get<bool>(), consistent)
        << serial << doc["model_check"].dump();
    const json list = json::parse(http.Get("/v1/calibrations/" + serial + "/versions")->body);
    const json& summary = list["calibrations"][0]["model_check"];
    EXPECT_EQ(summary["consistent"].get<bool>(), consistent) << serial;
    ASSERT_EQ(summary["tests"].size(), doc["model_check"]["tests"].size());
    bool camera_failed = false;
    for (size_t i = 0; i < summary["tests"].size(); ++i) {
      const json& a = summary["tests"][i];
      const json& b = doc["model_check"]["tests"][i];
      EXPECT_EQ(a["group"], b["group"]);
      EXPECT_DOUBLE_EQ(a["chi2"].get<double>(), b["chi2"].get<double>());
      EXPECT_DOUBLE_EQ(a["dof"].get<double>(), b["dof"].get<double>());
      if (a.value("failed", false) && a["group"].get<std::string>().rfind("camera_", 0) == 0)
        camera_failed = true;
    }
    EXPECT_EQ(camera_failed, !consistent) << serial << ": " << summary.dump();
    const std::string report = http.Get("/v1/calibrations/" + serial + "/report")->body;
    EXPECT_NE(report.find("Model check (SPEC §15)"), std::string::npos);
    EXPECT_EQ(report.find("NOT CONSISTENT") != std::string::npos, !consistent) << serial;
  }
  const std::string metrics = http.Get("/metrics")->body;
  EXPECT_NE(metrics.find("astrocal_model_checked_total 2"), std::string::npos) << metrics;
  EXPECT_NE(metrics.find("astrocal_model_inconsistent_total 1"), std::string::npos) << metrics;
  EXPECT_NE(server.Log().find("the data contradict the header's error model"), std::string::npos);
}

}  // namespace
}  // namespace astrocal::testing
