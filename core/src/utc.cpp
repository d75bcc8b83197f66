#include "astrocal/core/utc.h"

#include <cmath>
#include <cstdio>

namespace astrocal {

Result<UtcInstant> ParseUtc(std::string_view s) {
  UtcInstant t;
  int consumed = 0;
  const std::string text(s);
  if (std::sscanf(text.c_str(), "%4d-%2d-%2dT%2d:%2d:%lf%n", &t.year, &t.month, &t.day, &t.hour, &t.minute,
                  &t.second, &consumed) != 6 ||
      static_cast<size_t>(consumed) + 1 != text.size() || text.back() != 'Z') {
    return InvalidArgument(Quoted(text) + " is not a UTC instant of the form YYYY-MM-DDTHH:MM:SSZ");
  }
  if (t.year < 1960 || t.year > 2200 || t.month < 1 || t.month > 12 || t.day < 1 || t.day > 31 ||
      t.hour > 23 || t.minute > 59 || !(t.second >= 0.0 && t.second < 61.0)) {
    return InvalidArgument(Quoted(text) + " is not a valid UTC instant (field out of range)");
  }
  return t;
}

std::string FormatUtc(const UtcInstant& t) {
  char buf[48];
  const double whole = std::floor(t.second);
  if (t.second == whole)
    std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02dZ", t.year, t.month, t.day, t.hour, t.minute,
                  static_cast<int>(whole));
  else
    std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%09.6fZ", t.year, t.month, t.day, t.hour,
                  t.minute, t.second);
  return buf;
}

}  // namespace astrocal
