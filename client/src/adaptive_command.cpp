#include "adaptive_command.h"

#include <fmt/format.h>

#include <iostream>

#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "exit_codes.h"

namespace astrocal::cli {

using so3::kArcsecToRad;
using so3::kRadToArcsec;
using so3::kRadToDeg;

namespace {

std::string Arcsec3(const Vector3d& v) {
  return fmt::format("({:.2f}, {:.2f}, {:.2f})″", v[0] * kRadToArcsec, v[1] * kRadToArcsec,
                     v[2] * kRadToArcsec);
}

}  // namespace

void AdaptiveArgs::Add(CLI::App* cmd, bool montecarlo) {
  cmd->add_option("--target-sigma-arcsec", target_sigma_arcsec,
                  "adaptive: the σ_total to reach, one number for every angle or three for ψ ϑ γ")
      ->expected(1, 3)
      ->check(CLI::Range(0.0, 3600.0));
  cmd->add_option("--max-minutes", max_minutes, "adaptive: the longest session, in minutes of station time")
      ->capture_default_str()
      ->check(CLI::Range(0.5, 600.0));
  if (montecarlo)
    cmd->add_option("--target-from-scenario", target_from,
                    "adaptive: each run's target is the σ_total of the same unit on this fixed schedule")
        ->check(CLI::IsMember({"paper", "short"}));
}

Result<sim::AdaptiveOptions> AdaptiveArgs::Options() const {
  sim::AdaptiveOptions a;
  a.max_minutes = max_minutes;
  if (target_sigma_arcsec.size() == 1)
    a.planner.target_sigma_rad = Vector3d::Constant(target_sigma_arcsec[0] * kArcsecToRad);
  else if (target_sigma_arcsec.size() == 3)
    a.planner.target_sigma_rad =
        Vector3d(target_sigma_arcsec[0], target_sigma_arcsec[1], target_sigma_arcsec[2]) * kArcsecToRad;
  else if (!target_sigma_arcsec.empty())
    return InvalidArgument("--target-sigma-arcsec takes one number or three (ψ ϑ γ), got " +
                           std::to_string(target_sigma_arcsec.size()));
  if (Status s = a.planner.Validate(); !s.ok()) return s;
  return a;
}

int RunSimulateAdaptive(const sim::SimulationOptions& options, const AdaptiveArgs& args,
                        const std::string& output) {
  Result<sim::AdaptiveOptions> adaptive = args.Options();
  if (!adaptive.ok()) {
    std::cerr << "astrocal simulate: " << adaptive.status().message() << "\n";
    return kExitBadInput;
  }
  Result<sim::AdaptiveSession> r = sim::SimulateAdaptive(options, *adaptive, sim::BuiltInSky());
  if (!r.ok()) {
    std::cerr << "astrocal simulate: " << r.status().message() << "\n";
    return kExitBadInput;
  }
  sim::SimulationOptions written = options;
  written.scenario = sim::Scenario::kAdaptive;
  const format::SessionFile file = format::ToSessionFile(r->session, written);
  if (Status s = format::WriteSessionFile(file, output); !s.ok()) {
    std::cerr << "astrocal simulate: " << s.message() << "\n";
    return kExitFailure;
  }
  for (const sim::AdaptiveStep& step : r->steps)
    std::cout << fmt::format("  t {:6.0f} s  σ_total {}  {}\n", step.t_s, Arcsec3(step.plan.sigma_total_rad),
                             step.plan.reason);
  std::cout << fmt::format("{}: {} epochs, {:.1f} min (adaptive scenario, seed {}); {} by {}\n", output,
                           file.epochs.size(), r->duration_s / 60.0, options.seed,
                           r->stopped_by_planner ? "stopped" : "ended", r->stop_reason);
  return kExitOk;
}

nlohmann::ordered_json AdaptiveJson(const sim::AdaptiveStatistics& a) {
  return {{"runs", a.runs},
          {"median_minutes", a.median_minutes},
          {"p90_minutes", a.p90_minutes},
          {"max_minutes", a.max_minutes},
          {"stopped_by_planner", a.stopped_by_planner},
          {"reached_target", a.reached_target},
          {"mean_target_arcsec",
           {a.mean_target_rad[0] * kRadToArcsec, a.mean_target_rad[1] * kRadToArcsec,
            a.mean_target_rad[2] * kRadToArcsec}},
          {"minutes", a.minutes}};
}

std::string AdaptiveText(const sim::AdaptiveStatistics& a) {
  return fmt::format(
      "adaptive station: {} sessions, {:.1f} min median, {:.1f} min 90th percentile, {:.1f} min longest; "
      "{:.0f} % stopped by the planner; mean target {}; stored σ_total at or below the target in {:.0f} %\n",
      a.runs, a.median_minutes, a.p90_minutes, a.max_minutes, 100.0 * a.stopped_by_planner,
      Arcsec3(a.mean_target_rad), 100.0 * a.reached_target);
}

}  // namespace astrocal::cli
