// The adaptive scenario of `astrocal simulate` and `astrocal montecarlo` (issue 16, SPEC §16): the
// closed-loop station that follows the planner, its switches and what they print.
#pragma once

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "astrocal/core/status.h"
#include "astrocal/sim/adaptive.h"
#include "astrocal/sim/monte_carlo.h"
#include "grpc_client.h"

namespace astrocal::cli {

struct AdaptiveArgs {
  std::vector<double> target_sigma_arcsec;  // one for every angle, or three for ψ, ϑ, γ
  double max_minutes = 30.0;
  std::string target_from;  // montecarlo: "paper", "short": each run's target from that schedule
  // simulate --server: stream live to astrocal-server and follow the plan in its progress (empty: offline).
  ConnectionOptions connection;  // Add() clears its default server: offline unless --server is given
  std::string session_key;
  void Add(CLI::App* cmd, bool montecarlo);
  Result<sim::AdaptiveOptions> Options() const;
};

// `astrocal simulate --scenario adaptive`: runs the closed loop, writes the session, prints each plan.
int RunSimulateAdaptive(const sim::SimulationOptions& options, const AdaptiveArgs& args,
                        const std::string& output);
// The adaptive figures of a Monte Carlo, for --json and the text.
nlohmann::ordered_json AdaptiveJson(const sim::AdaptiveStatistics& a);
std::string AdaptiveText(const sim::AdaptiveStatistics& a);

}  // namespace astrocal::cli
