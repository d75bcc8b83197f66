// UTC instants as text: "YYYY-MM-DDTHH:MM:SS[.ffffff]Z" (ISO 8601), the one way they are read and written
// (session files, the service's headers). The core has no clocks: these only convert data.
#pragma once

#include <string>
#include <string_view>

#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"

namespace astrocal {

// The message says what is wrong with the text, which it quotes.
Result<UtcInstant> ParseUtc(std::string_view text);
// Whole seconds without a fraction, else six decimals.
std::string FormatUtc(const UtcInstant& t);

}  // namespace astrocal
