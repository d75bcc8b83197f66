// The session key `astrocal stream` chooses for a file: the same file gives the same key, so streaming it
// again is the same session (a retry, not a second session).
#pragma once

#include <string>

#include "astrocal/format/session_file.h"

namespace astrocal::cli {

// "<serial>-<16 hex digits of a hash of the session's content>".
std::string DefaultSessionKey(const format::SessionFile& file);

}  // namespace astrocal::cli
