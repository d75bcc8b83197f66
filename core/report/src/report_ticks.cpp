#include <fmt/format.h>

#include <algorithm>
#include <cmath>

#include "astrocal/report/ticks.h"

namespace astrocal::report {

namespace {

// 10^e, exact for the exponents a figure needs (|e| ≤ 22 are exact doubles).
double Pow10(int e) {
  double p = 1.0;
  for (int i = 0; i < std::abs(e); ++i) p *= 10.0;
  return p;
}

// k·m·10^e rounded once: a division for negative exponents, so 3·2·10⁻¹ is 0.6, not 0.6000000000000001.
double TickValue(long long k, int m, int e) {
  const double km = static_cast<double>(k * m);
  return e >= 0 ? km * Pow10(e) : km / Pow10(-e);
}

}  // namespace

Ticks NiceTicks(double a, double b, int intervals) {
  intervals = std::max(intervals, 1);
  if (!std::isfinite(a) || !std::isfinite(b)) a = 0.0, b = 1.0;
  if (a > b) std::swap(a, b);
  const double scale = std::max({1e-300, std::abs(a), std::abs(b)});
  if (b - a <= 1e-12 * scale) {  // one value: a range of ±10 % around it (±1 around zero)
    const double d = a == 0.0 ? 1.0 : 0.1 * std::abs(a);
    a -= d, b += d;
  }
  const double raw = (b - a) / intervals;
  Ticks t;
  t.exponent = static_cast<int>(std::floor(std::log10(raw)));
  t.mantissa = 10;
  for (int m : {1, 2, 5, 10}) {
    if (TickValue(1, m, t.exponent) >= raw * (1.0 - 1e-9)) {
      t.mantissa = m;
      break;
    }
  }
  if (t.mantissa == 10) t.mantissa = 1, ++t.exponent;
  t.step = TickValue(1, t.mantissa, t.exponent);
  t.decimals = std::max(0, -t.exponent);
  const long long k0 = static_cast<long long>(std::floor(a / t.step + 1e-9));
  const long long k1 = static_cast<long long>(std::ceil(b / t.step - 1e-9));
  for (long long k = k0; k <= k1; ++k) t.values.push_back(TickValue(k, t.mantissa, t.exponent));
  t.lo = t.values.front();
  t.hi = t.values.back();
  return t;
}

std::string TickLabel(double value, int decimals) {
  std::string s = fmt::format("{:.{}f}", value, std::max(decimals, 0));
  if (!s.empty() && s[0] == '-') {
    if (s.find_first_not_of("-0.") == std::string::npos) return s.substr(1);  // "−0.0" → "0.0"
    s = "\u2212" + s.substr(1);
  }
  return s;
}

}  // namespace astrocal::report
