// `astrocal type UNIT_TYPE`: a unit type's statistics (SPEC §19–§20, issue 28 item 4) from astrocal-server.
#include <fmt/format.h>

#include <iostream>
#include <memory>

#include "astrocal/v1/calibration.grpc.pb.h"
#include "exit_codes.h"
#include "grpc_client.h"
#include "server_commands.h"

namespace astrocal::cli {

namespace {

struct TypeArgs {
  std::string unit_type;
  ConnectionOptions connection;
  int baseline = 0;
  bool json = false;
};

void PrintTypeStatistics(const v1::TypeStatistics& t) {
  std::cout << fmt::format("unit type {}: {} unit{} ({} in the robust estimate of SPEC §19)\n", t.unit_type(),
                           t.units(), t.units() == 1 ? "" : "s", t.units_inlying());
  if (t.beta_mean_deg_size() == 3 && t.beta_spread_arcsec_size() == 3)
    std::cout << fmt::format(
        "  the type's β (ψ, ϑ, γ): {:.7f}, {:.7f}, {:.7f}°, spread {:.1f}, {:.1f}, {:.1f}″\n",
        t.beta_mean_deg(0), t.beta_mean_deg(1), t.beta_mean_deg(2), t.beta_spread_arcsec(0),
        t.beta_spread_arcsec(1), t.beta_spread_arcsec(2));
  if (t.charts_size() == 0) {
    std::cout << "  no control chart: one unit only\n";
    return;
  }
  std::cout << fmt::format("  control charts (SPEC §20), limits from the first {} units:\n",
                           t.charts(0).baseline());
  std::cout << fmt::format("  {:<20} {:>9} {:>8} {:>20}  {}\n", "chart", "centre", "σ", "limits",
                           "rules fired");
  for (const v1::ControlChart& c : t.charts()) {
    std::string rules;
    for (const v1::RuleFiring& r : c.fired())
      rules += fmt::format("{}{} from unit {} ({}), {}×", rules.empty() ? "" : "; ", r.rule(),
                           r.first_index() + 1, r.first_serial(), r.count());
    std::cout << fmt::format("  {:<20} {:>+9.2f} {:>8.2f} {:>9.2f} … {:<+8.2f}  {}\n", c.series(), c.center(),
                             c.sigma(), c.lower(), c.upper(), rules.empty() ? "in control" : rules);
  }
  // §20.1: units of the baseline left out of its limits (outside their type against the others, or beyond
  // the first limits).
  for (const v1::ControlChart& c : t.charts()) {
    if (c.baseline_excluded_size() == 0) continue;
    std::string left;
    for (int i : c.baseline_excluded())
      left += fmt::format("{}{}", left.empty() ? "" : ", ",
                          i < t.serials_size() ? t.serials(i) : std::to_string(i + 1));
    std::cout << fmt::format("  {}: left out of its limits: {}\n", c.series(), left);
  }
}

int RunType(const TypeArgs& args) {
  v1::TypeStatistics out;
  if (int code = FetchTypeStatistics("type", args.connection, args.unit_type, args.baseline, &out);
      code != kExitOk)
    return code;
  if (args.json)
    std::cout << TypeStatisticsJson(out);
  else
    PrintTypeStatistics(out);
  return kExitOk;
}

}  // namespace

void AddTypeCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<TypeArgs>();
  CLI::App* cmd = app.add_subcommand(
      "type",
      "A unit type's statistics: its β and spread, control charts and the rules they broke (SPEC §20)");
  cmd->add_option("UNIT_TYPE", args->unit_type, "the unit type, as session headers name it")->required();
  AddConnectionOptions(cmd, &args->connection);
  cmd->add_option("--baseline", args->baseline, "control limits from the first N units (default: 50, or all)")
      ->check(CLI::Range(2, 100000));
  cmd->add_flag("--json", args->json, "print the statistics as JSON (the proto's JSON mapping)");
  cmd->callback([args, &exit_code] { exit_code = RunType(*args); });
}

}  // namespace astrocal::cli
