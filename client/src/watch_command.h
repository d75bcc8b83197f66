#pragma once

#include <CLI/CLI.hpp>

namespace astrocal::cli {

// `astrocal watch SESSION_ID | --serial S --server HOST:PORT`: a live view of a session a station is
// streaming.
void AddWatchCommand(CLI::App& app, int& exit_code);
// `astrocal list [SERIAL] --server HOST:PORT`: the versions of a serial's calibration, or the sessions.
void AddListCommand(CLI::App& app, int& exit_code);

}  // namespace astrocal::cli
