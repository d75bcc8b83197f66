// The acceptance limits of SPEC §17 on the command line (`astrocal solve`, `astrocal report`): the server's
// acceptance.* keys as flags, so that a session judged offline is judged as the line's server judges it.
#pragma once

#include <CLI/CLI.hpp>
#include <vector>

#include "astrocal/core/verdict.h"

namespace astrocal::cli {

struct AcceptanceArgs {
  std::vector<double> sigma_total_arcsec;  // 1 number or 3 (ψ, ϑ, γ); none: no limit
  bool refuse_widened = false;
};

// --acceptance-sigma-total-arcsec X [Y Z] and --acceptance-refuse-widened.
void AddAcceptanceOptions(CLI::App* command, AcceptanceArgs* args);

// The limits, or INVALID_ARGUMENT naming the flag (two numbers).
Result<AcceptanceLimits> AcceptanceOf(const AcceptanceArgs& args);

}  // namespace astrocal::cli
