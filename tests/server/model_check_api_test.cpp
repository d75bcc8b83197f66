// The model check of SPEC §15 through the service (issue 17): a unit whose cameras' errors are 20× what its
// header declares is flagged in the stored calibration (document and proto), the metrics and the report; a
// unit as declared is not.
#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>
#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "astrocal/adapter/convert.h"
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

// A stored summary's tests are read back as the evidence of the unit's IMU type: every field comes back.
TEST(ModelCheckApi, ATestOfTheModelCheckComesBackFromItsProtoFieldForField) {
  ModelCheckTest t;
  t.group = "gyro_misalignment";
  t.chi2 = 31.5;
  t.dof = 4.0;
  t.p_value = 2.5e-6;
  t.scale = 7.25;
  t.scale_upper = 19.5;
  t.failed = true;
  t.applied_scale = 19.5;
  t.sum_r = 3.75;
  t.sum_r2 = 31.5;
  v1::ModelCheckTest wire;
  adapter::ToProto(t, &wire);
  v1::ModelCheckTest reparsed;
  ASSERT_TRUE(reparsed.ParseFromString(wire.SerializeAsString()));
  const ModelCheckTest back = adapter::FromProto(reparsed);
  EXPECT_EQ(back.group, t.group);
  EXPECT_EQ(back.chi2, t.chi2);
  EXPECT_EQ(back.dof, t.dof);
  EXPECT_EQ(back.p_value, t.p_value);
  EXPECT_EQ(back.scale, t.scale);
  EXPECT_EQ(back.scale_upper, t.scale_upper);
  EXPECT_EQ(back.failed, t.failed);
  EXPECT_EQ(back.applied_scale, t.applied_scale);
  EXPECT_EQ(back.sum_r, t.sum_r);
  EXPECT_EQ(back.sum_r2, t.sum_r2);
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

// A group's test in a list of them (null when absent).
json GroupTest(const json& tests, const std::string& group) {
  for (const json& t : tests)
    if (t["group"] == group) return t;
  return nullptr;
}

TEST(ModelCheckApi, UnitsOfOneImuTypeArePooledFromStorageAndTheirDatasheetIsFound) {
  // Units whose header declares σ_φG = 3″ while their misalignment is 10× that, calibrated one after another
  // with model_check.imu_type_history = 3; a unit declaring another σ_φG; a unit calibrated again; a server
  // started again on the same database.
  const std::string db = (TestTempDir() / "imu-type.db").string();
  const std::string config = (TestTempDir() / "imu-type.json").string();
  { std::ofstream(config) << R"({"model_check": {"imu_type_history": 3}})"; }
  const double sigma_3_rad = 3.0 / 206264.806;
  std::map<std::string, json> docs;  // the latest document per serial
  const auto calibrate = [&](ServerProcess& server, const std::string& serial, uint64_t seed,
                             double sigma_rad, const std::string& key) {
    httplib::Client http("127.0.0.1", server.http_port());
    http.set_read_timeout(60, 0);
    Stream(http, MakeStation(sim::Scenario::kShort, seed, serial, 50000, 1.0, 10.0, sigma_rad), key);
    docs[serial] = json::parse(http.Get("/v1/calibrations/" + serial)->body)["model_check"];
  };
  // The pooled test of a group is the sum of the units' own (under each one's header model).
  const auto expect_pooled = [&](const std::string& serial, const std::vector<std::string>& earlier) {
    SCOPED_TRACE(serial);
    const json& type = docs[serial]["imu_type"];
    EXPECT_EQ(type["sessions"].get<int>(), static_cast<int>(earlier.size()));
    if (earlier.empty()) {
      EXPECT_TRUE(type["tests"].empty()) << type.dump();
      return;
    }
    for (const std::string group : {"gyro_misalignment", "gyro_scale_factor", "gyro_bias"}) {
      const json pooled = GroupTest(type["tests"], group);
      ASSERT_FALSE(pooled.is_null()) << group;
      double chi2 = 0, dof = 0, sum_r = 0;
      std::vector<std::string> units = earlier;
      units.push_back(serial);
      for (const std::string& u : units) {
        const json own = GroupTest(docs[u]["tests"], group);
        ASSERT_FALSE(own.is_null()) << u << " " << group;
        chi2 += own["chi2"].get<double>();
        dof += own["dof"].get<double>();
        sum_r += own["sum_r"].get<double>();
      }
      EXPECT_NEAR(pooled["chi2"].get<double>(), chi2, 1e-9 * chi2) << group;
      EXPECT_NEAR(pooled["dof"].get<double>(), dof, 1e-12) << group;
      EXPECT_NEAR(pooled["sum_r"].get<double>(), sum_r, 1e-9 * (1 + sum_r)) << group;
    }
  };
  {
    ServerProcess server({.db = db, .config = config});
    ASSERT_TRUE(server.ok());
    for (int u = 1; u <= 4; ++u)
      calibrate(server, "TYPE-" + std::to_string(u), 30 + u, sigma_3_rad, "type-" + std::to_string(u));
    calibrate(server, "OTHER-1", 40, 2.0 * sigma_3_rad, "other-1");
    expect_pooled("TYPE-1", {});
    expect_pooled("TYPE-2", {"TYPE-1"});
    expect_pooled("TYPE-4", {"TYPE-3", "TYPE-2", "TYPE-1"});
    expect_pooled("OTHER-1", {});  // another declared σ_φG: another type
    EXPECT_NE(docs["TYPE-1"]["imu_type"]["key"], docs["OTHER-1"]["imu_type"]["key"]);
    // Ten times the datasheet's σ over four units: the type's test fails, and says so.
    const json mis = GroupTest(docs["TYPE-4"]["imu_type"]["tests"], "gyro_misalignment");
    std::printf("4 units, misalignment 10×: pooled p %.3g, scale %.1f (alone: p %.3g)\n",
                mis["p_value"].get<double>(), mis["scale"].get<double>(),
                GroupTest(docs["TYPE-4"]["tests"], "gyro_misalignment")["p_value"].get<double>());
    EXPECT_TRUE(mis["failed"].get<bool>()) << mis.dump();
    EXPECT_FALSE(docs["TYPE-4"]["consistent"].get<bool>());
    EXPECT_NE(docs["TYPE-4"]["advice"].get<std::string>().find(
                  "over this session and 3 earlier one(s) of its IMU type, the gyro misalignment looks"),
              std::string::npos)
        << docs["TYPE-4"]["advice"];
    // Calibrated again: pooled with the three others, not with its own first calibration.
    calibrate(server, "TYPE-1", 36, sigma_3_rad, "type-1-again");
    expect_pooled("TYPE-1", {"TYPE-4", "TYPE-3", "TYPE-2"});
  }
  // Another server on the same database finds the type's units in storage.
  ServerProcess again({.db = db, .config = config});
  ASSERT_TRUE(again.ok());
  calibrate(again, "TYPE-5", 37, sigma_3_rad, "type-5");
  expect_pooled("TYPE-5", {"TYPE-1", "TYPE-4", "TYPE-3"});
}

// Issue 28, item 1: a unit type that is named is the pool's key. Three units of one datasheet: two named
// "SNS-4 rev B" pool with each other, one named "SNS-4 rev C" pools with neither, and an unnamed unit of the
// same datasheet is a type of its own (the declared numbers). A third "rev B" unit: one read of the others
// serves both checks, each its own history (the model check's 1, the type check's 200).
TEST(ModelCheckApi, ANamedUnitTypeIsThePoolsKeyWhateverTheDatasheetSays) {
  const std::string db = (TestTempDir() / "unit-type.db").string();
  const std::string config = (TestTempDir() / "unit-type.json").string();
  { std::ofstream(config) << R"({"model_check": {"imu_type_history": 1}})"; }
  ServerProcess server({.db = db, .config = config});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(60, 0);
  std::map<std::string, json> docs;
  const auto calibrate = [&](const std::string& serial, uint64_t seed, const std::string& unit_type) {
    Station s = MakeStation(sim::Scenario::kShort, seed, serial, 50000);
    s.file.device.unit_type = unit_type;
    Stream(http, s, "key-" + serial);
    docs[serial] = json::parse(http.Get("/v1/calibrations/" + serial)->body);
  };
  calibrate("B-1", 51, "SNS-4 rev B");
  calibrate("C-1", 52, "SNS-4 rev C");
  calibrate("B-2", 53, "SNS-4 rev B");
  calibrate("N-1", 54, "");
  calibrate("B-3", 55, "SNS-4 rev B");
  EXPECT_EQ(docs["B-3"]["model_check"]["imu_type"]["sessions"], 1);  // B-2, the latest: its history is 1
  EXPECT_EQ(docs["B-3"]["type_check"]["units"], 2);                  // B-1 and B-2 (line.type_history 200)
  EXPECT_EQ(docs["B-1"]["unit_type"], "SNS-4 rev B");                // stored with the calibration
  EXPECT_EQ(docs["N-1"]["unit_type"], "");
  EXPECT_EQ(docs["B-2"]["model_check"]["imu_type"]["key"], "unit_type SNS-4 rev B");
  EXPECT_EQ(docs["B-2"]["model_check"]["imu_type"]["sessions"], 1);  // B-1 only, not C-1
  EXPECT_EQ(docs["C-1"]["model_check"]["imu_type"]["sessions"], 0);
  EXPECT_EQ(docs["N-1"]["model_check"]["imu_type"]["sessions"], 0);  // the same datasheet, unnamed
  EXPECT_EQ(docs["N-1"]["model_check"]["imu_type"]["key"].get<std::string>().rfind(
                "imu sigma_misalignment_rad=", 0),
            0u);
  // A name with a control character is refused where it is given.
  Station bad = MakeStation(sim::Scenario::kShort, 55, "BAD-1", 50000);
  bad.file.device.unit_type = "rev\nB";
  auto res = http.Post("/v1/sessions", ProtoJson(OpenRequest(bad, "key-bad")), "application/json");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400) << res->body;
  EXPECT_NE(res->body.find("unit_type"), std::string::npos) << res->body;
}

}  // namespace
}  // namespace astrocal::testing

