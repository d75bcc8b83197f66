#pragma once

#include <CLI/CLI.hpp>

namespace astrocal::cli {

// `astrocal simulate --scenario S --seed N -o FILE ...`: a session from the station simulator.
void AddSimulateCommand(CLI::App& app, int& exit_code);
// `astrocal montecarlo --runs N --scenario S [--estimator E]... [--json]`: many seeded sessions, solved.
void AddMonteCarloCommand(CLI::App& app, int& exit_code);
// `astrocal line --units N --mounting-arcsec S ... [--json]`: a simulated production line of one unit type
// (units mounted wrong, a fixture change, re-calibrations; SPEC §18–§20).
void AddLineCommand(CLI::App& app, int& exit_code);

}  // namespace astrocal::cli
