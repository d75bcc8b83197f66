// SPEC §15 on simulated sessions with known truth: the model check of the default (batch) estimator passes
// sessions whose errors are as their header declares, and flags and widens sessions whose cameras' stage-one
// errors are 20× the declared σ (the `short` scenario, small enough for a test).
#include <gtest/gtest.h>

#include <cstdio>

#include "astrocal/sim/catalog.h"
#include "astrocal/sim/monte_carlo.h"

namespace astrocal::sim {
namespace {

MonteCarloReport RunShort(double camera_scale, uint64_t seed, int runs) {
  MonteCarloOptions mc;
  mc.base.scenario = Scenario::kShort;
  mc.base.seed = seed;
  mc.base.true_error_scale.camera_alpha = camera_scale;
  mc.runs = runs;
  mc.threads = 2;
  mc.estimators = {kDefaultEstimator};
  return RunMonteCarlo(mc, BuiltInSky());
}

TEST(ModelCheckSim, DeclaredErrorsPassAndUnderstatedCameraErrorsAreFlaggedAndWidened) {
  const MonteCarloReport right = RunShort(1.0, 8001, 40);
  const EstimatorStatistics& r = right.estimators.front();
  ASSERT_EQ(r.checked, 40);
  // At most 1 % of a right model's sessions are flagged: 40 sessions, ≤ 2 (P(≥ 3) ≈ 0.8 %).
  EXPECT_LE(r.flagged_fraction * 40, 2.0);
  EXPECT_TRUE(r.NeesTotalInsideBand()) << r.mean_nees_total;

  const MonteCarloReport wrong = RunShort(20.0, 8001, 40);
  const EstimatorStatistics& w = wrong.estimators.front();
  std::printf("camera errors 20×: flagged %.2f, NEES header's model %.2f, widened %.2f (band %.2f–%.2f)\n",
              w.flagged_fraction, w.mean_nees_declared, w.mean_nees_total, w.nees_band_lo, w.nees_band_hi);
  ASSERT_EQ(w.checked, 40);
  EXPECT_GE(w.flagged_fraction, 0.9);
  // The header's model is not honest with them, the widened one is (the band of 40 runs).
  EXPECT_GT(w.mean_nees_declared, w.nees_band_hi);
  EXPECT_TRUE(w.NeesTotalInsideBand()) << w.mean_nees_total;
}

}  // namespace
}  // namespace astrocal::sim
