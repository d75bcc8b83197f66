// The golden sessions of an independent generator (tests/data/golden, copied from shared/golden; see its
// README): noiseless truth, the independent implementation's figures for `paper`, and `single-axis`.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "astrocal/session/session_file.h"

namespace astrocal {
namespace {

using so3::kArcsecToRad;
using so3::kDegToRad;

const std::string kDir = std::string(ASTROCAL_TEST_DATA_DIR) + "/golden/";

// Each golden file is read once for the whole suite.
const session::SessionFile& Golden(const std::string& name) {
  static std::map<std::string, session::SessionFile> cache;
  auto it = cache.find(name);
  if (it == cache.end()) {
    auto file = session::ReadSessionFile(kDir + name + ".jsonl.gz");
    EXPECT_TRUE(file.ok()) << file.status().message();
    it = cache.emplace(name, std::move(file).value()).first;
  }
  return it->second;
}

Vector3d TruthBetaRad(const std::string& name) {
  std::ifstream in(kDir + name + ".truth.json");
  const auto j = nlohmann::json::parse(in);
  return Vector3d(j["beta_deg"][0], j["beta_deg"][1], j["beta_deg"][2]) * kDegToRad;
}

struct Solved {
  Result<Calibration> calibration;
  ConditionReport condition;
};

Solved Solve(const session::SessionFile& f, CalibrationOptions options = {}) {
  auto cal = IncrementalCalibration::Create(f.device, options);
  EXPECT_TRUE(cal.ok());
  const Status s = ReplaySession(f.epochs, f.imu, *cal);
  EXPECT_TRUE(s.ok()) << s.message();
  return {cal->Solve(), cal->condition()};
}

TEST(Golden, NoiselessRecoversTruthToAMilliArcsecond) {
  const Solved s = Solve(Golden("noiseless"));
  ASSERT_TRUE(s.calibration.ok()) << s.calibration.status().message();
  const Vector3d err = s.calibration->estimate.beta_rad - TruthBetaRad("noiseless");
  EXPECT_LT(err.cwiseAbs().maxCoeff(), 0.001 * kArcsecToRad) << err.transpose() / kArcsecToRad;
  EXPECT_EQ(s.calibration->estimate.summary.iterations, 6);
  EXPECT_NEAR(s.condition.eigenvalues[0], 0.18547, 1e-5);
  EXPECT_NEAR(s.condition.eigenvalues[1], 0.40897, 1e-5);
  EXPECT_NEAR(s.condition.eigenvalues[2], 0.58824, 1e-5);
}

TEST(Golden, PaperAgreesWithTheIndependentImplementation) {
  // The independent implementation solves Wahba with every star weighted alike (found by reproducing its
  // figures: with σ⁻² weights β moves by < 1″ and σ by ≈ 12 %); with equal weights we agree to 1e-8″.
  CalibrationOptions options;
  options.star_unit.weighting = StarWeighting::kEqual;
  const Solved s = Solve(Golden("paper"), options);
  ASSERT_TRUE(s.calibration.ok()) << s.calibration.status().message();
  const BetaEstimate& e = s.calibration->estimate;
  const Vector3d beta_independent_deg(31.996801111683304, -6.999415578944591, 11.999890581646165);
  const Vector3d sigma_independent_arcsec(3.517, 2.625, 4.864);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(e.beta_rad[i] / kDegToRad * 3600.0, beta_independent_deg[i] * 3600.0, 0.01) << i;
    EXPECT_NEAR(std::sqrt(e.P_beta_rad2(i, i)) / kArcsecToRad / sigma_independent_arcsec[i], 1.0, 0.01) << i;
  }
  EXPECT_EQ(e.summary.iterations, 6);
  EXPECT_NEAR(s.condition.eigenvalues[0], 0.18554, 1e-5);
  EXPECT_NEAR(s.condition.eigenvalues[1], 0.40922, 1e-5);
  EXPECT_NEAR(s.condition.eigenvalues[2], 0.58853, 1e-5);
  EXPECT_TRUE(s.condition.holds);
  EXPECT_EQ(s.condition.bundles.size(), 3u);  // the README: three axis bundles
  // Final residual RMS per MF axis (0.97, 1.06, 5.82)″.
  const Vector3d rms = s.calibration->validation.residual_rms_rad / kArcsecToRad;
  EXPECT_NEAR(rms[0], 0.97, 0.01);
  EXPECT_NEAR(rms[1], 1.06, 0.01);
  EXPECT_NEAR(rms[2], 5.82, 0.01);
  // The true error is several σ of the paper's P_β (SPEC §13): the residual-based σ does not cover it.
  const Vector3d err = (e.beta_rad - TruthBetaRad("paper")) / kArcsecToRad;
  EXPECT_NEAR(err[0], -11.5, 0.1);
  EXPECT_NEAR(err[1], 2.1, 0.1);
  EXPECT_NEAR(err[2], -0.4, 0.1);
}

TEST(Golden, PaperWithInverseVarianceWeightsIsCloseAndTighter) {
  CalibrationOptions equal;
  equal.star_unit.weighting = StarWeighting::kEqual;
  const Solved w = Solve(Golden("paper"));
  const Solved q = Solve(Golden("paper"), equal);
  ASSERT_TRUE(w.calibration.ok());
  ASSERT_TRUE(q.calibration.ok());
  const Vector3d d = (w.calibration->estimate.beta_rad - q.calibration->estimate.beta_rad) / kArcsecToRad;
  EXPECT_LT(d.cwiseAbs().maxCoeff(), 1.5) << d.transpose();
  for (int i = 0; i < 3; ++i)
    EXPECT_LT(w.calibration->validation.residual_rms_rad[i], q.calibration->validation.residual_rms_rad[i]);
}

TEST(Golden, VerticalFromEarthOrientationMatchesTheVerticalFromEnuAngles) {
  // Strip enu_deg: the vertical then comes from the site, t0_utc and ERFA (SPEC §5.2 [beyond]).
  session::SessionFile f = Golden("paper");
  for (EpochMeasurement& e : f.epochs) e.enu_rad.reset();
  CalibrationOptions options;
  const Solved erfa = Solve(f, options);
  const Solved enu = Solve(Golden("paper"), options);
  ASSERT_TRUE(erfa.calibration.ok());
  ASSERT_TRUE(enu.calibration.ok());
  EXPECT_EQ(erfa.calibration->epochs[0].vertical, VerticalSource::kEarthOrientation);
  EXPECT_EQ(enu.calibration->epochs[0].vertical, VerticalSource::kEnuAngles);
  const Vector3d d =
      (erfa.calibration->estimate.beta_rad - enu.calibration->estimate.beta_rad) / kArcsecToRad;
  EXPECT_LT(d.cwiseAbs().maxCoeff(), 0.01) << d.transpose();
  // And refraction is not negligible here: leaving it in moves β by more than that.
  CalibrationOptions none;
  none.star_unit.correct_refraction = false;
  const Solved raw = Solve(Golden("paper"), none);
  ASSERT_TRUE(raw.calibration.ok());
  EXPECT_GT(((raw.calibration->estimate.beta_rad - enu.calibration->estimate.beta_rad) / kArcsecToRad)
                .cwiseAbs()
                .maxCoeff(),
            0.1);
}

TEST(Golden, SingleAxisFailsTheCondition) {
  const Solved s = Solve(Golden("single-axis"));
  EXPECT_EQ(s.calibration.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_FALSE(s.condition.holds);
  EXPECT_NEAR(s.condition.eigenvalues[0], 0.00011, 1e-5);
  EXPECT_NEAR(s.condition.eigenvalues[2], 0.81815, 1e-5);
  EXPECT_EQ(s.condition.bundles.size(), 1u);
  EXPECT_NE(s.condition.advice.find("missing axis"), std::string::npos);
}

}  // namespace
}  // namespace astrocal
