// The line's words, inside the core (which has no fmt): numbers printed by printf's formats, the Euler
// angles' names. Not installed: core/src only.
#pragma once

#include <cstdio>
#include <string>

namespace astrocal::words {

constexpr const char* kAngleNames[3] = {"ψ", "ϑ", "γ"};

// snprintf into a string (at most 255 bytes: a number or a short phrase).
template <class... Args>
std::string Printf(const char* format, Args... args) {
  char buffer[256];
  std::snprintf(buffer, sizeof buffer, format, args...);
  return buffer;
}

}  // namespace astrocal::words
