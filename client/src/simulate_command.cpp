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

#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "astrocal/sim/station.h"
#include "exit_codes.h"
#include "simulated_file.h"

namespace astrocal::cli {

namespace {

using so3::kDegToRad;
using so3::kRadToArcsec;

// The simulation options a command line can set; shared by simulate and montecarlo.
struct SimArgs {
  std::string scenario = "paper";
  uint64_t seed = 1;
  std::vector<double> beta_deg = {32.0, -7.0, 12.0};
  bool noiseless = false;
  bool no_enu = false;
  std::string serial = "SIM-0001";
  bool no_gyro_noise = false, no_gyro_bias = false, no_gyro_scale_misalignment = false;
  bool no_star_noise = false, no_camera_errors = false, no_refraction = false;
  double sigma_star_arcsec = 2.0;
  double sigma_alpha_arcsec = 1.5;

  void Add(CLI::App* cmd) {
    cmd->add_option("--scenario", scenario, "paper | single-axis | static")
        ->capture_default_str()
        ->check(CLI::IsMember({"paper", "single-axis", "static"}));
    cmd->add_option("--beta-deg", beta_deg, "true β = ψ ϑ γ in degrees")->expected(3)->capture_default_str();
    cmd->add_flag("--noiseless", noiseless, "turn every error off (gyro, star noise, camera α errors)");
    cmd->add_flag("--no-enu", no_enu, "leave enu_deg out of the epochs (the vertical then comes from ERFA)");
    cmd->add_option("--serial", serial, "unit serial in the header")->capture_default_str();
    cmd->add_flag("--no-gyro-noise", no_gyro_noise, "no gyro white noise (angle random walk)");
    cmd->add_flag("--no-gyro-bias", no_gyro_bias, "no gyro bias");
    cmd->add_flag("--no-gyro-scale-misalignment", no_gyro_scale_misalignment,
                  "no gyro scale factor or misalignment");
    cmd->add_flag("--no-star-noise", no_star_noise, "no star direction noise");
    cmd->add_flag("--no-camera-errors", no_camera_errors, "header camera angles α are exact");
    cmd->add_flag("--no-refraction", no_refraction, "no atmosphere (vacuum)");
    cmd->add_option("--sigma-star-arcsec", sigma_star_arcsec, "σ of one bright star's direction")
        ->capture_default_str()
        ->check(CLI::Range(0.01, 100.0));
    cmd->add_option("--sigma-alpha-arcsec", sigma_alpha_arcsec, "stage-one σ of cameras 2.. per axis")
        ->capture_default_str()
        ->check(CLI::Range(0.0, 100.0));
  }

