#pragma once

#include <CLI/CLI.hpp>

namespace astrocal::cli {

// `astrocal stream FILE --server HOST:PORT [--json]` and `astrocal get SERIAL --server HOST:PORT [--json]`.
void AddStreamCommand(CLI::App& app, int& exit_code);
void AddGetCommand(CLI::App& app, int& exit_code);
void AddTypeCommand(CLI::App& app, int& exit_code);

}  // namespace astrocal::cli
