// The golden sessions of an independent generator (tests/data/golden, copied from shared/golden; see its
// README): noiseless truth, the independent implementation's figures for `paper`, and `single-axis`.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "astrocal/core/calibration.h"
#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"

namespace astrocal {
namespace {

using so3::kArcsecToRad;
using so3::kDegToRad;

const std::string kDir = std::string(ASTROCAL_TEST_DATA_DIR) + "/golden/";

// Each golden file is read once for the whole suite.
const format::SessionFile& Golden(const std::string& name) {
  static std::map<std::string, format::SessionFile> cache;
  auto it = cache.find(name);
  if (it == cache.end()) {
    auto file = format::ReadSessionFile(kDir + name + ".jsonl.gz");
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

// The independent implementation's figures are those of the paper's estimator (SPEC §7.2–§7.3).
CalibrationOptions PaperOptions() {
  CalibrationOptions o;
  o.estimator.kind = EstimatorKind::kPaper;
  return o;
}

Solved Solve(const format::SessionFile& f, CalibrationOptions options = PaperOptions()) {
  auto cal = IncrementalCalibration::Create(f.device, options);
  EXPECT_TRUE(cal.ok());
  const Status s = ReplaySession(f.epochs, f.imu, *cal);
  EXPECT_TRUE(s.ok()) << s.message();
  return {cal->Solve(), cal->condition()};
}

TEST(Golden, NoiselessRecoversTruthToAMilliArcsecond) {
  const Solved s = Solve(Golden("noiseless"));
  ASSERT_TRUE(s.calibration.ok()) << s.calibration.status().message();
  const Vector3d err = BetaErrorRad(s.calibration->estimate.C_vf_to_mf, TruthBetaRad("noiseless"));
  EXPECT_LT(err.cwiseAbs().maxCoeff(), 0.001 * kArcsecToRad) << err.transpose() / kArcsecToRad;
  EXPECT_EQ(s.calibration->estimate.summary.iterations, 6);
  EXPECT_NEAR(s.condition.eigenvalues[0], 0.18547, 1e-5);
  EXPECT_NEAR(s.condition.eigenvalues[1], 0.40897, 1e-5);
  EXPECT_NEAR(s.condition.eigenvalues[2], 0.58824, 1e-5);
}

TEST(Golden, PaperAgreesWithTheIndependentImplementation) {
  // The independent implementation solves Wahba with every star weighted alike (found by reproducing its
  // figures: with σ⁻² weights β moves by < 1″ and σ by ≈ 12 %); with equal weights we agree to 1e-8″.
  CalibrationOptions options = PaperOptions();
  options.star_unit.weighting = StarWeighting::kEqual;
  const Solved s = Solve(Golden("paper"), options);
  ASSERT_TRUE(s.calibration.ok()) << s.calibration.status().message();
  const BetaEstimate& e = s.calibration->estimate;
  const Vector3d beta_independent_deg(31.996801111683304, -6.999415578944591, 11.999890581646165);
  const Vector3d sigma_independent_arcsec(3.517, 2.625, 4.864);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(e.beta_rad[i] / kDegToRad * 3600.0, beta_independent_deg[i] * 3600.0, 0.01) << i;
    EXPECT_NEAR(SigmaOf(e.P_beta_rad2)[i] / kArcsecToRad / sigma_independent_arcsec[i], 1.0, 0.01) << i;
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
  const Vector3d err = BetaErrorRad(e.C_vf_to_mf, TruthBetaRad("paper")) / kArcsecToRad;
  EXPECT_NEAR(err[0], -11.5, 0.1);
  EXPECT_NEAR(err[1], 2.1, 0.1);
  EXPECT_NEAR(err[2], -0.4, 0.1);
}

TEST(Golden, PaperWithInverseVarianceWeightsIsCloseAndTighter) {
  CalibrationOptions equal = PaperOptions();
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
  format::SessionFile f = Golden("paper");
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

// Issue 6: the Cramér–Rao bound of `paper` from the joint linearised model, against the independent
// computation quoted with the golden sessions: ≈ (3.2, 3.1, 2.8)″ with the systematics unknown, and
// (1.5, 1.0, 1.0)″ if they were known exactly.
TEST(Golden, CramerRaoBoundAgreesWithTheIndependentComputation) {
  const Solved s = Solve(Golden("paper"), CalibrationOptions{});
  ASSERT_TRUE(s.calibration.ok()) << s.calibration.status().message();
  ASSERT_TRUE(s.calibration->cramer_rao.has_value());
  const Vector3d unknown = s.calibration->cramer_rao->sigma_unknown_rad() / kArcsecToRad;
  const Vector3d known = s.calibration->cramer_rao->sigma_known_rad() / kArcsecToRad;
  const Vector3d unknown_independent(3.2, 3.1, 2.8), known_independent(1.5, 1.0, 1.0);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(unknown[i] / unknown_independent[i], 1.0, 0.1) << i << ": " << unknown.transpose();
    EXPECT_NEAR(known[i] / known_independent[i], 1.0, 0.1) << i << ": " << known.transpose();
  }
}

// The default estimator (batch) and its total covariance on `paper`; and the paper's estimate, whose
// residual-based P_β does not cover its error while the §13 total does.
TEST(Golden, TotalCovarianceCoversTheTrueErrorOfPaper) {
  const Solved s = Solve(Golden("paper"), CalibrationOptions{});
  ASSERT_TRUE(s.calibration.ok()) << s.calibration.status().message();
  const Vector3d truth = TruthBetaRad("paper");
  const BetaEstimate& batch = s.calibration->estimate;
  EXPECT_EQ(batch.estimator, "batch");
  const auto nees = [&](const BetaEstimate& e, const Matrix3d& P) {
    const Vector3d d = BetaErrorRad(e.C_vf_to_mf, truth);
    return d.dot(P.ldlt().solve(d));
  };
  constexpr double kChi2_3_99 = 11.34;
  const Vector3d err = BetaErrorRad(batch.C_vf_to_mf, truth) / kArcsecToRad;
  const Vector3d sigma = SigmaOf(batch.P_beta_total_rad2) / kArcsecToRad;
  for (int i = 0; i < 3; ++i) EXPECT_LT(std::abs(err[i]), 3.0 * sigma[i]) << err.transpose();
  EXPECT_LT(nees(batch, batch.P_beta_total_rad2), kChi2_3_99);
  // The batch is at the bound: its own covariance equals the Cramér–Rao bound at the estimate.
  const Matrix3d& crb = s.calibration->cramer_rao->P_beta_unknown_rad2;
  EXPECT_LT((batch.P_beta_total_rad2 - crb).norm(), 0.01 * crb.norm());
  ASSERT_TRUE(s.calibration->paper.has_value());
  const BetaEstimate& paper = *s.calibration->paper;
  EXPECT_GT(nees(paper, paper.P_beta_rad2), kChi2_3_99);
  EXPECT_LT(nees(paper, paper.P_beta_total_rad2), kChi2_3_99);
  // The batch is closer to the truth than the paper's estimate here (|err| 4.3″ against 12″).
  EXPECT_LT(BetaErrorRad(batch.C_vf_to_mf, truth).norm(), 0.5 * BetaErrorRad(paper.C_vf_to_mf, truth).norm());
}

// The batch with its constants not co-estimated: their effect goes to the total through the linearised model,
// which must then still cover the error, and cannot be tighter than the bound with them unknown.
TEST(Golden, BatchWithoutCoEstimationCarriesTheSystematicsInItsTotal) {
  CalibrationOptions options;
  options.estimator.batch_gyro_constants = false;
  options.estimator.batch_camera_errors = false;
  const Solved s = Solve(Golden("paper"), options);
  ASSERT_TRUE(s.calibration.ok()) << s.calibration.status().message();
  const BetaEstimate& e = s.calibration->estimate;
  EXPECT_TRUE(e.gyro_constants.size() == 0 && e.camera_errors_rad.empty());
  EXPECT_GT(e.P_beta_gyro_rad2.trace(), 0.0);
  EXPECT_GT(e.P_beta_camera_rad2.trace(), 0.0);
  EXPECT_LT((e.P_beta_total_rad2 - (e.P_beta_rad2 + e.P_beta_gyro_rad2 + e.P_beta_camera_rad2)).norm(),
            1e-9 * e.P_beta_total_rad2.norm());
  const Matrix3d& crb = s.calibration->cramer_rao->P_beta_unknown_rad2;
  for (int i = 0; i < 3; ++i) EXPECT_GE(e.P_beta_total_rad2(i, i), 0.99 * crb(i, i)) << i;
  const Vector3d d = BetaErrorRad(e.C_vf_to_mf, TruthBetaRad("paper"));
  EXPECT_LT(d.dot(e.P_beta_total_rad2.ldlt().solve(d)), 11.34);
}

TEST(Golden, EveryEstimatorRecoversNoiselessTruthFromItsOwnStart) {
  for (EstimatorKind kind : {EstimatorKind::kWeighted, EstimatorKind::kRobust, EstimatorKind::kBatch}) {
    CalibrationOptions options;
    options.estimator.kind = kind;
    const Solved s = Solve(Golden("noiseless"), options);
    ASSERT_TRUE(s.calibration.ok()) << EstimatorKindName(kind) << ": " << s.calibration.status().message();
    const Vector3d err = BetaErrorRad(s.calibration->estimate.C_vf_to_mf, TruthBetaRad("noiseless"));
    EXPECT_LT(err.cwiseAbs().maxCoeff(), 0.001 * kArcsecToRad)
        << EstimatorKindName(kind) << ": " << err.transpose() / kArcsecToRad;
    EXPECT_TRUE(s.calibration->estimate.outliers.empty()) << EstimatorKindName(kind);
  }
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
