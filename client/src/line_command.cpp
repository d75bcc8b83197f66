// `astrocal line`: a simulated production line (issue 28 item 5, sim/line.h): how many units mounted wrong
// the type check finds (SPEC §19), its false alarms, after how many units each control chart rule sees a
// fixture change (§20), and which re-calibrations of a slipped mount are flagged (§18).
#include <fmt/format.h>
#include <unistd.h>

#include <iostream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/core/estimator.h"
#include "astrocal/core/so3.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/line.h"
#include "exit_codes.h"
#include "sim_args.h"
#include "simulate_command.h"

namespace astrocal::cli {

namespace {

using so3::kArcsecToRad;
using so3::kRadToArcsec;

struct LineArgs {
  SimArgs sim;
  int units = 300;
  double mounting_arcsec = 20.0;
  int wrong_units = 3;
  double wrong_deg = 0.05;
  int shift_after = 200;
  std::vector<double> shift_arcsec = {20.0, 0.0, 0.0};
  int recalibrations = 50;
  int slipped = 5;
  double slip_arcsec = 15.0;
  int type_history = 200;
  int type_min_units = TypeCheckOptions{}.min_units;
  double type_false_alarm = TypeCheckOptions{}.false_alarm;
  int baseline = 50;
  double version_false_alarm = 1e-3;
  bool recalibrations_given = false, slipped_given = false;  // else at most the line's units
  int lines = 1;
  int threads = 0;
  bool json = false;
};

std::vector<double> Degrees(const Vector3d& v) {
  return {v[0] * so3::kRadToDeg, v[1] * so3::kRadToDeg, v[2] * so3::kRadToDeg};
}

std::string Percent(int k, int n) {
  return n > 0 ? fmt::format("{:.2f} %", 100.0 * k / n) : "–";
}

// The keys a line and many lines share: the options, and what the checks found.
nlohmann::ordered_json LineJsonHead(const LineArgs& args, const sim::LineOptions& o, int solved,
                                    double elapsed_s, const sim::LineCounts& n) {
  return {{"scenario", args.sim.scenario},
          {"lines", args.lines},
          {"units", args.units},
          {"solved", solved},
          {"first_seed", o.base.seed},
          {"mounting_sigma_arcsec", args.mounting_arcsec},
          {"type_mean_deg", args.sim.beta_deg},
          {"wrong_arcsec", o.wrong_rad * kRadToArcsec},
          {"shift_after", args.shift_after},
          {"shift_arcsec", args.shift_arcsec},
          {"slip_arcsec", args.slip_arcsec},
          {"elapsed_s", elapsed_s},
          {"type_check",
           {{"judged", n.judged},
            {"wrong", n.wrong},
            {"wrong_flagged", n.wrong_flagged},
            {"good", n.good},
            {"good_flagged", n.good_flagged},
            {"good_before_shift", n.good_before_shift},
            {"good_flagged_before_shift", n.good_flagged_before_shift},
            {"good_after_shift", n.good_after_shift},
            {"good_flagged_after_shift", n.good_flagged_after_shift},
            {"false_alarm", args.type_false_alarm}}},
          {"recalibrations",
           {{"slipped", n.slipped},
            {"slipped_flagged", n.slipped_flagged},
            {"steady", n.steady},
            {"steady_flagged", n.steady_flagged},
            {"false_alarm", args.version_false_alarm}}}};
}

// What the checks found, in words; `wrong` and `slipped` name the units of one line (empty for many).
void PrintTypeChecks(const LineArgs& args, const sim::LineCounts& n, const std::string& wrong) {
  const bool shift = args.shift_after > 0 && args.shift_after < args.units;
  std::cout << fmt::format(
      "\neach unit against its type at its finish (SPEC §19; the {} units before it at most; false alarm "
      "{:g}): "
      "{} judged (the first {} have too few others)\n  mounted {:.3f}° off: {} of {} flagged{}{}\n  mounted "
      "as "
      "their type's: {} of {} flagged ({}){}\n",
      args.type_history, args.type_false_alarm, n.judged, args.type_min_units, args.wrong_deg,
      n.wrong_flagged, n.wrong, wrong.empty() ? "" : ": ", wrong, n.good_flagged, n.good,
      Percent(n.good_flagged, n.good),
      shift ? fmt::format(": {} of {} before the fixture change, {} of {} after it",
                          n.good_flagged_before_shift, n.good_before_shift, n.good_flagged_after_shift,
                          n.good_after_shift)
            : std::string());
}
// The charts' heading: their limits' baseline (as used: at most the units charted) and the change.
void PrintChartsHeading(const LineArgs& args, int baseline) {
  if (args.shift_after > 0 && args.shift_after < args.units)
    std::cout << fmt::format(
        "\ncontrol charts (SPEC §20; limits from the first {} units); the fixture change after unit {} (β + "
        "{:.1f} "
        "{:.1f} {:.1f}″):\n",
        baseline, args.shift_after, args.shift_arcsec[0], args.shift_arcsec[1], args.shift_arcsec[2]);
  else
    std::cout << fmt::format(
        "\ncontrol charts (SPEC §20; limits from the first {} units); no fixture change:\n", baseline);
}
void PrintRecalibrations(const LineArgs& args, const sim::LineCounts& n, const std::string& slipped) {
  std::cout << fmt::format(
      "\nre-calibrations against the unit's first (SPEC §18; false alarm {:g}): {} units a line\n  slipped "
      "by "
      "{:.1f}″: {} of {} flagged{}{}\n  not slipped: {} of {} flagged ({})\n",
      args.version_false_alarm, args.recalibrations, args.slip_arcsec, n.slipped_flagged, n.slipped,
      slipped.empty() ? "" : ": ", slipped, n.steady_flagged, n.steady, Percent(n.steady_flagged, n.steady));
}

nlohmann::ordered_json LineJson(const LineArgs& args, const sim::LineOptions& o, const sim::LineReport& r) {
  nlohmann::ordered_json units = nlohmann::ordered_json::array();
  for (const sim::LineUnit& u : r.units) {
    nlohmann::ordered_json j = {
        {"serial", u.serial}, {"wrong", u.wrong}, {"shifted", u.shifted}, {"solved", u.solved}};
    if (!u.solved) {
      j["error"] = u.error;
    } else {
      j["error_arcsec"] = Arcsec(EulerAngleDifferenceRad(u.beta_rad, u.true_beta_rad));
      j["judged"] = std::isfinite(u.check.distance_sigma);
      if (std::isfinite(u.check.distance_sigma)) {
        j["distance_sigma"] = u.check.distance_sigma;
        j["p_value"] = u.check.p_value;
        j["outside"] = u.check.outside;
      }
    }
    units.push_back(j);
  }
  nlohmann::ordered_json rules = nlohmann::ordered_json::array();
  for (const sim::LineRuleFigures& f : r.rules)
    rules.push_back(
        {{"series", f.series},
         {"rule", ChartRuleName(f.rule)},
         {"moved", f.moved},
         {"false_signals_before", f.false_signals_before},
         {"units_to_see_shift", f.units_to_see_shift},
         {"first_serial_seeing_shift", f.first_unit_seeing_shift >= 0
                                           ? r.units[static_cast<size_t>(f.first_unit_seeing_shift)].serial
                                           : ""}});
  nlohmann::ordered_json charts = nlohmann::ordered_json::array();
  for (const TypeChart& c : r.charts)
    charts.push_back({{"series", c.series},
                      {"center", c.chart.center},
                      {"sigma", c.chart.sigma},
                      {"lower", c.chart.lower},
                      {"upper", c.chart.upper},
                      {"baseline_excluded", c.chart.baseline_excluded},
                      {"values", c.chart.values}});
  nlohmann::ordered_json recal = nlohmann::ordered_json::array();
  for (const sim::LineRecalibration& c : r.recalibrations) {
    nlohmann::ordered_json j = {{"serial", r.units[static_cast<size_t>(c.unit)].serial},
                                {"slipped", c.slipped},
                                {"true_slip_arcsec", Arcsec(c.true_slip_rad)},
                                {"solved", c.solved}};
    if (c.solved && std::isfinite(c.change.distance_sigma)) {
      j["delta_arcsec"] = Arcsec(c.change.delta_rad);
      j["distance_sigma"] = c.change.distance_sigma;
      j["shifted"] = c.change.shifted;
    }
    recal.push_back(j);
  }
  int solved = 0;
  for (const sim::LineUnit& u : r.units) solved += u.solved;
  nlohmann::ordered_json out = LineJsonHead(args, o, solved, r.elapsed_s, r.counts);
  out["type"] = {{"units", r.type.units},
                 {"units_inlying", r.type.scatter.inliers},
                 {"beta_mean_deg", Degrees(TypeMeanRad(r.type))},
                 {"beta_spread_arcsec", Arcsec(SigmaOf(r.type.scatter.covariance))}};
  out["charts"] = {{"baseline", args.baseline}, {"rules", rules}, {"series", charts}};
  out["recalibrations"]["units"] = recal;
  out["per_unit"] = units;
  return out;
}

void PrintLine(const LineArgs& args, const sim::LineOptions& o, const sim::LineReport& r) {
  int solved = 0;
  for (const sim::LineUnit& u : r.units) solved += u.solved;
  std::cout << fmt::format(
      "a line of {} units of one type (`{}` sessions, seeds {}…), mounting σ {:.1f}″ per angle; {} "
      "solved, {} sessions in all, {:.0f} s\n",
      args.units, args.sim.scenario, o.base.seed, args.mounting_arcsec, solved,
      r.units.size() + r.recalibrations.size(), r.elapsed_s);
  for (const sim::LineUnit& u : r.units)
    if (!u.solved) std::cout << fmt::format("  {} gave no β: {}\n", u.serial, u.error);
  const Vector3d spread = SigmaOf(r.type.scatter.covariance) * kRadToArcsec;
  std::cout << fmt::format("the type over every unit: spread {:.1f} {:.1f} {:.1f}″ ({} of {} inlying)\n",
                           spread[0], spread[1], spread[2], r.type.scatter.inliers, r.type.units);
  std::string wrong;
  for (const sim::LineUnit& u : r.units)
    if (u.wrong && u.solved)
      wrong += fmt::format("{}{} {:.1f}σ, p {:.2g}{}", wrong.empty() ? "" : ", ", u.serial,
                           u.check.distance_sigma, u.check.p_value, u.check.outside ? "" : " (not flagged)");
  PrintTypeChecks(args, r.counts, wrong);
  PrintChartsHeading(args, r.charts.empty() ? 0 : r.charts[0].chart.baseline);
  const bool shift = args.shift_after > 0 && args.shift_after < args.units;
  std::cout
      << (shift ? "  chart                rule                          false signals before   units to see "
                  "the "
                  "change\n"
                : "  chart                rule                          firings (at units mounted as their "
                  "type's: false signals)\n");
  for (const sim::LineRuleFigures& f : r.rules)
    std::cout << fmt::format(
        "  {:<20} {:<30} {:>6}                 {}{}\n", f.series, ChartRuleName(f.rule),
        f.false_signals_before,
        !shift ? std::string()
        : f.units_to_see_shift < 0
            ? std::string("never")
            : fmt::format("{} ({})", f.units_to_see_shift,
                          r.units[static_cast<size_t>(f.first_unit_seeing_shift)].serial),
        !shift || f.moved || f.units_to_see_shift < 0
            ? ""
            : "  (a chart the change does not move: a false signal)");
  std::string slipped;
  for (const sim::LineRecalibration& c : r.recalibrations)
    if (c.slipped && c.solved)
      slipped += fmt::format("{}{} {:.1f}σ, p {:.2g}{}", slipped.empty() ? "" : ", ",
                             r.units[static_cast<size_t>(c.unit)].serial, c.change.distance_sigma,
                             c.change.p_value, c.change.shifted ? "" : " (not flagged)");
  PrintRecalibrations(args, r.counts, slipped);
}

std::string Quantiles(const sim::LineRunLengths& l) {
  if (!std::isfinite(l.median)) return "never";
  return fmt::format("{:.0f} ({:.0f}–{:.0f})", l.median, l.p10, l.p90);
}

void PrintLines(const LineArgs& args, const sim::LineOptions& o, const sim::LinesSummary& s, int baseline) {
  std::cout << fmt::format(
      "{} lines of {} units of one type (`{}` sessions, seeds {}…), mounting σ {:.1f}″ per angle; {} of {} "
      "solved, {:.0f} s of solving\n",
      s.lines, args.units, args.sim.scenario, o.base.seed, args.mounting_arcsec, s.solved, s.units,
      s.elapsed_s);
  PrintTypeChecks(args, s.counts, "");
  PrintChartsHeading(args, baseline);
  const bool shift = args.shift_after > 0 && args.shift_after < args.units;
  std::cout
      << (shift ? "  chart                rule                          false signals per 100 units before   "
                  "units to see the change: median (10 %–90 %), lines that never did\n"
                : "  chart                rule                          false signals per 100 units\n");
  const auto per100 = [](int k, int n) { return n > 0 ? 100.0 * k / n : 0.0; };
  for (const sim::LineRunLengths& l : s.rules)
    std::cout << fmt::format(
        "  {:<20} {:<30} {:>8.2f}                          {}{}\n", l.series, ChartRuleName(l.rule),
        per100(l.false_signals_before, l.units_before),
        !shift    ? std::string()
        : l.moved ? Quantiles(l)
                  : fmt::format("– (a chart the change does not move: {:.2f} per 100 units after it)",
                                per100(l.signals_after, l.units_after)),
        l.moved && shift && l.never > 0 && std::isfinite(l.median)
            ? fmt::format(", never in {} of {}", l.never, s.lines)
            : "");
  PrintRecalibrations(args, s.counts, "");
}

nlohmann::ordered_json LinesJson(const LineArgs& args, const sim::LineOptions& o,
                                 const sim::LinesSummary& s) {
  nlohmann::ordered_json rules = nlohmann::ordered_json::array();
  const auto number = [](double x) { return std::isfinite(x) ? nlohmann::ordered_json(x) : nullptr; };
  for (const sim::LineRunLengths& l : s.rules)
    rules.push_back({{"series", l.series},
                     {"rule", ChartRuleName(l.rule)},
                     {"moved", l.moved},
                     {"false_signals_before", l.false_signals_before},
                     {"units_before", l.units_before},
                     {"signals_after", l.signals_after},
                     {"units_after", l.units_after},
                     {"units_to_see_shift", l.units_to_see_shift},
                     {"median", number(l.median)},
                     {"p10", number(l.p10)},
                     {"p90", number(l.p90)},
                     {"never", l.never}});
  nlohmann::ordered_json out = LineJsonHead(args, o, s.solved, s.elapsed_s, s.counts);
  out["charts"] = {{"baseline", args.baseline}, {"rules", rules}};
  return out;
}

int RunLine(const LineArgs& given) {
  LineArgs args = given;
  // Not given: at most the line's units (a trial line of 20 units needs no more options).
  if (!args.recalibrations_given) args.recalibrations = std::min(args.recalibrations, args.units);
  if (!args.slipped_given) args.slipped = std::min(args.slipped, args.recalibrations);
  auto base = args.sim.Options();
  if (!base.ok()) {
    std::cerr << "astrocal line: " << base.status().message() << "\n";
    return kExitBadInput;
  }
  if (base->scenario == sim::Scenario::kAdaptive) {
    std::cerr
        << "astrocal line: --scenario adaptive is not a line's schedule; choose paper, short, single-axis "
           "or static\n";
    return kExitBadInput;
  }
  const auto refuse = [](const std::string& why) {
    std::cerr << "astrocal line: " << why << "\n";
    return kExitBadInput;
  };
  if (args.wrong_units > std::max(args.units - args.type_min_units, 0))
    return refuse(
        fmt::format("--wrong-units {}: the units mounted wrong are among those judged, units {}–{} of the "
                    "line (the first "
                    "--type-min-units {} have too few others before them); at most {}",
                    args.wrong_units, args.type_min_units + 1, args.units, args.type_min_units,
                    std::max(args.units - args.type_min_units, 0)));
  if (args.recalibrations > args.units)
    return refuse(
        fmt::format("--recalibrations {} is more than the line's --units {} (each unit is calibrated "
                    "again at most once)",
                    args.recalibrations, args.units));
  if (args.slipped > args.recalibrations)
    return refuse(
        fmt::format("--slipped {} is more than the --recalibrations {} (a slipped mount is one of the "
                    "units calibrated again)",
                    args.slipped, args.recalibrations));
  sim::LineOptions o;
  o.base = *base;
  o.units = args.units;
  o.mounting_sigma_rad = args.mounting_arcsec * kArcsecToRad;
  // The units mounted wrong among those judged (the first type_min_units have too few others before them).
  o.wrong_units = sim::SpreadIndices(args.wrong_units, std::min(args.type_min_units, args.units), args.units);
  o.wrong_rad = args.wrong_deg * so3::kDegToRad;
  o.shift_from = args.shift_after > 0 ? args.shift_after : -1;
  o.shift_rad = Vector3d(args.shift_arcsec[0], args.shift_arcsec[1], args.shift_arcsec[2]) * kArcsecToRad;
  o.recalibrated = sim::SpreadIndices(args.recalibrations, 0, args.units);
  o.slipped = sim::SpreadIndices(args.slipped, 0, args.recalibrations);
  o.slip_rad = args.slip_arcsec * kArcsecToRad;
  o.type_history = args.type_history;
  o.type.min_units = args.type_min_units;
  o.type.false_alarm = args.type_false_alarm;
  o.chart_baseline = args.baseline;
  o.version_false_alarm = args.version_false_alarm;
  o.threads =
      args.threads > 0 ? args.threads : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  std::mutex print_mutex;
  const bool tty = ::isatty(2) != 0;
  o.progress = [&](int finished, int total) {
    std::lock_guard<std::mutex> lock(print_mutex);
    if (tty)
      std::cerr << fmt::format("\rline: {}/{} sessions", finished, total) << (finished == total ? "\n" : "")
                << std::flush;
    else if (finished == total || finished % std::max(1, total / 10) == 0)
      std::cerr << fmt::format("line: {}/{} sessions\n", finished, total);
  };
  if (args.lines == 1) {
    const sim::LineReport report = sim::RunLine(o, sim::BuiltInSky());
    if (args.json)
      std::cout << LineJson(args, o, report).dump(2) << "\n";
    else
      PrintLine(args, o, report);
    int solved = 0;
    for (const sim::LineUnit& u : report.units) solved += u.solved;
    return solved > 0 ? kExitOk : kExitConditionFailed;
  }
  std::vector<sim::LineReport> reports;
  const uint64_t sessions = static_cast<uint64_t>(args.units + args.recalibrations);
  for (int l = 0; l < args.lines; ++l) {
    sim::LineOptions line = o;
    line.base.seed = o.base.seed + static_cast<uint64_t>(l) * sessions;
    line.progress = [&, l](int finished, int total) {
      if (finished != total) return;
      std::lock_guard<std::mutex> lock(print_mutex);
      std::cerr << fmt::format("{}line: {}/{} lines", tty ? "\r" : "", l + 1, args.lines)
                << (tty && l + 1 < args.lines ? "" : "\n") << std::flush;
    };
    reports.push_back(sim::RunLine(line, sim::BuiltInSky()));
    for (sim::LineUnit& u : reports.back().units) u.check.advice.clear();  // (kept small: 20 lines × 300)
  }
  const sim::LinesSummary summary = sim::SummarizeLines(reports, o.shift_from);
  if (args.json)
    std::cout << LinesJson(args, o, summary).dump(2) << "\n";
  else
    PrintLines(args, o, summary,
               reports.front().charts.empty() ? 0 : reports.front().charts.front().chart.baseline);
  return summary.solved > 0 ? kExitOk : kExitConditionFailed;
}

}  // namespace

void AddLineCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<LineArgs>();
  CLI::App* cmd = app.add_subcommand(
      "line",
      "Simulate a production line of one unit type: units mounted wrong, a fixture change, re-calibrations "
      "(SPEC §18–§20)");
  args->sim.Add(cmd);
  cmd->add_option("--seed", args->sim.seed, "seed of the first unit's session; unit i uses seed + i")
      ->capture_default_str();
  cmd->add_option("--units", args->units, "units calibrated one after the other")
      ->capture_default_str()
      ->check(CLI::Range(2, 100000));
  cmd->add_option("--mounting-arcsec", args->mounting_arcsec,
                  "σ of each unit's mounting error per Euler angle about the type's β (--beta-deg)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 36000.0));
  cmd->add_option("--wrong-units", args->wrong_units,
                  "units mounted wrong, spread evenly over those judged (after --type-min-units)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100000));
  cmd->add_option("--wrong-deg", args->wrong_deg, "how far off a unit mounted wrong is (a drawn direction)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 180.0));
  cmd->add_option("--shift-after", args->shift_after,
                  "a fixture change after this unit: every β after it + --shift-arcsec (0: none)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100000));
  cmd->add_option("--shift-arcsec", args->shift_arcsec, "the fixture change in ψ ϑ γ")
      ->expected(3)
      ->capture_default_str()
      ->check(CLI::Range(-36000.0, 36000.0));
  cmd->add_option("--recalibrations", args->recalibrations,
                  "units calibrated again after the line, spread evenly over it")
      ->capture_default_str()
      ->check(CLI::Range(0, 100000));
  cmd->add_option("--slipped", args->slipped, "of the re-calibrated units, how many had their mount slip")
      ->capture_default_str()
      ->check(CLI::Range(0, 100000));
  cmd->add_option("--slip-arcsec", args->slip_arcsec, "how far a mount slipped (a drawn direction)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 36000.0));
  cmd->add_option("--type-history", args->type_history,
                  "line.type_history: the other units a unit is checked against")
      ->capture_default_str()
      ->check(CLI::Range(0, 1000));
  cmd->add_option("--type-min-units", args->type_min_units, "line.type_min_units: fewer others, not judged")
      ->capture_default_str()
      ->check(CLI::Range(10, 1000));
  cmd->add_option("--type-false-alarm", args->type_false_alarm, "line.type_false_alarm (SPEC §19.2)")
      ->capture_default_str()
      ->check(CLI::Range(1e-9, 0.5));
  cmd->add_option("--baseline", args->baseline, "the control limits from the first N units (SPEC §20.1)")
      ->capture_default_str()
      ->check(CLI::Range(2, 100000));
  cmd->add_option("--version-false-alarm", args->version_false_alarm,
                  "a re-calibration's false-alarm level (SPEC §18)")
      ->capture_default_str()
      ->check(CLI::Range(1e-9, 0.5));
  cmd->add_option(
         "--lines", args->lines,
         "lines of these units (line l seeded seed + l × its sessions): the rules' run lengths summed "
         "over them (median, 10 %–90 %)")
      ->capture_default_str()
      ->check(CLI::Range(1, 10000));
  cmd->add_option("--threads", args->threads, "worker threads (default: all cores)")
      ->check(CLI::Range(0, 256));
  cmd->add_flag("--json", args->json, "print one JSON object (with a row per unit and per re-calibration)");
  // (the units' serials are the line's own, LINE-0001 …)
  cmd->remove_option(cmd->get_option("--serial"));
  cmd->callback([args, cmd, &exit_code] {
    args->recalibrations_given = cmd->count("--recalibrations") > 0;
    args->slipped_given = cmd->count("--slipped") > 0;
    exit_code = RunLine(*args);
  });
}

}  // namespace astrocal::cli
