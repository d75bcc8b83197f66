#pragma once

#include <CLI/CLI.hpp>

namespace astrocal::cli {

// `astrocal solve FILE [--json] [--estimator paper] ...`: the offline calibration of one session file.
void AddSolveCommand(CLI::App& app, int& exit_code);

}  // namespace astrocal::cli
