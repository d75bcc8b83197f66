// `astrocal solve` as a station's script runs it: JSON keys, exit codes and messages are a contract.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"
#include "synthetic_session.h"

namespace astrocal {
namespace {

namespace fs = std::filesystem;

struct CliRun {
  int exit_code;
  std::string out, err;
};

std::string Slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

fs::path TempDir() {
  static const fs::path dir = [] {
    fs::path d = fs::temp_directory_path() / ("astrocal_cli_test_" + std::to_string(::getpid()));
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

CliRun Astrocal(const std::string& args) {
  const fs::path out = TempDir() / "stdout", err = TempDir() / "stderr";
  const std::string cmd =
      std::string(ASTROCAL_CLI) + " " + args + " >" + out.string() + " 2>" + err.string() + " </dev/null";
  const int status = std::system(cmd.c_str());
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, Slurp(out), Slurp(err)};
}

const std::string kGolden = std::string(ASTROCAL_TEST_DATA_DIR) + "/golden/";

TEST(SolveCli, GoldenPaperAsJson) {
  const CliRun r =
      Astrocal("solve " + kGolden + "paper.jsonl.gz --json --star-weights equal --estimator paper");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  for (const char* key : {"serial", "estimator", "beta_deg", "sigma_beta_arcsec", "P_beta_rad2", "P_clb_rad2",
                          "condition", "increments", "summary"})
    EXPECT_TRUE(j.contains(key)) << key;
  EXPECT_EQ(j["serial"], "GOLD-0002");
  EXPECT_EQ(j["estimator"], "paper");
  EXPECT_NEAR(j["beta_deg"][0].get<double>(), 31.996801111683304, 0.01 / 3600);
  EXPECT_NEAR(j["beta_deg"][1].get<double>(), -6.999415578944591, 0.01 / 3600);
  EXPECT_NEAR(j["beta_deg"][2].get<double>(), 11.999890581646165, 0.01 / 3600);
  EXPECT_NEAR(j["sigma_beta_arcsec"][0].get<double>(), 3.517, 0.035);
  EXPECT_EQ(j["P_beta_rad2"].size(), 3u);
  EXPECT_EQ(j["P_clb_rad2"][2].size(), 3u);
  EXPECT_TRUE(j["condition"]["holds"].get<bool>());
  EXPECT_NEAR(j["condition"]["min_eigenvalue"].get<double>(), 0.18554, 1e-5);
  EXPECT_EQ(j["condition"]["worst_axis_mf"].size(), 3u);
  EXPECT_EQ(j["condition"]["bundles"].size(), 3u);
  EXPECT_EQ(j["increments"]["used"], 72);
  EXPECT_EQ(j["increments"]["rejected"], 0);
  EXPECT_EQ(j["summary"]["iterations"], 6);
  EXPECT_EQ(j["summary"]["termination"], "converged");
  // Issue 6's keys: the total covariance of SPEC §13 beside the paper's P_β.
  ASSERT_EQ(j["P_beta_total_rad2"].size(), 3u);
  ASSERT_EQ(j["sigma_beta_total_arcsec"].size(), 3u);
  for (int i = 0; i < 3; ++i)
    EXPECT_GT(j["sigma_beta_total_arcsec"][i].get<double>(), j["sigma_beta_arcsec"][i].get<double>());
}

TEST(SolveCli, DefaultEstimatorIsTheBatchWithThePaperBesideIt) {
  const CliRun r = Astrocal("solve " + kGolden + "paper.jsonl.gz --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["estimator"], "batch");
  EXPECT_EQ(j["paper"]["estimator"], "paper");
  EXPECT_NEAR(j["paper"]["beta_deg"][0].get<double>(), 31.9967, 0.001);
  // The batch's σ is its total (the systematics are in its state) and it equals the Cramér–Rao bound.
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(j["sigma_beta_total_arcsec"][i].get<double>(), j["sigma_beta_arcsec"][i].get<double>(), 1e-9);
    EXPECT_NEAR(j["sigma_beta_total_arcsec"][i].get<double>(),
                j["cramer_rao"]["sigma_unknown_systematics_arcsec"][i].get<double>(), 0.05);
  }
  EXPECT_EQ(j["systematics"]["gyro_constants"].size(), 12u);
  EXPECT_EQ(j["systematics"]["camera_errors_arcsec"].size(), 3u);
  EXPECT_TRUE(j["outliers"].empty());
  // SPEC §15: the golden session agrees with its header's error model (a contract of keys).
  ASSERT_TRUE(j.contains("model_check"));
  EXPECT_TRUE(j["model_check"]["consistent"].get<bool>()) << j["model_check"]["advice"];
  EXPECT_FALSE(j["model_check"]["advice"].get<std::string>().empty());
  for (const auto& t : j["model_check"]["tests"])
    for (const char* key : {"group", "chi2", "dof", "p_value", "scale"}) EXPECT_TRUE(t.contains(key)) << key;
  EXPECT_EQ(j["model_check"]["tests"].size(), 7u);  // 3 gyro groups, 2 cameras, stars, gyro residuals
  for (const char* e : {"paper", "weighted", "robust", "batch"}) {
    const CliRun each = Astrocal("solve " + kGolden + "paper.jsonl.gz --json --estimator " + e);
    ASSERT_EQ(each.exit_code, 0) << e << ": " << each.err;
    EXPECT_EQ(nlohmann::json::parse(each.out)["estimator"], e);
  }
}

TEST(SolveCli, TextOutputShowsBetaSigmaAndCondition) {
  const CliRun r = Astrocal("solve " + kGolden + "noiseless.jsonl.gz --estimator paper");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  // 19.99999999930986° by the independent implementation: printed to 1e-9°.
  EXPECT_NE(r.out.find("ψ (yaw)   = +19.999999999°"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("ϑ (pitch) = -15.000000002°"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("condition  holds"), std::string::npos);
  EXPECT_NE(r.out.find("dead reckoning inside ±3σ"), std::string::npos);
}

TEST(SolveCli, SingleAxisExitsTwoWithoutBetaAndNamesTheMissingAxis) {
  const CliRun r = Astrocal("solve " + kGolden + "single-axis.jsonl.gz --json");
  EXPECT_EQ(r.exit_code, 2);
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_FALSE(j.contains("beta_deg"));
  EXPECT_FALSE(j["condition"]["holds"].get<bool>());
  EXPECT_NE(j["condition"]["advice"].get<std::string>().find("missing axis"), std::string::npos);
  EXPECT_NE(r.err.find("missing axis"), std::string::npos);
  const CliRun text = Astrocal("solve " + kGolden + "single-axis.jsonl.gz");
  EXPECT_EQ(text.exit_code, 2);
  EXPECT_EQ(text.out.find("β of VF"), std::string::npos);
}

format::SessionFile Synthetic() {
  testing::SyntheticOptions o;
  o.stars_per_camera = 5;
  return testing::SyntheticStation(o).Generate().file;
}

std::string Write(const format::SessionFile& s, const std::string& name) {
  const std::string path = (TempDir() / name).string();
  EXPECT_TRUE(format::WriteSessionFile(s, path).ok());
  return path;
}

TEST(SolveCli, BadInputExitsThreeWithTheLine) {
  const std::string good = Write(Synthetic(), "good.jsonl");
  EXPECT_EQ(Astrocal("solve " + good).exit_code, 0);
  // A non-unit vector on some line.
  std::string text = Slurp(good);
  const size_t at = text.find("\"b\":[");
  text.replace(at, 5, "\"b\":[0.5,");
  const std::string bad = (TempDir() / "bad.jsonl").string();
  std::ofstream(bad) << text;
  const CliRun r = Astrocal("solve " + bad);
  EXPECT_EQ(r.exit_code, 3);
  EXPECT_NE(r.err.find("line "), std::string::npos) << r.err;
  // Missing and truncated files, unknown estimator.
  EXPECT_EQ(Astrocal("solve " + (TempDir() / "none.jsonl").string()).exit_code, 3);
  const std::string cut = (TempDir() / "cut.jsonl").string();
  std::ofstream(cut) << Slurp(good).substr(0, 200000);
  const CliRun t = Astrocal("solve " + cut);
  EXPECT_EQ(t.exit_code, 3);
  EXPECT_NE(t.err.find("line"), std::string::npos);
  EXPECT_EQ(Astrocal("solve " + good + " --estimator magic").exit_code, 3);
  EXPECT_EQ(Astrocal("solve").exit_code, 3);
}

TEST(SolveCli, GapInsideAnIntervalIsBadInputUnlessAllowed) {
  format::SessionFile s = Synthetic();
  // Remove samples 30000..30009 (t ≈ 150 s), inside the interval of two epochs.
  ImuBlock tail;
  tail.first_k = 30010;
  tail.rho_rad.assign(s.imu[0].rho_rad.begin() + 30010, s.imu[0].rho_rad.end());
  s.imu[0].rho_rad.resize(30000);
  s.imu.push_back(tail);
  const std::string path = Write(s, "gap.jsonl.gz");
  const CliRun r = Astrocal("solve " + path);
  EXPECT_EQ(r.exit_code, 3);
  EXPECT_NE(r.err.find("k=30000..30009"), std::string::npos) << r.err;
  const CliRun allowed = Astrocal("solve " + path + " --allow-gaps --json");
  ASSERT_EQ(allowed.exit_code, 0) << allowed.err;
  const auto j = nlohmann::json::parse(allowed.out);
  EXPECT_EQ(j["increments"]["rejected"], 1);
  EXPECT_NE(j["increments"]["rejected_list"][0]["reason"].get<std::string>().find("k=30000..30009"),
            std::string::npos);
}

TEST(SolveCli, TooFewIncrementsAndDroppedEpochs) {
  format::SessionFile s = Synthetic();
  s.epochs.resize(2);
  s.epochs[1].stars.resize(1);  // dropped: one star
  const CliRun r = Astrocal("solve " + Write(s, "few.jsonl"));
  EXPECT_EQ(r.exit_code, 3);
  EXPECT_NE(r.err.find("too few increments"), std::string::npos) << r.err;
  EXPECT_NE(r.out.find("dropped epoch 2"), std::string::npos) << r.out;
}

// Issue 23: one star of σ 1e-15 rad made `solve` refuse the session as turning "about one axis only" (exit
// 2): its weight rounded away the other stars' say about the rotation about its line of sight (Wahba, SPEC
// §5.3), and that epoch's attitude turned ≈ 90° about it. At the floor the session solves to the truth; below
// it the file is refused at the edge, naming the line, the epoch, the star, the field, the range and why.
TEST(SolveCli, OneStarAtTheSigmaFloorSolvesToTheTruthAndBelowItIsRefusedWithTheFieldNamed) {
  testing::SyntheticOptions o;
  o.stars_per_camera = 5;
  o.star_sigma_rad = 2.0 * so3::kArcsecToRad;
  const testing::SyntheticStation station(o);
  testing::SyntheticSession session = station.Generate();
  EpochMeasurement& epoch = session.file.epochs[7];
  StarObservation& star = epoch.stars[0];
  ASSERT_EQ(star.camera_index, 0);  // VF: b = C_vf_gcrsᵀ r
  // A star as exact as its σ says: its true direction.
  star.b_cf = (station.C_mf_to_gcrs(epoch.t_s) * session.C_vf_to_mf).transpose() * star.r_gcrs;
  star.sigma_rad = kMinSigmaStarRad;
  const CliRun at_floor = Astrocal("solve " + Write(session.file, "floor.jsonl") + " --json");
  ASSERT_EQ(at_floor.exit_code, 0) << at_floor.err;
  const auto j = nlohmann::json::parse(at_floor.out);
  EXPECT_TRUE(j["condition"]["holds"].get<bool>());
  EXPECT_EQ(j["increments"]["rejected"], 0);
  for (int i = 0; i < 3; ++i) {
    const double error_arcsec = (j["beta_deg"][i].get<double>() - o.beta_rad[i] * so3::kRadToDeg) * 3600.0;
    const double sigma_arcsec = j["sigma_beta_total_arcsec"][i].get<double>();
    EXPECT_GT(sigma_arcsec, 0.0);
    EXPECT_LT(std::abs(error_arcsec), 3.0 * sigma_arcsec) << "angle " << i;
  }
  // The tester's σ: exit 3, the field named in the file's vocabulary (1e-15 rad = 2.06265e-10″).
  star.sigma_rad = 1e-15;
  const std::string below = Write(session.file, "below.jsonl");
  std::ifstream in(below);
  std::string line;
  int line_of_epoch = 0;
  for (int n = 1; std::getline(in, line); ++n)
    if (line.rfind("{\"type\":\"epoch\",\"n\":" + std::to_string(epoch.n) + ",", 0) == 0) line_of_epoch = n;
  ASSERT_GT(line_of_epoch, 1);
  const CliRun r = Astrocal("solve " + below);
  EXPECT_EQ(r.exit_code, 3) << r.err;
  EXPECT_NE(r.err.find("line " + std::to_string(line_of_epoch) + ": epoch " + std::to_string(epoch.n) +
                       ": star 0: \"sigma_arcsec\" is 2.06265e-10: a star's σ must be in [0.0041253, "
                       "2062.65)″; below 2e-08 rad (0.0041″) no star unit measures"),
            std::string::npos)
      << r.err;
  EXPECT_EQ(r.err.find("one axis"), std::string::npos) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
}

}  // namespace
}  // namespace astrocal

namespace astrocal {
namespace {

TEST(SimulateCli, WritesASessionThatSolvesAndPrintsOneLine) {
  const std::string path = (TempDir() / "sim.jsonl.gz").string();
  const CliRun r = Astrocal("simulate --scenario paper --seed 3 --noiseless --beta-deg 10 -20 30 -o " + path);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("73 epochs"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("stars per epoch"), std::string::npos);
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1);
  const CliRun s = Astrocal("solve " + path + " --json");
  ASSERT_EQ(s.exit_code, 0) << s.err;
  const auto j = nlohmann::json::parse(s.out);
  EXPECT_NEAR(j["beta_deg"][0].get<double>(), 10.0, 1e-9);
  EXPECT_NEAR(j["beta_deg"][1].get<double>(), -20.0, 1e-9);
  EXPECT_NEAR(j["beta_deg"][2].get<double>(), 30.0, 1e-9);
  ASSERT_TRUE(j.contains("truth_error_arcsec"));
  EXPECT_LT(std::abs(j["truth_error_arcsec"][0].get<double>()), 1e-4);
  // Same arguments, same bytes.
  const std::string again = (TempDir() / "sim2.jsonl.gz").string();
  ASSERT_EQ(
      Astrocal("simulate --scenario paper --seed 3 --noiseless --beta-deg 10 -20 30 -o " + again).exit_code,
      0);
  EXPECT_TRUE(Slurp(path) == Slurp(again));
}

TEST(SimulateCli, ErrorScaleMakesTheHeaderUnderstateAndSolveSaysSo) {
  const std::string path = (TempDir() / "cam20.jsonl.gz").string();
  ASSERT_EQ(Astrocal("simulate --scenario short --seed 5 --error-scale camera_alpha=20 -o " + path).exit_code,
            0);
  const CliRun s = Astrocal("solve " + path + " --json");
  ASSERT_EQ(s.exit_code, 0) << s.err;
  const auto m = nlohmann::json::parse(s.out)["model_check"];
  EXPECT_FALSE(m["consistent"].get<bool>());
  EXPECT_TRUE(m["widened"].get<bool>());
  EXPECT_NE(m["advice"].get<std::string>().find("stage-one errors look"), std::string::npos) << m["advice"];
  const CliRun text = Astrocal("solve " + path);
  EXPECT_NE(text.out.find("model check (SPEC §15) NOT consistent (σ widened)"), std::string::npos)
      << text.out;
  EXPECT_EQ(Astrocal("simulate --error-scale gyro=3 -o " + path).exit_code, 3);
  EXPECT_EQ(Astrocal("simulate --error-scale camera_alpha=x -o " + path).exit_code, 3);
}

TEST(SimulateCli, SingleAxisSessionIsRefusedBySolve) {
  const std::string path = (TempDir() / "single.jsonl").string();
  ASSERT_EQ(Astrocal("simulate --scenario single-axis --seed 1 --no-enu -o " + path).exit_code, 0);
  const CliRun s = Astrocal("solve " + path);
  EXPECT_EQ(s.exit_code, 2);
  EXPECT_NE(s.err.find("missing axis"), std::string::npos);
  EXPECT_EQ(Astrocal("simulate --scenario spiral -o " + path).exit_code, 3);
}

TEST(MonteCarloCli, ReportsErrorStatisticsAsJson) {
  const CliRun r = Astrocal("montecarlo --runs 4 --scenario paper --seed 11 --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["runs"], 4);
  EXPECT_EQ(j["solved"], 4);
  const auto& e = j["estimators"][0];
  EXPECT_EQ(e["estimator"], "paper");
  for (const char* key :
       {"mean_error_arcsec", "rms_error_arcsec", "mean_sigma_arcsec", "fraction_inside_3sigma"})
    EXPECT_EQ(e[key].size(), 3u) << key;
  EXPECT_GT(e["mean_nees"].get<double>(), 0.0);
  const double lo = e["nees_band_95"][0], hi = e["nees_band_95"][1];
  // χ²(12)/4 quantiles: 4.404/4 and 23.337/4 (tables); Wilson–Hilferty is within 1 % of them.
  EXPECT_NEAR(lo, 4.404 / 4, 0.02);
  EXPECT_NEAR(hi, 23.337 / 4, 0.05);
  // Every run failing (static) is exit 2.
  EXPECT_EQ(Astrocal("montecarlo --runs 2 --scenario static").exit_code, 2);
}

// `astrocal line` (SPEC §20.3): a small line's JSON keys and counts, and the slips it flags.
TEST(LineCliSim, ASmallLineReportsItsChecksChartsAndReCalibrationsAsJson) {
  const CliRun r = Astrocal(
      "line --scenario short --units 24 --wrong-units 2 --shift-after 16 --recalibrations 4 --slipped 2 "
      "--slip-arcsec 60 --baseline 12 --seed 5 --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["units"], 24);
  EXPECT_EQ(j["solved"], 24);
  EXPECT_EQ(j["type_check"]["judged"], 14);  // units 11–24: each has 10 or more before it
  EXPECT_EQ(j["type_check"]["wrong"], 2);
  EXPECT_EQ(j["type_check"]["good"], 12);
  EXPECT_EQ(j["type_check"]["good_before_shift"].get<int>() + j["type_check"]["good_after_shift"].get<int>(),
            12);
  EXPECT_NEAR(j["wrong_arcsec"].get<double>(), 180.0, 1e-9);
  ASSERT_EQ(j["per_unit"].size(), 24u);
  EXPECT_EQ(j["per_unit"][0]["serial"], "LINE-0001");
  EXPECT_EQ(j["per_unit"][0]["judged"], false);
  EXPECT_EQ(j["per_unit"][16]["shifted"], true);
  EXPECT_EQ(j["per_unit"][15]["shifted"], false);
  ASSERT_EQ(j["charts"]["rules"].size(), 16u);
  EXPECT_EQ(j["charts"]["rules"][0]["series"], "beta_psi_arcsec");
  EXPECT_EQ(j["charts"]["rules"][0]["moved"], true);
  EXPECT_EQ(j["charts"]["rules"][4]["moved"], false);
  ASSERT_EQ(j["charts"]["series"].size(), 4u);
  EXPECT_EQ(j["charts"]["series"][0]["values"].size(), 24u);
  // 60″ slips against σ of a difference ≈ 5″ per angle: both flagged, and what they moved by is the slip.
  EXPECT_EQ(j["recalibrations"]["slipped"], 2);
  EXPECT_EQ(j["recalibrations"]["slipped_flagged"], 2);
  for (const auto& c : j["recalibrations"]["units"]) {
    if (!c["slipped"].get<bool>()) continue;
    for (int a = 0; a < 3; ++a)
      EXPECT_NEAR(c["delta_arcsec"][a].get<double>(), c["true_slip_arcsec"][a].get<double>(), 25.0);
  }
  // Two lines: summed, with each rule's run lengths per line.
  const CliRun two = Astrocal(
      "line --scenario short --units 24 --wrong-units 0 --shift-after 16 --shift-arcsec 80 0 0 "
      "--recalibrations 0 "
      "--slipped 0 --baseline 12 --lines 2 --json");
  ASSERT_EQ(two.exit_code, 0) << two.err;
  const auto k = nlohmann::json::parse(two.out);
  EXPECT_EQ(k["lines"], 2);
  EXPECT_EQ(k["solved"], 48);
  EXPECT_EQ(k["charts"]["rules"][0]["units_to_see_shift"].size(), 2u);
  // An 80″ change (4σ of the type): the ψ chart's one-beyond-3σ sees it in both lines.
  EXPECT_EQ(k["charts"]["rules"][0]["never"], 0);
}

// Its refusals (exit 3, naming the option) and a line where no unit is solved (exit 2).
TEST(LineCli, BadOptionsAreRefusedNamingThemAndALineWithoutASolutionIsExitTwo) {
  const CliRun adaptive = Astrocal("line --scenario adaptive");
  EXPECT_EQ(adaptive.exit_code, 3);
  EXPECT_NE(adaptive.err.find("adaptive"), std::string::npos);
  const CliRun wrong = Astrocal("line --units 12 --wrong-units 3");
  EXPECT_EQ(wrong.exit_code, 3);
  EXPECT_NE(wrong.err.find("at most 2"), std::string::npos) << wrong.err;
  const CliRun slipped = Astrocal("line --recalibrations 2 --slipped 5");
  EXPECT_EQ(slipped.exit_code, 3);
  EXPECT_NE(slipped.err.find("--slipped 5"), std::string::npos) << slipped.err;
  // No unit solved (the static stand never turns): exit 2.
  EXPECT_EQ(
      Astrocal("line --scenario static --units 3 --wrong-units 0 --recalibrations 0 --slipped 0").exit_code,
      2);
}

}  // namespace
}  // namespace astrocal
