#include "simulate_command.h"

#include <fmt/format.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <iostream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "adaptive_command.h"
#include "astrocal/core/calibration.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/monte_carlo.h"
#include "astrocal/sim/station.h"
#include "exit_codes.h"
#include "sim_args.h"

namespace astrocal::cli {

namespace {

using so3::kDegToRad;
using so3::kRadToArcsec;

int RunSimulate(const SimArgs& args, const std::string& output) {
  auto options = args.Options();
  if (!options.ok()) {
    std::cerr << "astrocal simulate: " << options.status().message() << "\n";
    return kExitBadInput;
  }
  if (options->scenario == sim::Scenario::kAdaptive)
    return RunSimulateAdaptive(*options, args.adaptive, output);
  auto station = sim::Station::Create(*options);
  if (!station.ok()) {
    std::cerr << "astrocal simulate: " << station.status().message() << "\n";
    return kExitBadInput;
  }
  auto simulated = station->Simulate(sim::BuiltInSky());
  if (!simulated.ok()) {
    std::cerr << "astrocal simulate: " << simulated.status().message() << "\n";
    return kExitFailure;
  }
  const format::SessionFile file = format::ToSessionFile(*simulated, *options);
  if (Status s = format::WriteSessionFile(file, output); !s.ok()) {
    std::cerr << "astrocal simulate: " << s.message() << "\n";
    return kExitFailure;
  }
  size_t min_stars = SIZE_MAX, total = 0;
  for (const EpochMeasurement& e : file.epochs) {
    min_stars = std::min(min_stars, e.stars.size());
    total += e.stars.size();
  }
  const double duration = file.imu.empty() ? 0.0 : file.device.imu.SampleTime(file.sample_count() - 1);
  std::cout << fmt::format(
      "{}: {} epochs, stars per epoch {} min / {:.1f} mean, {} samples, {:.1f} min ({} scenario, seed {})\n",
      output, file.epochs.size(), file.epochs.empty() ? 0 : min_stars,
      file.epochs.empty() ? 0.0 : static_cast<double>(total) / file.epochs.size(), file.sample_count(),
      duration / 60.0, args.scenario, args.seed);
  return kExitOk;
}

struct McArgs {
  SimArgs sim;
  int runs = 100;
  std::vector<std::string> estimators = EstimatorKindNames();
  int threads = 0;
  bool json = false;
  bool markdown = false;
  bool model_check_row = false;
  double model_check_confidence = ModelCheckOptions{}.confidence;
  int imu_type_history = 0;
  double imu_type_confidence = ModelCheckOptions{}.type_confidence;
};

// The model check's figures of one estimator (SPEC §15), for --json.
nlohmann::ordered_json ModelCheckStatistics(const sim::EstimatorStatistics& st) {
  nlohmann::ordered_json groups = nlohmann::ordered_json::object();
  for (const auto& [g, f] : st.group_failed_fraction) groups[g] = f;
  return {{"checked", st.checked},
          {"flagged_fraction", st.flagged_fraction},
          {"group_failed_fraction", groups},
          {"mean_nees_declared", st.mean_nees_declared},
          {"mean_nees_flagged", st.mean_nees_flagged},
          {"mean_nees_unflagged", st.mean_nees_unflagged}};
}

// One row of docs/ACCURACY.md's model-check table: the true errors, runs, flagged, groups, NEES.
void PrintModelCheckRow(const McArgs& args, const sim::EstimatorStatistics& st) {
  std::string errors;
  for (const std::string& e : args.sim.error_scale) errors += (errors.empty() ? "" : ", ") + e;
  std::string groups;
  for (const auto& [g, f] : st.group_failed_fraction)
    groups += fmt::format("{}{} {:.1f} %", groups.empty() ? "" : ", ", g, 100.0 * f);
  const auto num = [](double x) { return std::isfinite(x) ? fmt::format("{:.2f}", x) : std::string("–"); };
  const auto tri = [](const Vector3d& v) {
    return fmt::format("{:.1f} / {:.1f} / {:.1f}", v[0] * kRadToArcsec, v[1] * kRadToArcsec,
                       v[2] * kRadToArcsec);
  };
  std::cout << fmt::format("| {} | {} | {:.1f} % | {} | {} | {}{} | {} / {} | {} | {} |\n",
                           errors.empty() ? "as declared" : errors, st.checked, 100.0 * st.flagged_fraction,
                           groups.empty() ? "–" : groups, num(st.mean_nees_declared), num(st.mean_nees_total),
                           st.NeesTotalInsideBand() ? "" : " ✗", num(st.mean_nees_flagged),
                           num(st.mean_nees_unflagged), tri(st.rms_error_rad), tri(st.mean_sigma_total_rad));
}

int RunMonteCarlo(const McArgs& args) {
  sim::MonteCarloOptions mc;
  mc.estimators.clear();
  for (const std::string& e : args.estimators) {
    const std::optional<EstimatorKind> kind = ParseEstimatorKind(e);
    if (!kind) {
      std::cerr << "astrocal montecarlo: estimator \"" << e << "\" is not known; choose "
                << EstimatorKindChoices() << "\n";
      return kExitBadInput;
    }
    mc.estimators.push_back(*kind);
  }
  auto base = args.sim.Options();
  if (!base.ok()) {
    std::cerr << "astrocal montecarlo: " << base.status().message() << "\n";
    return kExitBadInput;
  }
  mc.base = *base;
  mc.runs = args.runs;
  if (mc.base.scenario == sim::Scenario::kAdaptive) {
    Result<sim::AdaptiveOptions> adaptive = args.sim.adaptive.Options();
    if (!adaptive.ok()) {
      std::cerr << "astrocal montecarlo: " << adaptive.status().message() << "\n";
      return kExitBadInput;
    }
    mc.adaptive = *adaptive;
    if (!args.sim.adaptive.target_from.empty())
      mc.target_from_scenario = *sim::ParseScenario(args.sim.adaptive.target_from);
  }
  mc.calibration.estimator.model_check.confidence = args.model_check_confidence;
  mc.imu_type_history = args.imu_type_history;
  mc.calibration.estimator.model_check.type_confidence = args.imu_type_confidence;
  mc.threads =
      args.threads > 0 ? args.threads : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  std::mutex print_mutex;
  const bool tty = ::isatty(2) != 0;
  const auto start = std::chrono::steady_clock::now();
  mc.progress = [&](int finished) {
    std::lock_guard<std::mutex> lock(print_mutex);
    const int width = 30;
    const int filled = width * finished / std::max(1, args.runs);
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    const std::string bar =
        std::string(static_cast<size_t>(filled), '#') + std::string(static_cast<size_t>(width - filled), '.');
    if (tty) {
      std::cerr << fmt::format("\r[{}] {}/{} runs, {:.0f} s", bar, finished, args.runs, elapsed)
                << std::flush;
      if (finished == args.runs) std::cerr << "\n";
    } else if (finished == args.runs || finished % std::max(1, args.runs / 10) == 0) {
      std::cerr << fmt::format("montecarlo: {}/{} runs, {:.0f} s\n", finished, args.runs, elapsed);
    }
  };
  const sim::MonteCarloReport report = sim::RunMonteCarlo(mc, sim::BuiltInSky());

  int solved = 0;
  for (const sim::EstimatorStatistics& st : report.estimators) solved = std::max(solved, st.solved);
  nlohmann::ordered_json out = {{"scenario", args.sim.scenario},
                                {"runs", args.runs},
                                {"solved", solved},
                                {"failed", args.runs - solved},
                                {"first_seed", base->seed},
                                {"elapsed_s", report.elapsed_s},
                                {"bound_sigma_arcsec", Arcsec(report.bound_sigma_rad)},
                                {"bound_known_sigma_arcsec", Arcsec(report.bound_known_sigma_rad)},
                                {"estimators", nlohmann::ordered_json::array()}};
  if (report.adaptive) out["adaptive"] = AdaptiveJson(*report.adaptive);
  const bool text = !args.json && !args.markdown && !args.model_check_row;
  if (text)
    std::cout << fmt::format(
        "{} runs of `{}` (seeds {}…), {:.0f} s; Cramér–Rao bound σ {:.3f} {:.3f} {:.3f}″ "
        "(systematics known: {:.3f} {:.3f} {:.3f}″)\n",
        args.runs, args.sim.scenario, base->seed, report.elapsed_s, report.bound_sigma_rad[0] * kRadToArcsec,
        report.bound_sigma_rad[1] * kRadToArcsec, report.bound_sigma_rad[2] * kRadToArcsec,
        report.bound_known_sigma_rad[0] * kRadToArcsec, report.bound_known_sigma_rad[1] * kRadToArcsec,
        report.bound_known_sigma_rad[2] * kRadToArcsec);
  if ((text || args.markdown) && report.adaptive) std::cout << AdaptiveText(*report.adaptive);
  std::vector<std::string> failures;
  for (const sim::EstimatorStatistics& st : report.estimators) {
    const char* name = EstimatorKindName(st.kind);
    for (const std::string& f : st.failures) failures.push_back(std::string(name) + ": " + f);
    nlohmann::ordered_json e = {{"estimator", name}, {"solved", st.solved}};
    if (st.solved > 0) {
      e["mean_error_arcsec"] = Arcsec(st.mean_error_rad);
      e["rms_error_arcsec"] = Arcsec(st.rms_error_rad);
      e["mean_sigma_arcsec"] = Arcsec(st.mean_sigma_rad);
      e["mean_sigma_total_arcsec"] = Arcsec(st.mean_sigma_total_rad);
      e["mean_nees"] = st.mean_nees;
      e["mean_nees_total"] = st.mean_nees_total;
      e["nees_band_95"] = {st.nees_band_lo, st.nees_band_hi};
      e["nees_inside_band"] = st.mean_nees >= st.nees_band_lo && st.mean_nees <= st.nees_band_hi;
      e["nees_total_inside_band"] = st.NeesTotalInsideBand();
      e["fraction_inside_3sigma"] = {st.inside_3sigma[0], st.inside_3sigma[1], st.inside_3sigma[2]};
      e["fraction_inside_3sigma_total"] = {st.inside_3sigma_total[0], st.inside_3sigma_total[1],
                                           st.inside_3sigma_total[2]};
      e["rms_over_bound"] = {st.rms_over_bound[0], st.rms_over_bound[1], st.rms_over_bound[2]};
      e["outliers_per_run"] = st.outliers_found;
      e["faulty_epochs_found"] = st.outliers_true_found;
      if (st.checked > 0) e["model_check"] = ModelCheckStatistics(st);
    }
    out["estimators"].push_back(e);
    if (!text) continue;
    std::cout << fmt::format("estimator {} ({} solved):\n", name, st.solved);
    if (st.solved == 0) continue;
    std::cout << "  angle        mean err    RMS err   mean σ  mean σ_total  inside 3σ_total  RMS/bound\n";
    const char* names[3] = {"ψ (yaw)  ", "ϑ (pitch)", "γ (roll) "};
    for (int i = 0; i < 3; ++i)
      std::cout << fmt::format("  {}  {:+8.3f}″  {:8.3f}″ {:7.3f}″  {:9.3f}″      {:6.1f} %        {:5.2f}\n",
                               names[i], st.mean_error_rad[i] * kRadToArcsec,
                               st.rms_error_rad[i] * kRadToArcsec, st.mean_sigma_rad[i] * kRadToArcsec,
                               st.mean_sigma_total_rad[i] * kRadToArcsec, 100 * st.inside_3sigma_total[i],
                               st.rms_over_bound[i]);
    std::cout << fmt::format(
        "  mean NEES {:.2f} with its own P_β, {:.2f} with P_β,total; χ² 95 % band for {} runs "
        "[{:.2f}, {:.2f}]: total {}\n",
        st.mean_nees, st.mean_nees_total, st.solved, st.nees_band_lo, st.nees_band_hi,
        st.NeesTotalInsideBand() ? "consistent" : "NOT consistent");
    if (st.outliers_found > 0 || st.outliers_true_found > 0)
      std::cout << fmt::format("  outlying increments flagged per run {:.2f}; faulty epochs found {:.0f} %\n",
                               st.outliers_found, 100 * st.outliers_true_found);
    if (st.checked > 0) {
      std::string groups;
      for (const auto& [g, f] : st.group_failed_fraction)
        groups += fmt::format("{}{} {:.1f} %", groups.empty() ? "" : ", ", g, 100.0 * f);
      std::cout << fmt::format(
          "  model check (SPEC §15): {:.1f} % of {} runs flagged{}{}; mean NEES with the header's model "
          "{:.2f}, "
          "widened {:.2f} (flagged runs {:.2f}, others {:.2f})\n",
          100.0 * st.flagged_fraction, st.checked, groups.empty() ? "" : ": ", groups, st.mean_nees_declared,
          st.mean_nees_total, st.mean_nees_flagged, st.mean_nees_unflagged);
    }
  }
  if (!failures.empty()) {
    out["failures"] = failures;
    if (text) std::cout << fmt::format("  {} estimate(s) failed; first: {}\n", failures.size(), failures[0]);
  }
  if (args.json) std::cout << out.dump(2) << "\n";
  if (args.model_check_row)
    for (const sim::EstimatorStatistics& st : report.estimators)
      if (st.checked > 0) PrintModelCheckRow(args, st);
  if (args.markdown) {
    const auto tri = [](const Vector3d& v, double scale, const char* f) {
      return fmt::format(fmt::runtime(std::string(f) + " / " + f + " / " + f), v[0] * scale, v[1] * scale,
                         v[2] * scale);
    };
    std::cout << fmt::format(
        "Cramér–Rao bound σ (ψ / ϑ / γ): {} ″ (systematics known exactly: {} ″); {} runs, "
        "{:.0f} s.\n\n",
        tri(report.bound_sigma_rad, kRadToArcsec, "{:.2f}"),
        tri(report.bound_known_sigma_rad, kRadToArcsec, "{:.2f}"), args.runs, report.elapsed_s);
    std::cout << "| estimator | solved | RMS error ψ / ϑ / γ (″) | mean σ_total (″) | mean σ own (″) | NEES "
                 "total | "
                 "NEES own | inside ±3σ_total | RMS / bound |\n";
    std::cout << "|---|---|---|---|---|---|---|---|---|\n";
    for (const sim::EstimatorStatistics& st : report.estimators) {
      if (st.solved == 0) {
        std::cout << fmt::format("| {} | 0 | | | | | | | |\n", EstimatorKindName(st.kind));
        continue;
      }
      std::cout << fmt::format(
          "| {} | {} | {} | {} | {} | {:.2f}{} | {:.2f} | {} % | {} |\n", EstimatorKindName(st.kind),
          st.solved, tri(st.rms_error_rad, kRadToArcsec, "{:.2f}"),
          tri(st.mean_sigma_total_rad, kRadToArcsec, "{:.2f}"),
          tri(st.mean_sigma_rad, kRadToArcsec, "{:.2f}"), st.mean_nees_total,
          st.NeesTotalInsideBand() ? "" : " ✗", st.mean_nees, tri(st.inside_3sigma_total, 100.0, "{:.0f}"),
          tri(st.rms_over_bound, 1.0, "{:.2f}"));
    }
    const sim::EstimatorStatistics& any = report.estimators.front();
    std::cout << fmt::format("\nχ² 95 % band of the mean NEES over {} runs: [{:.2f}, {:.2f}] (✗: outside).\n",
                             any.solved, any.nees_band_lo, any.nees_band_hi);
    for (const sim::EstimatorStatistics& st : report.estimators)
      if (st.outliers_found > 0.0 || st.outliers_true_found > 0.0)
        std::cout << fmt::format("{}: {:.2f} increments flagged per run; faulty epochs found {:.0f} %.\n",
                                 EstimatorKindName(st.kind), st.outliers_found, 100 * st.outliers_true_found);
  }
  return solved > 0 ? kExitOk : kExitConditionFailed;
}

}  // namespace

void AddSimulateCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<SimArgs>();
  auto output = std::make_shared<std::string>();
  CLI::App* cmd =
      app.add_subcommand("simulate", "Write a simulated session (station model with known truth)");
  args->Add(cmd);
  args->adaptive.Add(cmd, false);
  cmd->add_option("--seed", args->seed, "random seed; the same arguments give the same file, byte for byte")
      ->capture_default_str();
  cmd->add_option("-o,--output", *output, "session file to write (gzip when it ends in .gz)")->required();
  cmd->callback([args, output, &exit_code] { exit_code = RunSimulate(*args, *output); });
}

void AddMonteCarloCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<McArgs>();
  CLI::App* cmd =
      app.add_subcommand("montecarlo", "Solve many seeded simulated sessions and report error statistics");
  args->sim.Add(cmd);
  args->sim.adaptive.Add(cmd, true);
  cmd->add_option("--runs", args->runs, "number of sessions")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  cmd->add_option("--seed", args->sim.seed, "seed of the first run; run r uses seed + r")
      ->capture_default_str();
  cmd->add_option("--estimator", args->estimators,
                  "estimator(s) to run on the same sessions: paper weighted robust batch")
      ->capture_default_str()
      ->check(CLI::IsMember(EstimatorKindNames()));
  cmd->add_option("--threads", args->threads, "worker threads (default: all cores)")
      ->check(CLI::Range(0, 256));
  cmd->add_flag("--json", args->json, "print one JSON object");
  cmd->add_flag("--markdown", args->markdown, "print the table of docs/ACCURACY.md instead of text");
  cmd->add_flag("--model-check-row", args->model_check_row,
                "print one row of docs/ACCURACY.md's model-check table (SPEC §15) per checked estimator");
  cmd->add_option(
         "--model-check-confidence", args->model_check_confidence,
         "batch: the one-sided confidence of the upper bound a failed group is widened by (SPEC §15)")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 0.999));
  cmd->add_option("--imu-type-history", args->imu_type_history,
                  "batch: the runs are units of one IMU type in order, and each run's model check pools the "
                  "gyro constants of the N runs before it (SPEC §15 \"Units of one type\"; 0: each alone)")
      ->capture_default_str()
      ->check(CLI::Range(0, 100000));
  cmd->add_option(
         "--imu-type-confidence", args->imu_type_confidence,
         "batch: the one-sided confidence of the bound a failed pooled group is widened by (0.5: about "
         "the pooled estimate)")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 0.999));
  cmd->callback([args, &exit_code] { exit_code = RunMonteCarlo(*args); });
}

}  // namespace astrocal::cli
