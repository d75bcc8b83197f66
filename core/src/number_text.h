// A number in a message for people: the stream's shortest form at a given number of significant digits
// ("0.000123", "1.5e+07"). Shared by the core's sources (one definition, so that a unity build sees one).
#pragma once

#include <sstream>
#include <string>

namespace astrocal::internal {

inline std::string NumberText(double x, int significant_digits = 6) {
  std::ostringstream os;
  os.precision(significant_digits);
  os << x;
  return os.str();
}

}  // namespace astrocal::internal
