// SPEC §20 (issue 28, item 4): the individuals chart's limits against their formulas on a series whose moving
// ranges are known, and each Western Electric rule on hand-made series: firing at the point that completes
// its pattern, and not on the patterns one short of it.
#include "astrocal/core/control_chart.h"

#include <gtest/gtest.h>

#include <cmath>

namespace astrocal {
namespace {

// 20 points alternating ±1: every moving range 2, so σ = 2/1.128 and the centre 0; no rule can fire on them.
std::vector<double> Calm() {
  std::vector<double> x;
  for (int i = 0; i < 20; ++i) x.push_back(i % 2 ? -1.0 : 1.0);
  return x;
}
constexpr double kSigma = 2.0 / 1.128;

// The chart of the calm points then `tail` (in units of σ), its limits from the calm points alone.
IndividualsChart With(const std::vector<double>& tail) {
  std::vector<double> x = Calm();
  for (double k : tail) x.push_back(k * kSigma);
  return MakeIndividualsChart(x, 20);
}

const RuleFiring* Fired(const IndividualsChart& c, ChartRule rule) {
  for (const RuleFiring& r : c.fired)
    if (r.rule == rule) return &r;
  return nullptr;
}

TEST(ControlChart, TheLimitsAreTheIndividualsChartsFormulas) {
  const IndividualsChart c = MakeIndividualsChart(Calm());
  EXPECT_EQ(c.baseline, 20);
  EXPECT_NEAR(c.center, 0.0, 1e-15);
  EXPECT_NEAR(c.mr_center, 2.0, 1e-15);
  EXPECT_NEAR(c.mr_upper, 3.267 * 2.0, 1e-12);
  EXPECT_NEAR(c.sigma, kSigma, 1e-12);
  EXPECT_NEAR(c.upper, 3 * kSigma, 1e-12);
  EXPECT_NEAR(c.lower, -3 * kSigma, 1e-12);
  EXPECT_TRUE(std::isnan(c.moving_ranges[0]));
  EXPECT_EQ(c.moving_ranges[5], 2.0);
  EXPECT_TRUE(c.fired.empty());
  // A baseline of the first points only: the later ones do not move the limits.
  const IndividualsChart later = With({10, 10, 10});
  EXPECT_NEAR(later.center, 0.0, 1e-15);
  EXPECT_NEAR(later.sigma, kSigma, 1e-12);
  // Too few points for limits: none, and no rule.
  const IndividualsChart one = MakeIndividualsChart({4.0});
  EXPECT_TRUE(std::isnan(one.sigma));
  EXPECT_TRUE(one.fired.empty());
}

// A unit mounted wrong among the baseline's (point 5 at 40 instead of −1): the first limits (centre 41/20,
// MR̄ = (17 × 2 + 2 × 39)/19) have it beyond 3σ; it is left out with its two moving ranges and the limits made
// again from the other 19 points and 17 ranges: centre 1/19, MR̄ = 2, the calm points' σ. It still fires.
TEST(ControlChart, APointBeyondTheBaselinesLimitsIsLeftOutOfThem) {
  std::vector<double> x = Calm();
  x[5] = 40.0;
  const IndividualsChart c = MakeIndividualsChart(x, 20);
  EXPECT_EQ(c.baseline_excluded, (std::vector<int>{5}));
  EXPECT_NEAR(c.center, 1.0 / 19.0, 1e-15);
  EXPECT_NEAR(c.mr_center, 2.0, 1e-15);
  EXPECT_NEAR(c.sigma, kSigma, 1e-12);
  ASSERT_NE(Fired(c, ChartRule::kBeyond3Sigma), nullptr);
  EXPECT_EQ(Fired(c, ChartRule::kBeyond3Sigma)->points, (std::vector<int>{5}));
  // None beyond: nothing left out (the calm points), and the limits as their formulas.
  EXPECT_TRUE(MakeIndividualsChart(Calm()).baseline_excluded.empty());
  // Two wrong units, the second found only once the first is left out (40 widens the first limits past 12).
  x[12] = 12.0;
  const IndividualsChart two = MakeIndividualsChart(x, 20);
  EXPECT_EQ(two.baseline_excluded, (std::vector<int>{5, 12}));
  EXPECT_NEAR(two.mr_center, 2.0, 1e-15);
}

TEST(ControlChart, EachRuleFiresWhereItsPatternIsCompleteAndNotOneShortOfIt) {
  // Rule 1: one point beyond 3σ (index 20 + 2).
  const IndividualsChart r1 = With({0.5, -0.5, 3.2, 0.1});
  ASSERT_NE(Fired(r1, ChartRule::kBeyond3Sigma), nullptr);
  EXPECT_EQ(Fired(r1, ChartRule::kBeyond3Sigma)->first, 22);
  EXPECT_EQ(Fired(r1, ChartRule::kBeyond3Sigma)->count, 1);
  EXPECT_EQ(Fired(With({0.5, -0.5, 2.9, 0.1}), ChartRule::kBeyond3Sigma), nullptr);
  // Rule 2: two of three beyond 2σ on one side: complete at the second.
  const IndividualsChart r2 = With({2.5, 0.0, 2.2, 0.0});
  ASSERT_NE(Fired(r2, ChartRule::kTwoOfThree2Sigma), nullptr);
  EXPECT_EQ(Fired(r2, ChartRule::kTwoOfThree2Sigma)->first, 22);
  EXPECT_EQ(Fired(With({2.5, 0.0, -2.2, 0.0}), ChartRule::kTwoOfThree2Sigma), nullptr);  // opposite sides
  EXPECT_EQ(Fired(With({2.5, 0.0, 0.0, 2.2}), ChartRule::kTwoOfThree2Sigma), nullptr);   // two of four
  EXPECT_EQ(Fired(With({2.5, 0.0, 0.0, 2.2}), ChartRule::kBeyond3Sigma), nullptr);
  // Rule 3: four of five beyond 1σ on one side: complete at the fourth such point.
  const IndividualsChart r3 = With({-1.5, -1.2, 0.3, -1.8, -1.1, 0.0});
  ASSERT_NE(Fired(r3, ChartRule::kFourOfFive1Sigma), nullptr);
  EXPECT_EQ(Fired(r3, ChartRule::kFourOfFive1Sigma)->first, 24);
  EXPECT_EQ(Fired(r3, ChartRule::kTwoOfThree2Sigma), nullptr);
  EXPECT_EQ(Fired(With({-1.5, -1.2, 0.3, 0.3, -1.8, -1.1}), ChartRule::kFourOfFive1Sigma), nullptr);
  // Rule 4: eight in a row on one side (the calm points end on −1: the eighth above is index 27).
  const IndividualsChart r4 = With({0.4, 0.2, 0.9, 0.1, 0.3, 0.6, 0.2, 0.5, 0.3});
  ASSERT_NE(Fired(r4, ChartRule::kEightOnOneSide), nullptr);
  EXPECT_EQ(Fired(r4, ChartRule::kEightOnOneSide)->first, 27);
  EXPECT_EQ(Fired(r4, ChartRule::kEightOnOneSide)->count, 2);  // the ninth completes another eight
  EXPECT_EQ(Fired(r4, ChartRule::kEightOnOneSide)->points, (std::vector<int>{27, 28}));
  EXPECT_EQ(r4.fired.size(), 1u);
  EXPECT_EQ(Fired(With({0.4, 0.2, 0.9, 0.1, 0.3, 0.6, 0.2, -0.5, 0.3}), ChartRule::kEightOnOneSide), nullptr);
  EXPECT_STREQ(ChartRuleName(ChartRule::kFourOfFive1Sigma), "four_of_five_beyond_1_sigma");
}

// A shift of the whole process by 1.5σ after point 100 (a fixture changed): the eight-in-a-row rule sees it
// within a few points, long before one point crosses 3σ by chance.
TEST(ControlChart, AShiftOfTheProcessIsSeenSoonAfterItByTheRunRules) {
  std::vector<double> x;
  uint64_t state = 88172645463325252ull;  // xorshift: a fixed series, independent of the library
  const auto uniform = [&] {
    state ^= state << 13, state ^= state >> 7, state ^= state << 17;
    return (state >> 11) * (1.0 / 9007199254740992.0);
  };
  for (int i = 0; i < 160; ++i) {
    double z = 0;  // a normal point: the sum of 12 uniforms less 6
    for (int k = 0; k < 12; ++k) z += uniform();
    x.push_back(z - 6.0 + (i >= 100 ? 1.5 : 0.0));
  }
  const IndividualsChart c = MakeIndividualsChart(x, 100);
  const RuleFiring* run = Fired(c, ChartRule::kEightOnOneSide);
  const RuleFiring* four = Fired(c, ChartRule::kFourOfFive1Sigma);
  ASSERT_TRUE(run != nullptr || four != nullptr);
  const int first = std::min(run ? run->first : 1000, four ? four->first : 1000);
  EXPECT_GE(first, 100);
  EXPECT_LT(first, 125) << "a 1.5σ shift is seen within 25 points";
  std::printf("the shift after point 100 seen at point %d (eight on one side %d, four of five %d)\n", first,
              run ? run->first : -1, four ? four->first : -1);
}

}  // namespace
}  // namespace astrocal
