#pragma once

#include <CLI/CLI.hpp>

namespace astrocal::cli {

// `astrocal report (FILE | SERIAL --server HOST:PORT) -o report.html`.
void AddReportCommand(CLI::App& app, int& exit_code);

}  // namespace astrocal::cli
