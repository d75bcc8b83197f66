// Issue 6 in CI: a Monte Carlo small enough for a test (the `short` scenario, every error on), in which the
// default estimator's total covariance must be honest (mean NEES inside the χ² 95 % band) and its error at
// the Cramér–Rao bound; and time-sync faults injected into sessions, which the robust estimators find.
// The full table of docs/ACCURACY.md is a script (deploy/accuracy.sh), not a test.
#include <gtest/gtest.h>

#include <cstdio>

#include "astrocal/core/so3.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/monte_carlo.h"

namespace astrocal::sim {
namespace {

using so3::kArcsecToRad;

const EstimatorStatistics& Of(const MonteCarloReport& r, EstimatorKind kind) {
  for (const EstimatorStatistics& s : r.estimators)
    if (s.kind == kind) return s;
  static EstimatorStatistics none;
  ADD_FAILURE() << "no statistics for " << EstimatorKindName(kind);
  return none;
}

void Print(const MonteCarloReport& r) {
  for (const EstimatorStatistics& s : r.estimators)
    std::printf(
        "%-8s solved %d  RMS %.2f %.2f %.2f″  σ_total %.2f %.2f %.2f″  NEES %.2f (own %.2f) band [%.2f, %.2f]"
        "  RMS/bound %.2f %.2f %.2f  faults found %.0f %%\n",
        EstimatorKindName(s.kind), s.solved, s.rms_error_rad[0] / kArcsecToRad,
        s.rms_error_rad[1] / kArcsecToRad, s.rms_error_rad[2] / kArcsecToRad,
        s.mean_sigma_total_rad[0] / kArcsecToRad, s.mean_sigma_total_rad[1] / kArcsecToRad,
        s.mean_sigma_total_rad[2] / kArcsecToRad, s.mean_nees_total, s.mean_nees, s.nees_band_lo,
        s.nees_band_hi, s.rms_over_bound[0], s.rms_over_bound[1], s.rms_over_bound[2],
        100 * s.outliers_true_found);
}

TEST(Accuracy, DefaultEstimatorIsHonestAndAtTheBoundOnAHundredShortSessions) {
  MonteCarloOptions mc;
  mc.base.scenario = Scenario::kShort;
  mc.base.seed = 7001;
  mc.runs = 100;
  mc.threads = 2;
  mc.estimators = {EstimatorKind::kPaper, kDefaultEstimator};
  const MonteCarloReport r = RunMonteCarlo(mc, BuiltInSky());
  Print(r);
  const EstimatorStatistics& best = Of(r, kDefaultEstimator);
  EXPECT_EQ(best.solved, 100) << (best.failures.empty() ? "" : best.failures[0]);
  EXPECT_TRUE(best.NeesTotalInsideBand()) << best.mean_nees_total;
  for (int i = 0; i < 3; ++i) {
    // The RMS over 100 runs scatters by ≈ 7 % about its expectation; at the bound it is ≈ 1.
    EXPECT_LT(best.rms_over_bound[i], 1.2) << i;
    EXPECT_GT(best.inside_3sigma_total[i], 0.95) << i;
  }
  // The paper's residual-based P_β is not honest with these errors (SPEC §13); its total is.
  const EstimatorStatistics& paper = Of(r, EstimatorKind::kPaper);
  EXPECT_GT(paper.mean_nees, best.nees_band_hi);
  EXPECT_LT(paper.mean_nees_total, paper.mean_nees);
}

TEST(Accuracy, TimeSyncFaultsAreFoundAndDoNotPullBeta) {
  MonteCarloOptions mc;
  mc.base.scenario = Scenario::kShort;
  mc.base.seed = 8001;
  mc.base.outlier_epochs = 2;
  mc.base.outlier_arcsec = 40.0;
  mc.runs = 20;
  mc.threads = 2;
  mc.estimators = {EstimatorKind::kWeighted, EstimatorKind::kRobust, EstimatorKind::kBatch};
  const MonteCarloReport r = RunMonteCarlo(mc, BuiltInSky());
  Print(r);
  const EstimatorStatistics& weighted = Of(r, EstimatorKind::kWeighted);
  const EstimatorStatistics& robust = Of(r, EstimatorKind::kRobust);
  const EstimatorStatistics& batch = Of(r, EstimatorKind::kBatch);
  EXPECT_GE(robust.outliers_true_found, 0.9);
  EXPECT_GE(batch.outliers_true_found, 0.9);
  EXPECT_EQ(weighted.outliers_true_found, 0.0);  // the weighted estimator does not look for them
  // The faults pull the weighted estimate; the robust ones stay near the truth.
  EXPECT_LT(robust.rms_error_rad.norm(), 0.8 * weighted.rms_error_rad.norm());
  EXPECT_LT(batch.rms_error_rad.norm(), 0.8 * weighted.rms_error_rad.norm());
  // With the faulty epochs left out, the default estimator stays honest.
  EXPECT_TRUE(batch.NeesTotalInsideBand()) << batch.mean_nees_total;
}

}  // namespace
}  // namespace astrocal::sim
