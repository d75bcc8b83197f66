// A simulated production line (sim/line.h, issue 28 item 5) against its own truth: the units mounted wrong
// are found at their finish and the others are not (SPEC §19), the chart of the angle a fixture change moves
// sees it within a few units while the others are not moved (§20), and each slipped mount's re-calibration is
// flagged with the slip it had (§18). The `short` scenario keeps it a test; the suite LineSim (statistics of
// simulated lines) is left out of the sanitizer pass, as Accuracy.* is (docs/ROBUSTNESS.md); Line.* runs
// there.
#include "astrocal/sim/line.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "astrocal/core/estimator.h"
#include "astrocal/core/model_check.h"
#include "astrocal/core/so3.h"
#include "astrocal/sim/catalog.h"

namespace astrocal::sim {
namespace {

using so3::kArcsecToRad;
using so3::kRadToArcsec;

constexpr int kUnits = 80;
constexpr int kShiftFrom = 50;  // the fixture change after unit 50
constexpr double kMountingArcsec = 15.0;

LineOptions SmallLine(uint64_t seed) {
  LineOptions o;
  o.base.scenario = Scenario::kShort;
  o.base.seed = seed;
  o.units = kUnits;
  o.mounting_sigma_rad = kMountingArcsec * kArcsecToRad;
  o.wrong_units = SpreadIndices(3, 10, kUnits);
  o.wrong_rad = 0.05 * so3::kDegToRad;
  o.shift_from = kShiftFrom;
  o.shift_rad = Vector3d(40.0, 0.0, 0.0) * kArcsecToRad;  // 2.6σ of the type's ψ spread
  o.recalibrated = SpreadIndices(20, 0, kUnits);
  o.slipped = SpreadIndices(4, 0, 20);
  o.slip_rad = 40.0 * kArcsecToRad;
  o.type_history =
      200;  // every unit before (30 before unit 62 would hold the change's two modes: 6.9σ, p 0.002)
  o.chart_baseline = 30;
  o.threads = 2;
  return o;
}

const LineReport& Line() {
  static const LineReport report = RunLine(SmallLine(9001), BuiltInSky());
  return report;
}

TEST(LineSim, UnitsAreSpreadAndTheirTrueBetaScatterByTheMountingTolerance) {
  EXPECT_EQ(SpreadIndices(3, 10, 300), (std::vector<int>{82, 155, 227}));
  EXPECT_EQ(SpreadIndices(5, 0, 50), (std::vector<int>{8, 16, 25, 33, 41}));
  EXPECT_TRUE(SpreadIndices(3, 10, 10).empty());
  const LineReport& r = Line();
  ASSERT_EQ(r.units.size(), static_cast<size_t>(kUnits));
  // The mounting errors of the units mounted as their type's, before the change: σ 15″ per angle (48 units:
  // the sample σ within 25 %), mean 0 within 4σ/√n.
  const Vector3d mean_rad = LineOptions{}.base.beta_rad;
  for (int a = 0; a < 3; ++a) {
    double sum = 0.0, sum2 = 0.0;
    int n = 0;
    for (const LineUnit& u : r.units) {
      if (u.wrong || u.shifted) continue;
      const double d = (u.true_beta_rad[a] - mean_rad[a]) * kRadToArcsec;
      sum += d, sum2 += d * d, ++n;
    }
    const double sigma = std::sqrt(sum2 / n - (sum / n) * (sum / n));
    EXPECT_NEAR(sigma, kMountingArcsec, 0.25 * kMountingArcsec) << "angle " << a;
    EXPECT_LT(std::abs(sum / n), 4.0 * kMountingArcsec / std::sqrt(n)) << "angle " << a;
  }
  for (size_t i = 0; i < r.units.size(); ++i) {
    EXPECT_EQ(r.units[i].shifted, static_cast<int>(i) >= kShiftFrom);
    EXPECT_EQ(r.units[i].serial, "LINE-" + std::string(i + 1 < 10 ? "000" : "00") + std::to_string(i + 1));
  }
}

TEST(LineSim, EachUnitIsSolvedWithinItsOwnSigma) {
  const LineReport& r = Line();
  double nees = 0.0;
  int solved = 0;
  for (const LineUnit& u : r.units) {
    ASSERT_TRUE(u.solved) << u.serial << ": " << u.error;
    const Vector3d e = EulerAngleDifferenceRad(u.beta_rad, u.true_beta_rad);
    nees += e.dot(u.P_total_rad2.ldlt().solve(e));
    ++solved;
  }
  // The mean NEES of 80 honest estimates: 3 within its 99 % band (χ²₂₄₀/80: 2.4–3.7).
  EXPECT_GT(nees / solved, 2.3);
  EXPECT_LT(nees / solved, 3.8);
}

TEST(LineSim, TheUnitsMountedWrongAreFlaggedAndTheOthersAreNot) {
  const LineReport& r = Line();
  // Units 0–9 have fewer than 10 others before them: not judged; every later one is, against all before it.
  EXPECT_EQ(r.counts.judged, kUnits - 10);
  for (int i = 0; i < kUnits; ++i) {
    const LineUnit& u = r.units[static_cast<size_t>(i)];
    EXPECT_EQ(u.check.units, i) << u.serial;
    EXPECT_EQ(std::isfinite(u.check.distance_sigma), i >= 10) << u.serial;
  }
  // 180″ against a spread of ≈ 16″: each far out, and flagged unless the few others before it (27 for the
  // first) leave its T² too few degrees of freedom (a 6.6σ unit among 15 others has p = 0.002): at least 2.
  EXPECT_EQ(r.counts.wrong, 3);
  EXPECT_GE(r.counts.wrong_flagged, 2);
  for (int i : SpreadIndices(3, 10, kUnits)) {
    const LineUnit& u = r.units[static_cast<size_t>(i)];
    EXPECT_TRUE(u.wrong);
    EXPECT_GT(u.check.distance_sigma, 5.0) << u.serial;
  }
  EXPECT_TRUE(r.units[static_cast<size_t>(SpreadIndices(3, 10, kUnits).back())].check.outside);  // 62 others
  // At the 0.1 % level, 38 units mounted as their type's before the change: P(2 or more false alarms) < 0.1
  // %. After it they are 40″ (≈ 2.6σ of ψ) from a type mostly before it, and may be seen outside it: not
  // counted.
  EXPECT_EQ(r.counts.good, kUnits - 10 - 3);
  EXPECT_EQ(r.counts.good_before_shift, kShiftFrom - 10 - 2);
  EXPECT_LE(r.counts.good_flagged_before_shift, 1);
  EXPECT_EQ(r.counts.good_before_shift + r.counts.good_after_shift, r.counts.good);
  EXPECT_EQ(r.counts.good_after_shift,
            kUnits - kShiftFrom - 1);  // one of the three is after the change (unit 62)
}

TEST(LineSim, TheChartOfTheAngleTheFixtureMovedSeesItWithinAFewUnits) {
  const LineReport& r = Line();
  ASSERT_EQ(r.charts.size(), 4u);
  ASSERT_EQ(r.chart_units.size(), static_cast<size_t>(kUnits));
  EXPECT_EQ(r.charts[0].series, "beta_psi_arcsec");
  EXPECT_EQ(r.charts[0].chart.baseline, 30);
  // The unit mounted wrong among the first 30 (unit 27) is left out of every chart's limits, and only it.
  for (const TypeChart& c : r.charts)
    EXPECT_EQ(c.chart.baseline_excluded, (std::vector<int>{27})) << c.series;
  ASSERT_EQ(r.rules.size(), 16u);
  int first_seen = -1;
  for (const LineRuleFigures& f : r.rules) {
    EXPECT_EQ(f.moved, f.series == "beta_psi_arcsec") << f.series;
    if (f.units_to_see_shift > 0) {
      EXPECT_EQ(f.first_unit_seeing_shift, kShiftFrom + f.units_to_see_shift - 1);
      EXPECT_FALSE(r.units[static_cast<size_t>(f.first_unit_seeing_shift)].wrong);
    }
    if (f.moved && f.units_to_see_shift > 0 && (first_seen < 0 || f.units_to_see_shift < first_seen))
      first_seen = f.units_to_see_shift;
  }
  std::printf("the ψ chart sees a 2.6σ fixture change after %d units\n", first_seen);
  // A 2.6σ shift: two of three beyond 2σ has P ≈ 0.6 per unit pair; within 10 units all but surely.
  ASSERT_GT(first_seen, 0);
  EXPECT_LE(first_seen, 10);
  // The mean of the ψ chart after the change, less its centre (the first 30 units' mean), is the change,
  // within 4σ of the two means' difference (the type's ψ spread ≈ 16″).
  const IndividualsChart& psi = r.charts[0].chart;
  double after = 0.0;
  int n = 0;
  for (size_t k = 0; k < psi.values.size(); ++k)
    if (r.chart_units[k] >= kShiftFrom && !r.units[static_cast<size_t>(r.chart_units[k])].wrong)
      after += psi.values[k], ++n;
  EXPECT_NEAR(after / n - psi.center, 40.0, 4.0 * 16.0 * std::sqrt(1.0 / n + 1.0 / 30.0));
}

TEST(LineSim, EverySlippedMountIsFlaggedWithTheSlipItHad) {
  const LineReport& r = Line();
  ASSERT_EQ(r.recalibrations.size(), 20u);
  EXPECT_EQ(r.counts.slipped, 4);
  EXPECT_EQ(r.counts.slipped_flagged, 4);  // 40″ against σ of a difference ≈ 5″ per angle: 8σ
  EXPECT_LE(r.counts.steady_flagged, 1);   // 16 at 0.1 %
  for (const LineRecalibration& c : r.recalibrations) {
    ASSERT_TRUE(c.solved) << c.error;
    EXPECT_EQ(c.change.from_version, 1);
    EXPECT_NEAR(c.true_slip_rad.norm() * kRadToArcsec, c.slipped ? 40.0 : 0.0, 1e-9);
    // The difference the check saw is the slip, within 4σ of each angle.
    for (int a = 0; a < 3; ++a)
      EXPECT_NEAR(c.change.delta_rad[a], c.true_slip_rad[a], 4.0 * c.change.sigma_rad[a])
          << r.units[static_cast<size_t>(c.unit)].serial << " angle " << a;
  }
}

// P(χ'²₃(λ) > x), the non-central χ² tail, by its Poisson mixture of central ones (an independent formula).
double NoncentralChiSquare3Tail(double lambda, double x) {
  double cdf = 0.0, weight = std::exp(-lambda / 2.0);
  for (int j = 0; j < 200; ++j) {
    cdf += weight * ChiSquareCdf(3.0 + 2.0 * j, x);
    weight *= lambda / 2.0 / (j + 1);
  }
  return 1.0 - cdf;
}

// How often a 15″ slip is flagged, against the power the two calibrations' own P_β,total give it: each slip's
// distance² is non-central χ²₃ with λ = sᵀ(P₁ + P₂)⁻¹s, so the flagged count is Σ P(χ'²₃(λ) > 16.27) ± its
// binomial spread, when P_β,total is honest.
TEST(LineSim, SlippedMountsAreFlaggedAsOftenAsTheirCovariancesSay) {
  LineOptions o = SmallLine(9300);
  o.units = 200;
  o.wrong_units.clear();
  o.shift_from = -1;
  o.recalibrated = SpreadIndices(o.units, 0, o.units);
  o.slipped = o.recalibrated;
  o.slip_rad = 15.0 * kArcsecToRad;
  o.type_history = 0;  // (no type check: only the re-calibrations are read here)
  const LineReport r = RunLine(o, BuiltInSky());
  ASSERT_EQ(r.counts.slipped, o.units);
  double expected = 0.0, variance = 0.0;
  for (const LineRecalibration& c : r.recalibrations) {
    const LineUnit& first = r.units[static_cast<size_t>(c.unit)];
    const Matrix3d P = first.P_total_rad2 + c.P_total_rad2;
    const double lambda = c.true_slip_rad.dot(P.ldlt().solve(c.true_slip_rad));
    const double p = NoncentralChiSquare3Tail(lambda, ChiSquareQuantileExact(3.0, 0.999));
    expected += p, variance += p * (1.0 - p);
  }
  std::printf("15″ slips flagged: %d of %d; their covariances say %.1f ± %.1f\n", r.counts.slipped_flagged,
              r.counts.slipped, expected, std::sqrt(variance));
  EXPECT_NEAR(r.counts.slipped_flagged, expected, 4.0 * std::sqrt(variance) + 1.0);
}

TEST(Line, TheSameLineOnOneThreadOrTwoGivesTheSameNumbers) {
  LineOptions o = SmallLine(9100);
  o.base.imu.period_s = 0.02;  // a 50 Hz IMU: the same code on a quarter of the samples (it runs under ASan)
  o.units = 14;
  o.wrong_units = {12};
  o.shift_from = 13;
  o.recalibrated = {3, 7};
  o.slipped = {1};
  o.threads = 1;
  const LineReport one = RunLine(o, BuiltInSky());
  o.threads = 2;
  const LineReport two = RunLine(o, BuiltInSky());
  ASSERT_EQ(one.units.size(), two.units.size());
  const auto same = [](double x, double y) { return x == y || (std::isnan(x) && std::isnan(y)); };
  for (size_t i = 0; i < one.units.size(); ++i) {
    EXPECT_EQ(one.units[i].beta_rad, two.units[i].beta_rad) << i;
    EXPECT_TRUE(same(one.units[i].check.distance_sigma, two.units[i].check.distance_sigma)) << i;
  }
  EXPECT_TRUE(std::isfinite(one.units[12].check.distance_sigma));  // (units 10 and up are judged)
  EXPECT_EQ(one.recalibrations[1].change.distance_sigma, two.recalibrations[1].change.distance_sigma);
}

TEST(Line, ManyLinesAreSummedAndTheirRunLengthsReadAsQuantiles) {
  LineReport a, b;
  a.units.resize(6);
  b.units.resize(6);
  a.units[1].wrong = true;
  for (LineReport* r : {&a, &b}) {
    r->chart_units = {0, 1, 2, 3, 4, 5};
    r->counts.judged = 5, r->counts.good = 4, r->counts.good_flagged = 1, r->counts.slipped = 2;
    r->counts.slipped_flagged = 1;
  }
  LineRuleFigures f;
  f.series = "beta_psi_arcsec";
  f.moved = true;
  f.units_to_see_shift = 2;
  f.false_signals_before = 1;
  a.rules = {f};
  f.units_to_see_shift = -1;
  b.rules = {f};
  LinesSummary s = SummarizeLines({a, b}, 3);
  EXPECT_EQ(s.lines, 2);
  EXPECT_EQ(s.counts.judged, 10);
  EXPECT_EQ(s.counts.good_flagged, 2);
  EXPECT_EQ(s.counts.slipped_flagged, 2);
  ASSERT_EQ(s.rules.size(), 1u);
  EXPECT_EQ(s.rules[0].units_to_see_shift, (std::vector<int>{2, -1}));
  EXPECT_EQ(s.rules[0].never, 1);
  EXPECT_EQ(s.rules[0].median, 2.0);
  EXPECT_EQ(s.rules[0].false_signals_before, 2);
  EXPECT_EQ(s.rules[0].units_before, 2 + 3);  // units 0–2 of each, less a's unit mounted wrong
  a.rules[0].units_to_see_shift = 4;
  b.rules[0].units_to_see_shift = 10;
  LineReport c = b;
  c.rules[0].units_to_see_shift = 6;
  s = SummarizeLines({a, b, c}, 3);
  EXPECT_EQ(s.rules[0].median, 6.0);
  EXPECT_NEAR(s.rules[0].p10, 4.4, 1e-12);  // 4 + 0.2 × (6 − 4)
  EXPECT_NEAR(s.rules[0].p90, 9.2, 1e-12);  // 6 + 0.8 × (10 − 6)
}

}  // namespace
}  // namespace astrocal::sim