  Result<sim::SimulationOptions> Options() const {
    auto scen = sim::ParseScenario(scenario);
    if (!scen.ok()) return scen.status();
    sim::SimulationOptions o;
    o.scenario = *scen;
    o.seed = seed;
    o.serial = serial;
    o.beta_rad = Vector3d(beta_deg[0], beta_deg[1], beta_deg[2]) * kDegToRad;
    o.with_enu = !no_enu;
    for (size_t i = 0; i < o.cameras.size(); ++i) {
      o.cameras[i].sigma_star_arcsec = sigma_star_arcsec;
      if (i > 0) o.cameras[i].sigma_alpha_arcsec = sigma_alpha_arcsec;
    }
    if (noiseless) o.SetNoiseless();
    if (no_gyro_noise) o.gyro_white_noise = false;
    if (no_gyro_bias) o.gyro_bias = false;
    if (no_gyro_scale_misalignment) o.gyro_scale_and_misalignment = false;
    if (no_star_noise) o.star_noise = false;
    if (no_camera_errors) o.camera_alpha_errors = false;
    if (no_refraction) {
      o.refraction = false;
      o.site.refractive_index = 1.0;
    }
    return o;
  }
};

int RunSimulate(const SimArgs& args, const std::string& output) {
  auto options = args.Options();
  if (!options.ok()) {
    std::cerr << "astrocal simulate: " << options.status().message() << "\n";
    return kExitBadInput;
  }
  auto station = sim::Station::Create(*options);
  if (!station.ok()) {
    std::cerr << "astrocal simulate: " << station.status().message() << "\n";
    return kExitBadInput;
  }
  auto simulated = station->Simulate(BuiltInSky());
  if (!simulated.ok()) {
    std::cerr << "astrocal simulate: " << simulated.status().message() << "\n";
    return kExitFailure;
  }
  const session::SessionFile file = ToSessionFile(*simulated, *options);
  if (Status s = session::WriteSessionFile(file, output); !s.ok()) {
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

// Wilson–Hilferty: the p-quantile of χ²(k), accurate to < 0.5 % for k ≥ 30.
double ChiSquareQuantile(double k, double z) {
  const double a = 2.0 / (9.0 * k);
  return k * std::pow(1.0 - a + z * std::sqrt(a), 3);
}

struct RunResult {
  bool ok = false;
  std::string error;
  Vector3d error_rad = Vector3d::Zero();
  Vector3d sigma_rad = Vector3d::Zero();
  double nees = 0.0;
};

struct McArgs {
  SimArgs sim;
  int runs = 100;
  std::vector<std::string> estimators = {"paper"};
  int threads = 0;
  bool json = false;
};

int RunMonteCarlo(const McArgs& args) {
  for (const std::string& e : args.estimators) {
    if (e != "paper") {
      std::cerr << "astrocal montecarlo: estimator \"" << e << "\" is not available; known: paper\n";
      return kExitBadInput;
    }
  }
  auto base = args.sim.Options();
  if (!base.ok()) {
    std::cerr << "astrocal montecarlo: " << base.status().message() << "\n";
    return kExitBadInput;
  }
  const sim::SkyIndex& sky = BuiltInSky();
  const int threads = args.threads > 0 ? args.threads : std::max(1u, std::thread::hardware_concurrency());
  std::vector<RunResult> results(static_cast<size_t>(args.runs));
  std::atomic<int> next{0}, done{0};
  std::mutex print_mutex;
  const bool tty = ::isatty(2) != 0;
  const auto start = std::chrono::steady_clock::now();
  const auto progress = [&](int finished) {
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
  const auto worker = [&] {
    for (int r = next++; r < args.runs; r = next++) {
      sim::SimulationOptions o = *base;
      o.seed = base->seed + static_cast<uint64_t>(r);
      RunResult& out = results[static_cast<size_t>(r)];
      auto station = sim::Station::Create(o);
      auto s = station.ok() ? station->Simulate(sky) : Result<sim::SimulatedSession>(station.status());
      if (!s.ok()) {
        out.error = s.status().message();
      } else {
        auto cal = IncrementalCalibration::Create(s->device);
        Status st = cal.ok() ? ReplaySession(s->epochs, s->imu, *cal) : cal.status();
        if (st.ok()) {
          auto result = cal->Solve();
          if (result.ok()) {
            out.ok = true;
            out.error_rad = result->estimate.beta_rad - s->truth.beta_rad;
            const Matrix3d& P = result->estimate.P_beta_rad2;
            out.sigma_rad = P.diagonal().cwiseSqrt();
            out.nees = out.error_rad.dot(P.ldlt().solve(out.error_rad));
          } else {
            out.error = result.status().message();
          }
        } else {
          out.error = st.message();
        }
      }
      progress(++done);
    }
  };
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) pool.emplace_back(worker);
  for (auto& t : pool) t.join();

  // Statistics over the runs that gave a calibration.
  int n = 0;
  Vector3d mean = Vector3d::Zero(), sq = Vector3d::Zero(), sigma = Vector3d::Zero(),
           inside = Vector3d::Zero();
  double nees = 0.0;
  std::vector<std::string> failures;
  for (const RunResult& r : results) {
    if (!r.ok) {
      failures.push_back(r.error);
      continue;
    }
    ++n;
    mean += r.error_rad;
    sq += r.error_rad.cwiseAbs2();
    sigma += r.sigma_rad;
    nees += r.nees;
    for (int i = 0; i < 3; ++i) inside[i] += std::abs(r.error_rad[i]) <= 3.0 * r.sigma_rad[i] ? 1.0 : 0.0;
  }
  nlohmann::ordered_json out = {{"scenario", args.sim.scenario},
                                {"runs", args.runs},
                                {"solved", n},
                                {"failed", failures.size()},
                                {"first_seed", base->seed}};
  if (n > 0) {
    mean /= n;
    const Vector3d rms = (sq / n).cwiseSqrt();
    sigma /= n;
    inside /= n;
    nees /= n;
    const double lo = ChiSquareQuantile(3.0 * n, -1.959964) / n,
                 hi = ChiSquareQuantile(3.0 * n, 1.959964) / n;
    const auto arcsec = [](const Vector3d& v) {
      return std::vector<double>{v[0] * kRadToArcsec, v[1] * kRadToArcsec, v[2] * kRadToArcsec};
    };
    out["estimators"] = nlohmann::ordered_json::array();
    for (const std::string& e : args.estimators) {
      out["estimators"].push_back({{"estimator", e},
                                   {"mean_error_arcsec", arcsec(mean)},
                                   {"rms_error_arcsec", arcsec(rms)},
                                   {"mean_sigma_arcsec", arcsec(sigma)},
                                   {"mean_nees", nees},
                                   {"nees_band_95", {lo, hi}},
                                   {"nees_inside_band", nees >= lo && nees <= hi},
                                   {"fraction_inside_3sigma", {inside[0], inside[1], inside[2]}}});
      if (!args.json) {
        std::cout << fmt::format("{} runs of `{}` ({} solved), estimator {}:\n", args.runs, args.sim.scenario,
                                 n, e);
        std::cout << fmt::format("  angle        mean err    RMS err    mean σ   inside 3σ\n");
        const char* names[3] = {"ψ (yaw)  ", "ϑ (pitch)", "γ (roll) "};
        for (int i = 0; i < 3; ++i)
          std::cout << fmt::format("  {}  {:+8.3f}″  {:8.3f}″  {:8.3f}″   {:5.1f} %\n", names[i],
                                   mean[i] * kRadToArcsec, rms[i] * kRadToArcsec, sigma[i] * kRadToArcsec,
                                   100 * inside[i]);
        std::cout << fmt::format("  mean NEES {:.2f}, χ² 95 % band for {} runs [{:.2f}, {:.2f}]: {}\n", nees,
                                 n, lo, hi, nees >= lo && nees <= hi ? "consistent" : "NOT consistent");
      }
    }
  }
  if (!failures.empty()) {
    out["failures"] = failures;
    if (!args.json)
      std::cout << fmt::format("  {} run(s) gave no calibration; first: {}\n", failures.size(), failures[0]);
  }
  if (args.json) std::cout << out.dump(2) << "\n";
  return n > 0 ? kExitOk : kExitConditionFailed;
}

}  // namespace

void AddSimulateCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<SimArgs>();
  auto output = std::make_shared<std::string>();
  CLI::App* cmd =
      app.add_subcommand("simulate", "Write a simulated session (station model with known truth)");
  args->Add(cmd);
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
  cmd->add_option("--runs", args->runs, "number of sessions")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  cmd->add_option("--seed", args->sim.seed, "seed of the first run; run r uses seed + r")
      ->capture_default_str();
  cmd->add_option("--estimator", args->estimators, "estimator(s) to run: paper")->capture_default_str();
  cmd->add_option("--threads", args->threads, "worker threads (default: all cores)")
      ->check(CLI::Range(0, 256));
  cmd->add_flag("--json", args->json, "print one JSON object");
  cmd->callback([args, &exit_code] { exit_code = RunMonteCarlo(*args); });
}

}  // namespace astrocal::cli
