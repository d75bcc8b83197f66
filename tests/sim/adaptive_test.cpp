// Issue 16 (SPEC §16): the planner's prediction against what the simulated station then measures, the stop
// rule at a target and below the stand's floor, and the closed-loop station's noise streams.
#include "astrocal/sim/adaptive.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "astrocal/core/calibration.h"
#include "astrocal/core/planner.h"
#include "astrocal/core/so3.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/monte_carlo.h"
#include "sanitizer.h"

namespace astrocal::sim {
namespace {

using so3::kArcsecToRad;
using testing::FullOrUnderSanitizer;

void PrintSteps(const AdaptiveSession& r) {
  for (const AdaptiveStep& s : r.steps)
    std::printf("  t %5.0f s  σ_total (%.2f, %.2f, %.2f)″  %s\n", s.t_s,
                s.plan.sigma_total_rad[0] / kArcsecToRad, s.plan.sigma_total_rad[1] / kArcsecToRad,
                s.plan.sigma_total_rad[2] / kArcsecToRad, s.plan.reason.c_str());
}

// The bound the planner predicted after each hold against the bound of the session the station then
// measured (real stars of the catalogue, gyro samples with every error, the §4 integrator): the prediction
// uses the session's mean star pattern and noise-free samples of the planned turn.
TEST(Adaptive, ThePlannersPredictionIsWhatTheNextHoldMeasures) {
  SimulationOptions o;
  o.seed = 11;
  o.imu.period_s = FullOrUnderSanitizer(0.005, 0.02);  // ROBUSTNESS.md: a 50 Hz IMU under a sanitizer
  AdaptiveOptions a;
  a.planner.target_sigma_rad = Vector3d::Constant(2.9 * kArcsecToRad);
  const Result<AdaptiveSession> r = SimulateAdaptive(o, a, BuiltInSky());
  ASSERT_TRUE(r.ok()) << r.status().message();
  PrintSteps(*r);
  ASSERT_GE(r->steps.size(), 5u);
  int compared = 0;
  // From the fourth plan on, β is determined (two axes) and the hand-eye estimate is the linearisation point.
  for (size_t k = 3; k + 1 < r->steps.size(); ++k) {
    const Vector3d predicted = r->steps[k].plan.predicted_sigma_total_rad;
    const Vector3d measured = r->steps[k + 1].plan.sigma_total_rad;
    for (int i = 0; i < 3; ++i)
      EXPECT_NEAR(predicted[i] / measured[i], 1.0, 0.05) << "step " << k << " angle " << i;
    ++compared;
  }
  EXPECT_GE(compared, 2);
  // Each hold gains: the objective falls step by step.
  for (size_t k = 3; k + 1 < r->steps.size(); ++k)
    EXPECT_LT(r->steps[k + 1].plan.sigma_total_rad.norm(), r->steps[k].plan.sigma_total_rad.norm() * 1.001);

  // The last plan's σ (the bound at the hand-eye estimate) is what the batch estimator reports.
  auto cal = IncrementalCalibration::Create(r->session.device);
  ASSERT_TRUE(cal.ok());
  ASSERT_TRUE(ReplaySession(r->session.epochs, r->session.imu, *cal).ok());
  const Result<Calibration> solved = cal->Solve();
  ASSERT_TRUE(solved.ok()) << solved.status().message();
  const Vector3d stored = SigmaOf(solved->estimate.P_beta_total_rad2);
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(stored[i] / r->steps.back().plan.sigma_total_rad[i], 1.0, 0.02) << i;
  EXPECT_TRUE(r->stopped_by_planner) << r->stop_reason;
  for (int i = 0; i < 3; ++i) EXPECT_LE(stored[i], 2.9 * kArcsecToRad * 1.02) << i;
  // Every epoch says where the stand was, and the header describes it.
  ASSERT_TRUE(r->session.device.stand.has_value());
  for (const EpochMeasurement& e : r->session.epochs) ASSERT_TRUE(e.stand_rad.has_value()) << e.n;
}

TEST(Adaptive, BelowTheStandsFloorThePlannerSaysSoAndStopsOnTheGain) {
  SimulationOptions o;
  o.seed = 12;
  o.imu.period_s = FullOrUnderSanitizer(0.005, 0.02);  // ROBUSTNESS.md: a 50 Hz IMU under a sanitizer
  AdaptiveOptions a;
  a.planner.target_sigma_rad = Vector3d::Constant(1.0 * kArcsecToRad);
  a.max_minutes = 40.0;
  const Result<AdaptiveSession> r = SimulateAdaptive(o, a, BuiltInSky());
  ASSERT_TRUE(r.ok()) << r.status().message();
  PrintSteps(*r);
  ASSERT_FALSE(r->steps.empty());
  const HoldPlan& last = r->steps.back().plan;
  EXPECT_FALSE(last.target_reachable);
  // The skew misalignment alone (σ_φG = 3″) sets ≈ 2″ per axis (SPEC §14).
  for (int i = 0; i < 3; ++i) EXPECT_GT(last.floor_sigma_rad[i], 1.5 * kArcsecToRad) << i;
  EXPECT_NE(last.reason.find("cannot be reached"), std::string::npos) << last.reason;
  EXPECT_NE(last.reason.find("floor"), std::string::npos) << last.reason;
  // The floor is below what the session reached, and the session stopped on the gain before 40 min.
  for (int i = 0; i < 3; ++i) EXPECT_LT(last.floor_sigma_rad[i], last.sigma_total_rad[i]) << i;
  EXPECT_TRUE(r->stopped_by_planner) << r->stop_reason;
  EXPECT_TRUE(last.enough);
  EXPECT_LT(r->duration_s, 40.0 * 60.0);
}

TEST(Adaptive, ALongerScheduleKeepsItsFirstPartWithPrefixStableNoise) {
  SimulationOptions o;
  o.seed = 5;
  o.prefix_stable_noise = true;
  o.stand = StandSpec();
  o.segments = {HoldSegment(3, 7.5, 30.0)};
  const auto first = Station::Create(o)->Simulate(BuiltInSky());
  StandSegment turn;
  turn.kind = StandSegment::Kind::kTiltTurn;
  turn.amplitude_rad = 20.0 * so3::kDegToRad;
  turn.duration_s = 16.0;
  o.segments.push_back(turn);
  o.segments.push_back(HoldSegment(2, 7.5, 30.0));
  const auto longer = Station::Create(o)->Simulate(BuiltInSky());
  ASSERT_TRUE(first.ok() && longer.ok());
  ASSERT_EQ(first->epochs.size(), 3u);
  ASSERT_EQ(longer->epochs.size(), 5u);
  for (size_t e = 0; e < 3; ++e) {
    EXPECT_EQ(first->epochs[e].t_s, longer->epochs[e].t_s);
    ASSERT_EQ(first->epochs[e].stars.size(), longer->epochs[e].stars.size());
    for (size_t j = 0; j < first->epochs[e].stars.size(); ++j)
      EXPECT_EQ(first->epochs[e].stars[j].b_cf, longer->epochs[e].stars[j].b_cf);
  }
  const std::vector<Vector3d>& a = first->imu[0].rho_rad;
  const std::vector<Vector3d>& b = longer->imu[0].rho_rad;
  ASSERT_GT(b.size(), a.size());
  for (size_t k = 0; k < a.size(); ++k) ASSERT_EQ(a[k], b[k]) << "sample " << k;
  // The stand's angles on the epochs: the hold at tilt 0, then at the tilt turned to.
  EXPECT_NEAR((*longer->epochs[4].stand_rad)[1], 20.0 * so3::kDegToRad, 1e-12);
  EXPECT_EQ((*longer->epochs[0].stand_rad)[1], 0.0);
}

TEST(Adaptive, ThePlannerNeedsTheStandAndItsAngles) {
  SimulationOptions o;
  o.scenario = Scenario::kShort;
  const auto s = Station::Create(o)->Simulate(BuiltInSky());
  ASSERT_TRUE(s.ok());
  auto cal = IncrementalCalibration::Create(s->device);
  ASSERT_TRUE(cal.ok());
  ASSERT_TRUE(ReplaySession(s->epochs, s->imu, *cal).ok());
  const SessionView view{&cal->device(), cal->epochs(), cal->increments()};
  const Result<HoldPlan> plan = PlanNextHold(view, s->truth.C_vf_to_mf);
  ASSERT_FALSE(plan.ok());
  EXPECT_EQ(plan.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(plan.status().message().find("\"stand\""), std::string::npos) << plan.status().message();
  PlannerOptions bad;
  bad.hold_epochs = {0};
  DeviceDescription with_stand = cal->device();
  with_stand.stand = StandSpec();
  const SessionView view2{&with_stand, cal->epochs(), cal->increments()};
  const Result<HoldPlan> no_angles = PlanNextHold(view2, s->truth.C_vf_to_mf);
  ASSERT_FALSE(no_angles.ok());
  EXPECT_NE(no_angles.status().message().find("stand_deg"), std::string::npos)
      << no_angles.status().message();
  EXPECT_FALSE(PlanNextHold(view2, s->truth.C_vf_to_mf, bad).ok());
}

// The goal of issue 16 in CI's size: the same units as the paper schedule reach its σ_total in a third of
// its 36 minutes, and the σ stored after the adaptive stop is honest (NEES in the χ² band). The 100-run
// table of docs/ACCURACY.md §5 is the same command with --runs 100.
TEST(AdaptiveAccuracy, TheSameUnitsReachThePaperSigmaInAThirdOfItsTime) {
  MonteCarloOptions mc;
  mc.base.scenario = Scenario::kAdaptive;
  mc.base.seed = 301;
  mc.runs = 12;
  mc.threads = 2;
  mc.estimators = {kDefaultEstimator};
  mc.target_from_scenario = Scenario::kPaper;
  const MonteCarloReport r = RunMonteCarlo(mc, BuiltInSky());
  ASSERT_TRUE(r.adaptive.has_value());
  const AdaptiveStatistics& a = *r.adaptive;
  const EstimatorStatistics& batch = r.estimators.front();
  std::printf("median %.1f min, p90 %.1f min, reached %.0f %%, NEES %.2f [%.2f, %.2f]\n", a.median_minutes,
              a.p90_minutes, 100 * a.reached_target, batch.mean_nees_total, batch.nees_band_lo,
              batch.nees_band_hi);
  EXPECT_EQ(a.runs, 12);
  EXPECT_EQ(batch.solved, 12);
  EXPECT_LE(a.median_minutes, 12.0);  // the paper's schedule takes 36 min
  EXPECT_GE(a.reached_target, 0.9);
  EXPECT_EQ(a.stopped_by_planner, 1.0);
  EXPECT_TRUE(batch.NeesTotalInsideBand()) << batch.mean_nees_total;
}

}  // namespace
}  // namespace astrocal::sim
