// Control charts of a unit type (SPEC §20 [beyond], issue 28 item 4): an individuals chart (value and moving
// range) of a series over the type's calibrations in stored order, with its control limits, and the Western
// Electric rules, each with the first point where it fired.
#pragma once

#include <string>
#include <vector>

namespace astrocal {

// The four Western Electric rules (SPEC §20.2), in their usual order.
enum class ChartRule {
  kBeyond3Sigma = 1,      // one point beyond 3σ
  kTwoOfThree2Sigma = 2,  // two of three in a row beyond 2σ, on one side
  kFourOfFive1Sigma = 3,  // four of five in a row beyond 1σ, on one side
  kEightOnOneSide = 4,    // eight in a row on one side of the centre line
};
const char* ChartRuleName(ChartRule rule);  // "beyond_3_sigma", … (the JSON's words)

struct RuleFiring {
  ChartRule rule = ChartRule::kBeyond3Sigma;
  int first = -1;           // the point (index into the series) that first completed the rule's pattern
  int count = 0;            // how many points complete it (each point that completes a pattern counts once)
  std::vector<int> points;  // every point that completes it, in order (count of them; points[0] = first)
};

struct IndividualsChart {
  std::vector<double> values;          // the series, in stored order
  std::vector<double> moving_ranges;   // |x_i − x_{i−1}|; the first point has none (NaN)
  int baseline = 0;                    // the limits are from the first `baseline` points
  std::vector<int> baseline_excluded;  // of them, those beyond the limits, left out of them (§20.1)
  double center = 0.0;                 // the mean of the baseline's others
  double sigma = 0.0;                  // MR̄/d₂, d₂ = 1.128 (the moving range of two points)
  double lower = 0.0, upper = 0.0;     // center ∓ 3σ
  double mr_center = 0.0;              // MR̄ over the baseline's moving ranges between points kept
  double mr_upper = 0.0;               // D₄ MR̄, D₄ = 3.267
  std::vector<RuleFiring> fired;       // the rules that fired, in rule order
};

// SPEC §20.1: the chart of `values` with limits from the first `baseline` points (all when baseline ≤ 0 or
// larger than the series), revised: points of the baseline beyond the limits are left out of them, and the
// limits made again, until none is. `leave_out`: baseline points known not to be of the process (a unit
// mounted wrong), left out from the start. Fewer than 2 baseline points: no limits (sigma NaN) and no rule is
// checked.
IndividualsChart MakeIndividualsChart(const std::vector<double>& values, int baseline = 0,
                                      const std::vector<int>& leave_out = {});

}  // namespace astrocal
