// The server's planner key (issue 16): planner.target_sigma_arcsec, one number for every angle or three for
// ψ, ϑ, γ (SPEC §16), and errors that name the key; the model check's model_check.imu_type_history (issue 17,
// SPEC §15). The target through a session is plan_api_test's.
#include <gtest/gtest.h>

#include <fstream>

#include "astrocal/core/so3.h"
#include "config.h"
#include "server_process.h"

namespace astrocal::server {
namespace {

Result<ServerConfig> Read(const std::string& text) {
  const std::string path = (testing::TestTempDir() / "planner-config.json").string();
  std::ofstream(path) << text;
  return ReadConfigFile(path, ServerConfig{});
}

TEST(PlannerConfig, TheTargetIsOneNumberOrThreeAndBadOnesAreNamed) {
  Result<ServerConfig> three = Read(R"({"planner": {"target_sigma_arcsec": [3.1, 3.2, 2.9]}})");
  ASSERT_TRUE(three.ok()) << three.status().message();
  EXPECT_EQ(three->planner_target_sigma_arcsec, Vector3d(3.1, 3.2, 2.9));
  Result<ServerConfig> one = Read(R"({"planner": {"target_sigma_arcsec": 3}})");
  ASSERT_TRUE(one.ok()) << one.status().message();
  EXPECT_EQ(one->planner_target_sigma_arcsec, Vector3d::Constant(3.0));
  EXPECT_EQ(ServerConfig{}.planner_target_sigma_arcsec, Vector3d::Zero());  // default: no target

  for (const auto& [text, fragment] : std::vector<std::pair<std::string, std::string>>{
           {R"({"planner": {"target_sigma_arcsec": [3, 3]}})",
            "\"planner.target_sigma_arcsec\" must be one number or three"},
           {R"({"planner": {"target_sigma_arcsec": -1}})", "must be finite and not negative"},
           {R"({"planner": {"target_sigma_arcsec": "tight"}})",
            "\"planner.target_sigma_arcsec\" has the wrong type"},
           {R"({"planner": {"target": 3}})", "unknown key planner.target"},
           {R"({"planner": 3})", "\"planner\" must be an object"}}) {
    Result<ServerConfig> r = Read(text);
    ASSERT_FALSE(r.ok()) << text;
    EXPECT_NE(r.status().message().find(fragment), std::string::npos) << r.status().message();
  }
}

TEST(ModelCheckConfig, TheImuTypeHistoryIsAWholeNumberFromZeroAndBadOnesAreNamed) {
  EXPECT_EQ(ServerConfig{}.model_check_imu_type_history, 0);  // default: off (SPEC §15 "Units of one type")
  for (const int n : {0, 5, 1000}) {
    Result<ServerConfig> r = Read(R"({"model_check": {"imu_type_history": )" + std::to_string(n) + "}}");
    ASSERT_TRUE(r.ok()) << r.status().message();
    EXPECT_EQ(r->model_check_imu_type_history, n);
  }
  for (const auto& [text, fragment] : std::vector<std::pair<std::string, std::string>>{
           {R"({"model_check": {"imu_type_history": -1}})",
            "\"model_check.imu_type_history\" must be a whole number from 0 to 1000"},
           {R"({"model_check": {"imu_type_history": 2.5}})", "got 2.5"},
           {R"({"model_check": {"imu_type_history": 1001}})", "from 0 to 1000"},
           {R"({"model_check": {"history": 3}})", "unknown key model_check.history"},
           {R"({"model_check": []})", "\"model_check\" must be an object"}}) {
    Result<ServerConfig> r = Read(text);
    ASSERT_FALSE(r.ok()) << text;
    EXPECT_NE(r.status().message().find(fragment), std::string::npos) << r.status().message();
  }
  // The project's example config is read as it is.
  Result<ServerConfig> example =
      ReadConfigFile(ASTROCAL_SOURCE_DIR "/deploy/astrocal-server.json", ServerConfig{});
  ASSERT_TRUE(example.ok()) << example.status().message();
  EXPECT_EQ(example->model_check_imu_type_history, 20);
}

// Issue 28, SPEC §19: line.type_history, line.type_min_units, line.type_false_alarm, checked and named.
TEST(LineConfig, TheTypeCheckKeysAreCheckedAndBadOnesAreNamed) {
  EXPECT_EQ(ServerConfig{}.line_type_history, 200);
  EXPECT_EQ(ServerConfig{}.line_type_min_units, 10);
  EXPECT_EQ(ServerConfig{}.line_type_false_alarm, 1e-3);
  Result<ServerConfig> r =
      Read(R"({"line": {"type_history": 0, "type_min_units": 25, "type_false_alarm": 0.01, "_note": "x"}})");
  ASSERT_TRUE(r.ok()) << r.status().message();
  EXPECT_EQ(r->line_type_history, 0);
  EXPECT_EQ(r->line_type_min_units, 25);
  EXPECT_EQ(r->line_type_false_alarm, 0.01);
  for (const auto& [text, fragment] : std::vector<std::pair<std::string, std::string>>{
           {R"({"line": {"type_history": 1001}})",
            "\"line.type_history\" must be a whole number from 0 to 1000"},
           {R"({"line": {"type_history": "200"}})", "got \"200\""},
           {R"({"line": {"type_min_units": 9}})",
            "\"line.type_min_units\" must be a whole number from 10 to 1000"},
           {R"({"line": {"type_false_alarm": 0}})", "must be a probability above 0 and below 0.5"},
           {R"({"line": {"type_false_alarm": 0.5}})", "got 0.5"},
           {R"({"line": {"chart_units": 1}})", "\"line.chart_units\" must be a whole number from 2 to 10000"},
           {R"({"line": {"history": 3}})", "unknown key line.history"},
           {R"({"line": 3})", "\"line\" must be an object"}}) {
    Result<ServerConfig> bad = Read(text);
    ASSERT_FALSE(bad.ok()) << text;
    EXPECT_NE(bad.status().message().find(fragment), std::string::npos) << bad.status().message();
  }
  Result<ServerConfig> example =
      ReadConfigFile(ASTROCAL_SOURCE_DIR "/deploy/astrocal-server.json", ServerConfig{});
  ASSERT_TRUE(example.ok()) << example.status().message();
  EXPECT_EQ(example->line_type_history, 200);
  EXPECT_EQ(example->line_chart_units, 500);
}

// Issue 25, SPEC §17: acceptance.sigma_total_arcsec (one number or three), acceptance.allow_widened, and the
// verdicts' limits.stalled_after_s and limits.condition_due_increments, checked and named.
TEST(AcceptanceConfig, TheLimitsAreOneNumberOrThreeAndBadOnesAreNamed) {
  EXPECT_FALSE(ServerConfig{}.acceptance.any());  // default: every calibration may be accepted
  EXPECT_EQ(ServerConfig{}.limits.stalled_after_s, 60.0);
  Result<ServerConfig> three = Read(
      R"({"acceptance": {"sigma_total_arcsec": [5, 0, 4], "allow_widened": false},
          "limits": {"stalled_after_s": 30, "condition_due_increments": 20}})");
  ASSERT_TRUE(three.ok()) << three.status().message();
  EXPECT_NEAR(three->acceptance.sigma_total_rad.x() * so3::kRadToArcsec, 5.0, 1e-12);
  EXPECT_EQ(three->acceptance.sigma_total_rad.y(), 0.0);
  EXPECT_FALSE(three->acceptance.allow_widened);
  EXPECT_EQ(three->limits.stalled_after_s, 30.0);
  EXPECT_EQ(three->limits.condition_due_increments, 20);
  Result<ServerConfig> one = Read(R"({"acceptance": {"sigma_total_arcsec": 6}})");
  ASSERT_TRUE(one.ok()) << one.status().message();
  EXPECT_NEAR(one->acceptance.sigma_total_rad.z() * so3::kRadToArcsec, 6.0, 1e-12);
  EXPECT_TRUE(one->acceptance.allow_widened);
  for (const auto& [text, fragment] : std::vector<std::pair<std::string, std::string>>{
           {R"({"acceptance": {"sigma_total_arcsec": [3, 3]}})",
            "\"acceptance.sigma_total_arcsec\" must be one number or three"},
           {R"({"acceptance": {"sigma_total_arcsec": -2}})", "must be finite and not negative"},
           {R"({"acceptance": {"allow_widened": "yes"}})", "\"acceptance.allow_widened\" has the wrong type"},
           {R"({"acceptance": {"sigma": 3}})", "unknown key acceptance.sigma"},
           {R"({"acceptance": 3})", "\"acceptance\" must be an object"}}) {
    Result<ServerConfig> r = Read(text);
    ASSERT_FALSE(r.ok()) << text;
    EXPECT_NE(r.status().message().find(fragment), std::string::npos) << r.status().message();
  }
  for (const auto& [text, fragment] : std::vector<std::pair<std::string, std::string>>{
           {R"({"limits": {"stalled_after_s": 0.5}})", "limits.stalled_after_s must be in [1, 1e7] s"},
           {R"({"limits": {"condition_due_increments": 2000000}})",
            "limits.condition_due_increments must be in"}}) {
    Result<ServerConfig> r = Read(text);
    ASSERT_TRUE(r.ok()) << text;  // read; refused when the server checks its settings
    const Status st = r->Validate();
    EXPECT_NE(st.message().find(fragment), std::string::npos) << st.message();
  }
  Result<ServerConfig> example =
      ReadConfigFile(ASTROCAL_SOURCE_DIR "/deploy/astrocal-server.json", ServerConfig{});
  ASSERT_TRUE(example.ok()) << example.status().message();
  EXPECT_NEAR(example->acceptance.sigma_total_rad.y() * so3::kRadToArcsec, 10.0, 1e-12);
}

}  // namespace
}  // namespace astrocal::server
