// Round axis ticks for the report's figures (issue 14): steps of 1, 2 or 5 × 10ⁿ, the axis widened to whole
// steps, and labels that show every tick exactly (no 0.30000000000000004, no "−0").
#pragma once

#include <string>
#include <vector>

namespace astrocal::report {

struct Ticks {
  double lo = 0.0, hi = 1.0;   // the axis: the data range widened to whole steps (lo = values.front())
  double step = 0.2;           // mantissa × 10^exponent
  int mantissa = 2;            // 1, 2 or 5
  int exponent = -1;           // of the step
  int decimals = 1;            // digits after the point that show every value: max(0, −exponent)
  std::vector<double> values;  // lo, lo + step, …, hi, each k·mantissa·10^exponent computed exactly once
};

// For data in [a, b] (either order; equal values and non-finite ones are handled), the smallest round step
// of at least (b − a)/intervals, so the axis has between intervals/2.5 and intervals + 2 steps.
Ticks NiceTicks(double a, double b, int intervals = 5);

// A tick value as text: `decimals` digits after the point, U+2212 for a minus sign, never "−0".
std::string TickLabel(double value, int decimals);

}  // namespace astrocal::report
