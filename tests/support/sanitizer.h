// Whether the tests run under a sanitizer (the asan and tsan presets define ASTROCAL_UNDER_SANITIZER; GCC's
// -fsanitize=address defines __SANITIZE_ADDRESS__), and the smaller cases the CPU-heavy tests run there: the
// same code paths on less data, so that the sanitizer pass fits CI's time. docs/ROBUSTNESS.md ("What the
// sanitizer pass runs smaller or skips") lists every test that uses these, with its reason; the release pass
// runs the full cases.
#pragma once

namespace astrocal::testing {

#if defined(ASTROCAL_UNDER_SANITIZER) || defined(__SANITIZE_ADDRESS__)
inline constexpr bool kUnderSanitizer = true;
#else
inline constexpr bool kUnderSanitizer = false;
#endif

// `full` in the release pass, `sanitized` under a sanitizer.
template <typename T>
constexpr T FullOrUnderSanitizer(T full, T sanitized) {
  return kUnderSanitizer ? sanitized : full;
}

}  // namespace astrocal::testing
