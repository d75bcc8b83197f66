// SPEC §20 [beyond]: control charts of a unit type.
#include "astrocal/core/control_chart.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace astrocal {

namespace {
constexpr double kD2 = 1.128;  // E of the range of two normal points over σ
constexpr double kD4 = 3.267;  // the moving range's upper limit over MR̄ (for ranges of two)
constexpr double kNoValue = std::numeric_limits<double>::quiet_NaN();
}  // namespace

const char* ChartRuleName(ChartRule rule) {
  switch (rule) {
    case ChartRule::kBeyond3Sigma:
      return "beyond_3_sigma";
    case ChartRule::kTwoOfThree2Sigma:
      return "two_of_three_beyond_2_sigma";
    case ChartRule::kFourOfFive1Sigma:
      return "four_of_five_beyond_1_sigma";
    case ChartRule::kEightOnOneSide:
      return "eight_on_one_side";
  }
  return "unknown";
}

IndividualsChart MakeIndividualsChart(const std::vector<double>& values, int baseline,
                                      const std::vector<int>& leave_out) {
  IndividualsChart c;
  c.values = values;
  const int n = static_cast<int>(values.size());
  c.moving_ranges.assign(n, kNoValue);
  for (int i = 1; i < n; ++i) c.moving_ranges[i] = std::abs(values[i] - values[i - 1]);
  c.baseline = baseline <= 0 || baseline > n ? n : baseline;
  if (c.baseline < 2) {
    c.center = c.baseline == 1 ? values[0] : kNoValue;
    c.sigma = c.lower = c.upper = c.mr_center = c.mr_upper = kNoValue;
    return c;
  }
  // §20.1: the limits from the baseline's points, revised: a point beyond them is left out (with the moving
  // ranges it is in) and the limits made again, until none is; so that a unit mounted wrong among the first
  // does not widen the limits that are to show the others.
  std::vector<bool> kept(static_cast<size_t>(c.baseline), true);
  for (int i : leave_out)
    if (i >= 0 && i < c.baseline) kept[i] = false;
  for (;;) {
    double sum = 0.0, mr = 0.0;
    int points = 0, ranges = 0;
    for (int i = 0; i < c.baseline; ++i) {
      if (!kept[i]) continue;
      sum += values[i], ++points;
      if (i > 0 && kept[i - 1]) mr += c.moving_ranges[i], ++ranges;
    }
    if (ranges == 0) {  // (left out so many that no two neighbours are left: the limits from all)
      if (std::find(kept.begin(), kept.end(), false) == kept.end()) break;
      kept.assign(kept.size(), true);
      continue;
    }
    const double center = sum / points, mr_center = mr / ranges, sigma = mr_center / kD2;
    c.center = center;
    c.mr_center = mr_center;
    c.sigma = sigma;
    // Which would be left out; stop when none, or when leaving them out leaves no moving range.
    std::vector<bool> next = kept;
    bool removed = false;
    for (int i = 0; i < c.baseline; ++i)
      if (kept[i] && std::abs(values[i] - center) > 3.0 * sigma) next[i] = false, removed = true;
    int next_ranges = 0;
    for (int i = 1; i < c.baseline; ++i) next_ranges += next[i] && next[i - 1];
    if (!removed || next_ranges == 0) break;
    kept = std::move(next);
  }
  for (int i = 0; i < c.baseline; ++i)
    if (!kept[i]) c.baseline_excluded.push_back(i);
  c.mr_upper = kD4 * c.mr_center;
  c.lower = c.center - 3.0 * c.sigma;
  c.upper = c.center + 3.0 * c.sigma;
  // §20.2: z_i = (x_i − center)/σ; each rule over the window that ends at point i, on one side for 2–4.
  std::vector<double> z(n);
  for (int i = 0; i < n; ++i) z[i] = c.sigma > 0.0 ? (values[i] - c.center) / c.sigma : 0.0;
  const auto beyond = [&](int from, int to, double k, int side) {  // points in [from, to] beyond k on a side
    int count = 0;
    for (int j = std::max(from, 0); j <= to; ++j) count += side * z[j] > k;
    return count;
  };
  RuleFiring rules[4];
  rules[1].rule = ChartRule::kTwoOfThree2Sigma;
  rules[2].rule = ChartRule::kFourOfFive1Sigma;
  rules[3].rule = ChartRule::kEightOnOneSide;
  for (int i = 0; i < n && c.sigma > 0.0; ++i) {
    bool hit[4] = {std::abs(z[i]) > 3.0, false, false, false};
    for (int side : {-1, 1}) {
      // The point itself must be one of the pattern's (so each firing is dated by the point completing it).
      hit[1] |= side * z[i] > 2.0 && i >= 2 && beyond(i - 2, i, 2.0, side) >= 2;
      hit[2] |= side * z[i] > 1.0 && i >= 4 && beyond(i - 4, i, 1.0, side) >= 4;
      hit[3] |= i >= 7 && beyond(i - 7, i, 0.0, side) == 8;
    }
    for (int r = 0; r < 4; ++r)
      if (hit[r]) {
        if (rules[r].count++ == 0) rules[r].first = i;
        rules[r].points.push_back(i);
      }
  }
  for (const RuleFiring& r : rules)
    if (r.count > 0) c.fired.push_back(r);
  return c;
}

}  // namespace astrocal
