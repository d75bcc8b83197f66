#include "solve_command.h"

#include <fmt/format.h>

#include <chrono>
#include <cmath>
#include <iostream>

#include "acceptance_options.h"
#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/document_json.h"
#include "astrocal/core/calibration.h"
#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"
#include "calibration_text.h"
#include "exit_codes.h"

namespace astrocal::cli {

namespace {

using so3::kArcsecToRad;
using so3::kRadToArcsec;
using so3::kRadToDeg;

struct SolveArgs {
  std::string file;
  bool json = false;
  std::string estimator = EstimatorKindName(kDefaultEstimator);
  bool allow_gaps = false;
  std::vector<double> beta0_deg;
  double phi_min_deg = 0.5;
  double delta_min_deg = 10.0;
  double tolerance_rad = 1e-10;
  int max_iterations = 50;
  bool no_refraction = false;
  std::string star_weights = "sigma";
  bool batch_fixed_gyro = false, batch_fixed_cameras = false, batch_not_robust = false;
  AcceptanceArgs acceptance;  // SPEC §17
};

std::string Dms(double deg) {
  const double a = std::abs(deg);
  int d = static_cast<int>(a);
  int m = static_cast<int>((a - d) * 60.0);
  double s = ((a - d) * 60.0 - m) * 60.0;
  if (s >= 59.995) {
    s = 0.0;
    if (++m == 60) {
      m = 0;
      ++d;
    }
  }
  return fmt::format("{}{}° {:02d}′ {:05.2f}″", deg < 0 ? "−" : "", d, m, s);
}

std::string Axis(const Vector3d& v) {
  return fmt::format("[{:+.3f}, {:+.3f}, {:+.3f}]", v.x(), v.y(), v.z());
}

void PrintCondition(const ConditionReport& c) {
  std::cout << fmt::format("condition  {}\n", c.holds ? "holds" : "FAILS");
  std::cout << fmt::format("  Σ HᵀH eigenvalues {:.5f} {:.5f} {:.5f}; worst axis MF {} VF {}\n",
                           c.eigenvalues[0], c.eigenvalues[1], c.eigenvalues[2], Axis(c.worst_axis_mf),
                           Axis(c.worst_axis_vf));
  if (c.rank_holds)
    std::cout << fmt::format("  predicted σ per VF axis (weighted information) {:.2f} {:.2f} {:.2f}″\n",
                             c.predicted_sigma_vf_rad[0] * kRadToArcsec,
                             c.predicted_sigma_vf_rad[1] * kRadToArcsec,
                             c.predicted_sigma_vf_rad[2] * kRadToArcsec);
  std::cout << fmt::format("  {} increments of ≥ φ_min in {} axis bundle(s):\n", c.significant_increments,
                           c.bundles.size());
  for (size_t i = 0; i < c.bundles.size(); ++i) {
    const AxisBundle& b = c.bundles[i];
    std::cout << fmt::format("    #{} VF {} MF {}: {} increment(s), {:.1f}° in all\n", i + 1, Axis(b.axis_vf),
                             Axis(b.axis_mf), b.increments, b.total_angle_rad * kRadToDeg);
  }
  std::cout << "  " << c.advice << "\n";
}

void PrintIncrements(const IncrementalCalibration& cal) {
  std::cout << fmt::format("increments {} used, {} rejected; epochs {} usable, {} dropped\n",
                           cal.increments().size(), cal.rejected().size(), cal.epochs().size(),
                           cal.dropped_epochs().size());
  for (const RejectedIncrement& r : cal.rejected()) std::cout << "  rejected " << r.reason << "\n";
  for (const DroppedEpoch& d : cal.dropped_epochs())
    std::cout << fmt::format("  dropped epoch {} (t = {:.3f} s): {}\n", d.n, d.t_s, d.reason);
}

void PrintSolved(const Calibration& cal, const format::SessionFile& file, double solve_time_s) {
  const BetaEstimate& e = cal.estimate;
  const char* names[3] = {"ψ (yaw)  ", "ϑ (pitch)", "γ (roll) "};
  std::cout << fmt::format("estimator  {}: {} in {} iterations, cost {:.4g} → {:.4g} rad², {:.3f} s\n",
                           e.estimator, TerminationName(e.summary.termination), e.summary.iterations,
                           e.summary.cost_per_iteration.front(), e.summary.cost_per_iteration.back(),
                           solve_time_s);
  std::cout << fmt::format("verdict    {} — {}\n", VerdictName(cal.verdict.verdict), cal.verdict.reason);
  const auto sig = [](const Matrix3d& P) { return Vector3d(SigmaOf(P) * kRadToArcsec); };
  std::cout << "β of VF relative to MF, C_vf_to_mf = Rz(ψ)·Rx(ϑ)·Ry(γ):\n";
  const Vector3d s = sig(e.P_beta_rad2);
  for (int i = 0; i < 3; ++i) {
    const double deg = e.beta_rad[i] * kRadToDeg;
    std::cout << fmt::format("  {} = {:+.9f}°  ({})   σ = {:.3f}″\n", names[i], deg, Dms(deg), s[i]);
  }
  const Vector3d st = sig(e.P_beta_total_rad2), sc = sig(e.P_beta_camera_rad2), sg = sig(e.P_beta_gyro_rad2);
  std::cout << fmt::format(
      "  σ total (SPEC §13) {:.3f} {:.3f} {:.3f}″ — cameras' stage one {:.3f} {:.3f} {:.3f}″, "
      "gyro constants {:.3f} {:.3f} {:.3f}″ (when not co-estimated)\n",
      st[0], st[1], st[2], sc[0], sc[1], sc[2], sg[0], sg[1], sg[2]);
  if (!e.outliers.empty()) {
    std::cout << fmt::format("  {} outlying increment(s):", e.outliers.size());
    for (int n : e.outliers)
      std::cout << fmt::format(" {}→{}", cal.increments[static_cast<size_t>(n)].from_epoch_n,
                               cal.increments[static_cast<size_t>(n)].to_epoch_n);
    std::cout << "\n";
  }
  if (cal.paper && e.estimator != EstimatorKindName(EstimatorKind::kPaper)) {
    const Vector3d sp = sig(cal.paper->P_beta_rad2), spt = sig(cal.paper->P_beta_total_rad2);
    const Vector3d bp = cal.paper->beta_rad * kRadToDeg;
    std::cout << fmt::format(
        "  paper's estimate {:+.6f} {:+.6f} {:+.6f}°, σ {:.3f} {:.3f} {:.3f}″, total "
        "{:.3f} {:.3f} {:.3f}″\n",
        bp[0], bp[1], bp[2], sp[0], sp[1], sp[2], spt[0], spt[1], spt[2]);
  } else if (!cal.paper && !cal.paper_status.empty()) {
    std::cout << "  paper's estimate: none (" << cal.paper_status << ")\n";
  }
  if (cal.cramer_rao) {
    const Vector3d cu = cal.cramer_rao->sigma_unknown_rad() * kRadToArcsec;
    const Vector3d ck = cal.cramer_rao->sigma_known_rad() * kRadToArcsec;
    std::cout << fmt::format(
        "  Cramér–Rao bound {:.3f} {:.3f} {:.3f}″ (systematics known exactly: {:.3f} {:.3f} "
        "{:.3f}″)\n",
        cu[0], cu[1], cu[2], ck[0], ck[1], ck[2]);
  }
  // SPEC §15: the header's error model against the data (the same lines as `astrocal get`).
  if (e.model_check) std::cout << ModelCheckText(adapter::ToProto(cal).model_check());
  const Vector3d predicted = PredictedBetaSigmaRad(cal.condition, e.beta_rad) * kRadToArcsec;
  std::cout << fmt::format("  σ a weighted estimator would reach (§6 information): {:.3f} {:.3f} {:.3f}″\n",
                           predicted[0], predicted[1], predicted[2]);
  const Vector3d s_clb = SigmaOf(cal.P_clb_rad2) * kRadToArcsec;
  std::cout << fmt::format("  σ of θ_clb per MF axis {:.3f} {:.3f} {:.3f}″ (P_clb, SPEC §8)\n", s_clb[0],
                           s_clb[1], s_clb[2]);
  const ValidationFigures& v = cal.validation;
  std::cout << fmt::format(
      "validation φ_avu − φ_imu beyond 3σ_Σ: {} of {}; residual RMS per MF axis {:.2f} {:.2f} {:.2f}″ (mean "
      "{:+.2f} "
      "{:+.2f} {:+.2f}″)\n",
      v.increments_beyond_3sigma_before, v.before_calibration.size(), v.residual_rms_rad[0] * kRadToArcsec,
      v.residual_rms_rad[1] * kRadToArcsec, v.residual_rms_rad[2] * kRadToArcsec,
      v.residual_mean_rad[0] * kRadToArcsec, v.residual_mean_rad[1] * kRadToArcsec,
      v.residual_mean_rad[2] * kRadToArcsec);
  std::cout << fmt::format(
      "           dead reckoning inside ±3σ: {:.1f} % (x {:.1f}, y {:.1f}, z {:.1f} %)\n",
      100 * v.fraction_inside_3sigma_all, 100 * v.fraction_inside_3sigma[0],
      100 * v.fraction_inside_3sigma[1], 100 * v.fraction_inside_3sigma[2]);
  if (file.truth && file.truth->beta_rad) {
    const Vector3d d = BetaErrorRad(e.C_vf_to_mf, *file.truth->beta_rad);
    const Vector3d err = d * kRadToArcsec;
    const double nees = d.dot(e.P_beta_total_rad2.ldlt().solve(d));
    std::cout << fmt::format(
        "simulated truth: β error {:+.3f} {:+.3f} {:+.3f}″, NEES with the total {:.2f}\n", err[0], err[1],
        err[2], nees);
  }
}

int RunSolve(const SolveArgs& args) {
  const std::optional<EstimatorKind> kind = ParseEstimatorKind(args.estimator);
  if (!kind) {
    std::cerr << "astrocal solve: estimator \"" << args.estimator << "\" is not known; choose "
              << EstimatorKindChoices() << "\n";
    return kExitBadInput;
  }
  const Result<AcceptanceLimits> acceptance = AcceptanceOf(args.acceptance);
  if (!acceptance.ok()) {
    std::cerr << "astrocal solve: " << acceptance.status().message() << "\n";
    return kExitBadInput;
  }
  const auto t_start = std::chrono::steady_clock::now();
  Result<format::SessionFile> file = format::ReadSessionFile(args.file);
  if (!file.ok()) {
    std::cerr << "astrocal solve: " << file.status().message() << "\n";
    return kExitBadInput;
  }
  CalibrationOptions options;
  options.condition.phi_min_rad = args.phi_min_deg * so3::kDegToRad;
  options.condition.delta_min_rad = args.delta_min_deg * so3::kDegToRad;
  options.estimator.kind = *kind;
  options.estimator.batch_gyro_constants = !args.batch_fixed_gyro;
  options.estimator.batch_camera_errors = !args.batch_fixed_cameras;
  options.estimator.batch_robust = !args.batch_not_robust;
  options.estimator.gauss_newton.tolerance_rad = args.tolerance_rad;
  options.estimator.gauss_newton.max_iterations = args.max_iterations;
  options.star_unit.correct_refraction = !args.no_refraction;
  options.star_unit.weighting =
      args.star_weights == "equal" ? StarWeighting::kEqual : StarWeighting::kInverseVariance;
  if (!args.beta0_deg.empty()) {
    options.estimator.gauss_newton.beta0_rad =
        Vector3d(args.beta0_deg[0], args.beta0_deg[1], args.beta0_deg[2]) * so3::kDegToRad;
  }
  options.gaps =
      args.allow_gaps ? GapPolicy::kRejectIncrements : GapPolicy::kRefuse;  // the server's policy too
  options.acceptance = *acceptance;  // SPEC §17: judged as the line's server judges
  Result<IncrementalCalibration> cal = IncrementalCalibration::Create(file->device, options);
  if (!cal.ok()) {
    std::cerr << "astrocal solve: " << args.file << ": " << cal.status().message() << "\n";
    return kExitBadInput;
  }
  if (Status s = ReplaySession(file->epochs, file->imu, *cal); !s.ok()) {
    const bool gap = s.message().find("missing inside an epoch interval") != std::string::npos;
    std::cerr << "astrocal solve: " << args.file << ": " << s.message()
              << (gap ? " (--allow-gaps drops the increments across such a gap instead)" : "") << "\n";
    return kExitBadInput;
  }
  Result<Calibration> result = cal->Solve();
  const double solve_time_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  const ConditionReport& condition = cal->condition();

  if (args.json) {
    nlohmann::ordered_json out;
    if (result.ok()) {
      v1::Calibration document = adapter::ToProto(*result);  // the document the service stores (issue 26)
      document.mutable_summary()->set_time_s(solve_time_s);
      out = adapter::RenderDocument(document);
    } else {
      v1::Condition c;
      adapter::ToProto(condition, &c);
      v1::IncrementCounts increments;
      adapter::ToProto(cal->increments(), cal->rejected(), cal->dropped_epochs(), &increments);
      out = {{"serial", file->device.serial},
             {"estimator", args.estimator},
             {"error",
              {{"code", StatusCodeName(result.status().code())}, {"message", result.status().message()}}},
             {"condition", adapter::RenderDocument(c)},
             {"increments", adapter::RenderDocument(increments)}};
    }
    if (file->truth && file->truth->beta_rad && result.ok()) {
      // An Euler-angle difference, not BetaErrorRad: the numbers of this key are a contract.
      const Vector3d err =
          EulerAngleDifferenceRad(result->estimate.beta_rad, *file->truth->beta_rad) * kRadToArcsec;
      out["truth_error_arcsec"] = {err[0], err[1], err[2]};
    }
    std::cout << out.dump(2) << "\n";
  } else {
    std::cout << fmt::format(
        "session    {} · {} epochs · {} IMU samples · {:.1f} min\n", file->device.serial, file->epochs.size(),
        file->sample_count(),
        file->epochs.empty() ? 0.0 : (file->epochs.back().t_s - file->epochs.front().t_s) / 60.0);
    PrintCondition(condition);
    PrintIncrements(*cal);
    if (result.ok()) PrintSolved(*result, *file, solve_time_s);
  }
  if (!result.ok()) {
    std::cerr << "astrocal solve: " << args.file << ": " << result.status().message() << "\n";
    return ExitForSolveStatus(result.status().code());
  }
  return kExitOk;
}

}  // namespace

void AddSolveCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<SolveArgs>();
  CLI::App* cmd =
      app.add_subcommand("solve", "Calibrate one session file offline (SPEC §4–§9) and print β, σ_β, P_clb");
  cmd->add_option("FILE", args->file, "session file (SPEC §12 JSON Lines, plain or .gz)")->required();
  cmd->add_flag("--json", args->json, "print one JSON object instead of text");
  cmd->add_option(
         "--estimator", args->estimator,
         "estimator: paper (SPEC §7.2–§7.3), weighted, robust or batch (§7.4); the paper's is always "
         "computed beside the chosen one")
      ->capture_default_str()
      ->check(CLI::IsMember(EstimatorKindNames()));
  cmd->add_flag("--allow-gaps", args->allow_gaps,
                "drop increments whose interval has an IMU gap instead of refusing the session");
  cmd->add_option("--beta0-deg", args->beta0_deg, "start of Gauss–Newton ψ ϑ γ in degrees (default 0 0 0)")
      ->expected(3);
  cmd->add_option("--phi-min-deg", args->phi_min_deg, "smallest rotation counted by the §6 condition")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 90.0));
  cmd->add_option("--delta-min-deg", args->delta_min_deg, "smallest angle between two axis bundles (§6)")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 90.0));
  cmd->add_option("--tolerance-rad", args->tolerance_rad, "Gauss–Newton stops when |Δβ| is below this")
      ->capture_default_str()
      ->check(CLI::Range(1e-16, 1e-3));
  cmd->add_option("--max-iterations", args->max_iterations, "Gauss–Newton iteration cap")
      ->capture_default_str()
      ->check(CLI::Range(1, 10000));
  cmd->add_option("--star-weights", args->star_weights,
                  "weights of Wahba's problem: sigma (w = σ⁻², SPEC §5.3) or equal (every star alike)")
      ->capture_default_str()
      ->check(CLI::IsMember({"sigma", "equal"}));
  cmd->add_flag("--no-refraction", args->no_refraction, "do not remove refraction (vacuum sessions only)");
  cmd->add_flag(
      "--batch-fixed-gyro", args->batch_fixed_gyro,
      "batch: do not co-estimate the 12 gyro constants (their effect then goes to the total covariance)");
  cmd->add_flag("--batch-fixed-cameras", args->batch_fixed_cameras,
                "batch: do not co-estimate the cameras' stage-one errors (likewise)");
  cmd->add_flag("--batch-not-robust", args->batch_not_robust,
                "batch: no Huber loss, no faulty epochs left out");
  AddAcceptanceOptions(cmd, &args->acceptance);
  cmd->callback([args, &exit_code] { exit_code = RunSolve(*args); });
}

}  // namespace astrocal::cli
