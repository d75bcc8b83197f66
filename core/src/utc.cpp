#include "astrocal/core/utc.h"

#include <charconv>
#include <cmath>
#include <cstdio>

namespace astrocal {

namespace {

bool IsDigit(char c) {
  return c >= '0' && c <= '9';
}

bool IsLeapYear(int year) {  // Gregorian
  return (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
}

int DaysInMonth(int year, int month) {
  static constexpr int kDays[] = {31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31};
  return month == 2 && IsLeapYear(year) ? 29 : kDays[month - 1];
}

constexpr const char* kMonthNames[] = {"January", "February", "March",     "April",   "May",      "June",
                                       "July",    "August",   "September", "October", "November", "December"};

// The fixed part of the form: 'D' is a digit, anything else itself.
constexpr std::string_view kForm = "DDDD-DD-DDTDD:DD:DD";

const char* PartAt(size_t i) {
  return i < 4 ? "year" : i < 7 ? "month" : i < 10 ? "day" : i < 13 ? "hour" : i < 16 ? "minute" : "second";
}

int Number(std::string_view s, size_t at, size_t digits) {
  int n = 0;
  for (size_t i = at; i < at + digits; ++i) n = 10 * n + (s[i] - '0');
  return n;
}

}  // namespace

Result<UtcInstant> ParseUtc(std::string_view s) {
  const auto not_form = [&](const std::string& why) {
    return InvalidArgument(Quoted(s) +
                           " is not a UTC instant of the form YYYY-MM-DDTHH:MM:SS[.ffffff]Z: " + why);
  };
  const auto not_real = [&](const std::string& why) {
    return InvalidArgument(Quoted(s) + " is not a real UTC instant: " + why);
  };
  // Exactly the digits of the form: no sign, no blank, no digit more or less (sscanf's %4d took "+026").
  for (size_t i = 0; i < kForm.size(); ++i) {
    if (i >= s.size()) return not_form("it ends after " + std::to_string(s.size()) + " characters");
    const bool digit = kForm[i] == 'D';
    if (digit ? !IsDigit(s[i]) : s[i] != kForm[i])
      return not_form(
          "character " + std::to_string(i + 1) + " is " + Quoted(s.substr(i, 1)) + " where " +
          (digit ? std::string("a digit of the ") + PartAt(i) : "'" + std::string(1, kForm[i]) + "'") +
          " belongs");
  }
  size_t end = kForm.size();
  if (end < s.size() && s[end] == '.') {
    size_t digits = 0;
    while (end + 1 + digits < s.size() && IsDigit(s[end + 1 + digits])) ++digits;
    // At most microseconds, what FormatUtc writes back: more would round to another text, e.g. to ":60".
    if (digits < 1 || digits > 6)
      return not_form("the fraction of a second has " + std::to_string(digits) + " digits; 1 to 6 are read");
    end += 1 + digits;
  }
  if (end + 1 != s.size() || s[end] != 'Z')
    return not_form("it must end with 'Z' (UTC) right after the seconds");

  UtcInstant t;
  t.year = Number(s, 0, 4);
  t.month = Number(s, 5, 2);
  t.day = Number(s, 8, 2);
  t.hour = Number(s, 11, 2);
  t.minute = Number(s, 14, 2);
  const int whole_second = Number(s, 17, 2);
  if (std::from_chars(s.data() + 17, s.data() + end, t.second).ptr != s.data() + end)  // "SS[.ffffff]"
    return not_form("the seconds are not a number");
  // ERFA's UTC (the vertical of SPEC §5.2) starts in 1960; 2200 is beyond any leap second table.
  if (t.year < 1960 || t.year > 2200)
    return not_real("year " + std::to_string(t.year) +
                    " is outside 1960 to 2200, the years UTC is computed for");
  if (t.month < 1 || t.month > 12)
    return not_real("month " + std::to_string(t.month) + " does not exist (01 to 12)");
  if (t.day < 1) return not_real("day 00 does not exist (days count from 01)");
  if (const int days = DaysInMonth(t.year, t.month); t.day > days)
    return not_real(std::string(kMonthNames[t.month - 1]) + " " + std::to_string(t.year) + " has " +
                    std::to_string(days) + " days");
  if (t.hour > 23) return not_real("hour " + std::to_string(t.hour) + " does not exist (00 to 23)");
  if (t.minute > 59) return not_real("minute " + std::to_string(t.minute) + " does not exist (00 to 59)");
  if (whole_second > 60)
    return not_real("second " + std::to_string(whole_second) +
                    " does not exist (00 to 59, and 60 in a leap second at 23:59:60)");
  if (whole_second == 60 && !(t.hour == 23 && t.minute == 59))
    return not_real("second 60 is a leap second, which only 23:59:60 can be");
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