namespace astrocal::testing {
namespace {

// Issue 28, item 2 (SPEC §19): each unit against its type, through the service. Ten units of "SNS-4 rev B"
// are stored; an eleventh as they are is within its type, a twelfth whose star unit is mounted 0.05° off (its
// gyro packets turned by 180″ about y, as a star unit turned the other way would be) is outside it, in the
// document, the proto, and the report; a unit of another type has no units to be judged against, and one
// whose header names no type is not judged at all.
TEST(TypeCheckApi, AUnitMountedWrongIsOutsideItsTypeAndOneMountedAsTheOthersIsNot) {
  const std::string config = (TestTempDir() / "type-check.json").string();
  { std::ofstream(config) << R"({"line": {"type_history": 50, "type_min_units": 10}})"; }
  ServerProcess server({.db = (TestTempDir() / "type-check.db").string(), .config = config});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(60, 0);
  const auto calibrate = [&](const std::string& serial, uint64_t seed, const std::string& unit_type,
                             double turn_arcsec = 0.0) {
    Station s = MakeStation(sim::Scenario::kShort, seed, serial, 50000);
    s.file.device.unit_type = unit_type;
    const Matrix3d turn = so3::Exp(Vector3d(0, turn_arcsec * so3::kArcsecToRad, 0));
    for (v1::IngestRequest& p : s.packets)
      for (int k = 0; k + 2 < p.imu().rho_rad_size(); k += 3) {
        const Vector3d rho =
            turn * Vector3d(p.imu().rho_rad(k), p.imu().rho_rad(k + 1), p.imu().rho_rad(k + 2));
        for (int c = 0; c < 3; ++c) p.mutable_imu()->set_rho_rad(k + c, rho[c]);
      }
    Stream(http, s, "key-" + serial);
    return json::parse(http.Get("/v1/calibrations/" + serial)->body);
  };
  const json first = calibrate("B-01", 81, "SNS-4 rev B");
  ASSERT_TRUE(first["type_check"].is_object()) << first.dump().substr(0, 400);
  EXPECT_EQ(first["type_check"]["units"], 0);
  EXPECT_TRUE(first["type_check"]["distance_sigma"].is_null());  // not judged
  EXPECT_TRUE(first["type_check"]["beta_mean_deg"].empty());     // no type to have a mean
  EXPECT_FALSE(first["type_check"]["outside"].get<bool>());
  std::vector<json> type;
  for (int i = 2; i <= 10; ++i) type.push_back(calibrate(fmt::format("B-{:02}", i), 80 + i, "SNS-4 rev B"));
  EXPECT_EQ(type.back()["type_check"]["units"], 9);  // nine before it: not judged yet
  EXPECT_TRUE(type.back()["type_check"]["distance_sigma"].is_null());
  const json good = calibrate("B-11", 91, "SNS-4 rev B");
  const json& g = good["type_check"];
  EXPECT_EQ(g["unit_type"], "SNS-4 rev B");
  EXPECT_EQ(g["units"], 10);
  EXPECT_EQ(g["min_units"], 10);
  EXPECT_FALSE(g["outside"].get<bool>()) << g.dump();
  ASSERT_TRUE(g["distance_sigma"].is_number()) << g.dump();
  // The type's mean is among the ten units' β (a robust mean: within their range).
  type.insert(type.begin(), first);
  for (int i = 0; i < 3; ++i) {
    double lo = 1e9, hi = -1e9;
    for (const json& d : type)
      lo = std::min(lo, d["beta_deg"][i].get<double>()), hi = std::max(hi, d["beta_deg"][i].get<double>());
    EXPECT_GE(g["beta_mean_deg"][i].get<double>(), lo - 1e-9) << i;
    EXPECT_LE(g["beta_mean_deg"][i].get<double>(), hi + 1e-9) << i;
    EXPECT_NEAR(g["delta_arcsec"][i].get<double>(),
                (good["beta_deg"][i].get<double>() - g["beta_mean_deg"][i].get<double>()) * 3600.0, 1e-6);
  }
  const json bad = calibrate("B-12", 92, "SNS-4 rev B", 180.0);
  const json& b = bad["type_check"];
  EXPECT_TRUE(b["outside"].get<bool>()) << b.dump();
  EXPECT_GT(b["distance_sigma"].get<double>(), 4.03);
  EXPECT_LT(b["p_value"].get<double>(), 1e-3);
  double moved = 0;
  for (int i = 0; i < 3; ++i) moved += std::pow(b["delta_arcsec"][i].get<double>(), 2);
  EXPECT_NEAR(std::sqrt(moved), 180.0, 30.0) << b.dump();
  EXPECT_NE(b["advice"].get<std::string>().find("check the star unit's mounting"), std::string::npos);
  std::printf("good: %s\nbad:  %s\n", g["advice"].get<std::string>().c_str(),
              b["advice"].get<std::string>().c_str());
  // The proto carries the same (gRPC), and the report says so beside the verdict.
  grpc::ClientContext ctx;
  v1::GetCalibrationRequest req;
  req.set_serial("B-12");
  v1::Calibration api;
  ASSERT_TRUE(server.Stub()->GetCalibration(&ctx, req, &api).ok());
  EXPECT_TRUE(api.type_check().outside());
  EXPECT_EQ(api.type_check().units(), 11);
  EXPECT_EQ(api.type_check().advice(), b["advice"]);
  const std::string report = http.Get("/v1/calibrations/B-12/report")->body;
  EXPECT_NE(report.find("OUTSIDE ITS TYPE"), std::string::npos);
  // Another type: nothing to be judged against; a unit of the same datasheet that names no type: not judged.
  const json other = calibrate("C-01", 93, "SNS-4 rev C");
  EXPECT_EQ(other["type_check"]["units"], 0);
  EXPECT_EQ(other["type_check"]["unit_type"], "SNS-4 rev C");
  const json unnamed = calibrate("N-01", 94, "");
  EXPECT_EQ(unnamed["type_check"]["units"], 0);
  EXPECT_FALSE(unnamed["type_check"]["outside"].get<bool>());
  EXPECT_NE(unnamed["type_check"]["advice"].get<std::string>().find("names no unit_type"), std::string::npos);

  // Issue 28, item 4 (SPEC §20): the type's statistics, over REST and gRPC alike. Its 12 units in stored
  // order; the charts' values are β less the type's mean (the document's numbers); the unit mounted wrong,
  // the last, is beyond 3σ of the γ chart whose limits are from the first 11.
  auto res = http.Get("/v1/types/SNS-4%20rev%20B/statistics?baseline=11");
  ASSERT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
  const json stats = json::parse(res->body);
  EXPECT_EQ(stats["unit_type"], "SNS-4 rev B");
  EXPECT_EQ(stats["units"], 12);
  ASSERT_EQ(stats["serials"].size(), 12u);
  EXPECT_EQ(stats["serials"][0], "B-01");
  EXPECT_EQ(stats["serials"][11], "B-12");
  ASSERT_EQ(stats["charts"].size(), 4u);
  const json& gamma = stats["charts"][2];
  EXPECT_EQ(gamma["series"], "beta_gamma_arcsec");
  EXPECT_EQ(gamma["baseline"], 11);
  ASSERT_EQ(gamma["values"].size(), 12u);
  EXPECT_EQ(gamma["moving_ranges"].size(), 11u);
  EXPECT_NEAR(gamma["values"][11].get<double>(),
              (bad["beta_deg"][2].get<double>() - stats["beta_mean_deg"][2].get<double>()) * 3600.0, 1e-6);
  ASSERT_FALSE(gamma["fired"].empty()) << gamma.dump();
  EXPECT_EQ(gamma["fired"][0]["rule"], "beyond_3_sigma");
  EXPECT_EQ(gamma["fired"][0]["first_index"], 11);
  EXPECT_EQ(gamma["fired"][0]["first_serial"], "B-12");
  EXPECT_EQ(stats["charts"][3]["series"], "sigma_total_arcsec");
  grpc::ClientContext stats_ctx;
  v1::GetTypeStatisticsRequest stats_req;
  stats_req.set_unit_type("SNS-4 rev B");
  stats_req.set_baseline(11);
  v1::TypeStatistics over_grpc;
  ASSERT_TRUE(server.Stub()->GetTypeStatistics(&stats_ctx, stats_req, &over_grpc).ok());
  EXPECT_EQ(over_grpc.units(), 12);
  EXPECT_EQ(over_grpc.charts(2).values(11), gamma["values"][11].get<double>());
  // The limits from all 12: the unit mounted wrong is among them, and left out of them (SPEC §20.1) — it is
  // outside its type against the 11 others — while the chart still rings it.
  EXPECT_TRUE(gamma["baseline_excluded"].empty()) << gamma.dump();
  res = http.Get("/v1/types/SNS-4%20rev%20B/statistics?baseline=12");
  ASSERT_TRUE(res);
  ASSERT_EQ(res->status, 200) << res->body;
  const json all12 = json::parse(res->body)["charts"][2];
  EXPECT_EQ(all12["baseline_excluded"], json::array({11})) << all12.dump();
  EXPECT_NEAR(all12["sigma"].get<double>(), gamma["sigma"].get<double>(), 1e-9);  // the same 11 units' limits
  ASSERT_FALSE(all12["fired"].empty());
  EXPECT_EQ(all12["fired"][0]["first_index"], 11);
  // A type nobody named: NOT_FOUND; a baseline of one unit: a bad request naming it.
  res = http.Get("/v1/types/SNS-9/statistics");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 404) << res->body;
  res = http.Get("/v1/types/SNS-4%20rev%20B/statistics?baseline=1");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400) << res->body;
  EXPECT_NE(res->body.find("baseline"), std::string::npos) << res->body;
}

}  // namespace
}  // namespace astrocal::testing
