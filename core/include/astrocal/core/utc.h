// UTC instants as text: "YYYY-MM-DDTHH:MM:SS[.ffffff]Z" (ISO 8601), the one way they are read and written
// (session files, the service's headers). The core has no clocks: these only convert data.
#pragma once

#include <string>
#include <string_view>

#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"

namespace astrocal {

// Exactly the form (4 digits of the year, 2 of each other part, 1 to 6 of a fraction, 'Z') and a real
// instant: the year in 1960–2200, the day within its month (Gregorian leap years), hours 00–23, minutes
// 00–59, seconds below 60, or below 61 at 23:59 (a leap second, 23:59:60). The message quotes the text and
// says which part is wrong, e.g. "\"2026-02-30T00:00:00Z\" is not a real UTC instant: February 2026 has 28
// days".
Result<UtcInstant> ParseUtc(std::string_view text);
// Whole seconds without a fraction, else six decimals.
std::string FormatUtc(const UtcInstant& t);

}  // namespace astrocal
