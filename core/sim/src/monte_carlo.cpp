// See monte_carlo.h.
#include "astrocal/sim/monte_carlo.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <map>
#include <set>
#include <string>
#include <thread>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "internal.h"

namespace astrocal::sim {

namespace {

struct EstimateOfRun {
  bool ok = false;
  std::string error;
  Vector3d error_rad = Vector3d::Zero();
  Matrix3d P = Matrix3d::Zero(), P_total = Matrix3d::Zero();
  int outliers = 0;
  int faults_found = 0;
  bool checked = false, flagged = false;
  std::vector<std::string> failed_groups;
  std::vector<ModelCheckTest> tests;  // the check's own tests (under the header's model)
  Vector3d declared_error_rad = Vector3d::Zero();
  Matrix3d P_declared = Matrix3d::Zero();
};

struct Run {
  std::vector<EstimateOfRun> estimates;
  bool adaptive = false, stopped_by_planner = false;
  double duration_s = 0.0;
  Vector3d target_rad = Vector3d::Zero();
  bool has_bound = false;
  Matrix3d bound = Matrix3d::Zero(), bound_known = Matrix3d::Zero();
  int faults = 0;
};

double Nees(const Vector3d& e, const Matrix3d& P) {
  Eigen::LDLT<Matrix3d> ldlt(P);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 0.0)) return std::nan("");
  return e.dot(ldlt.solve(e));
}

Result<Vector3d> FixedScheduleSigmaTotal(const SimulationOptions& o, const SkyIndex& sky,
                                         const CalibrationOptions& calibration) {
  CalibrationOptions c = calibration;
  c.estimator.kind = kDefaultEstimator;
  Result<Calibration> cal = SimulateAndSolve(o, sky, c);
  if (!cal.ok()) return cal.status();
  return SigmaOf(cal->estimate.P_beta_total_rad2);
}

void SolveRun(const MonteCarloOptions& options, const SkyIndex& sky, int r, Run& run) {
  run.estimates.resize(options.estimators.size());
  const auto fail_all = [&](const std::string& why) {
    for (EstimateOfRun& e : run.estimates) e.error = why;
  };
  SimulationOptions o = options.base;
  o.seed = options.base.seed + static_cast<uint64_t>(r);
  Result<SimulatedSession> s = InvalidArgument("not simulated");
  if (o.scenario == Scenario::kAdaptive) {
    AdaptiveOptions a = options.adaptive;
    if (options.target_from_scenario) {
      // The same unit on the fixed schedule: its σ_total is this run's target.
      SimulationOptions fixed = o;
      fixed.scenario = *options.target_from_scenario;
      Result<Vector3d> sigma = FixedScheduleSigmaTotal(fixed, sky, options.calibration);
      if (!sigma.ok()) return fail_all("the fixed schedule: " + sigma.status().message());
      a.planner.target_sigma_rad = *sigma;
    }
    Result<AdaptiveSession> adaptive = SimulateAdaptive(o, a, sky, options.calibration);
    if (!adaptive.ok()) return fail_all(adaptive.status().message());
    run.adaptive = true;
    run.stopped_by_planner = adaptive->stopped_by_planner;
    run.duration_s = adaptive->duration_s;
    run.target_rad = a.planner.target_sigma_rad;
    s = std::move(adaptive->session);
  } else {
    auto station = Station::Create(o);
    if (!station.ok()) return fail_all(station.status().message());
    s = station->Simulate(sky);
  }
  if (!s.ok()) return fail_all(s.status().message());
  auto cal = IncrementalCalibration::Create(s->device, options.calibration);
  if (!cal.ok()) return fail_all(cal.status().message());
  if (Status st = ReplaySession(s->epochs, s->imu, *cal); !st.ok()) return fail_all(st.message());
  if (!cal->condition().holds)
    return fail_all("the two-distinct-axes condition fails: " + cal->condition().advice);
  const SessionView view{&cal->device(), cal->epochs(), cal->increments()};
  if (auto crb = ComputeCramerRao(view, s->truth.C_vf_to_mf); crb.ok()) {
    run.has_bound = true;
    run.bound = crb->P_beta_unknown_rad2;
    run.bound_known = crb->P_beta_known_rad2;
  }
  const std::set<int64_t> faulty(s->truth.outlier_epochs.begin(), s->truth.outlier_epochs.end());
  run.faults = static_cast<int>(faulty.size());
  for (size_t k = 0; k < options.estimators.size(); ++k) {
    EstimatorOptions eo = options.calibration.estimator;
    eo.kind = options.estimators[k];
    auto est = Estimate(view, eo);
    EstimateOfRun& out = run.estimates[k];
    if (!est.ok()) {
      out.error = est.status().message();
      continue;
    }
    out.ok = true;
    // The error as a rotation, carried to the Euler angles at the truth (estimator.h).
    out.error_rad = BetaErrorRad(est->C_vf_to_mf, s->truth.beta_rad);
    out.P = est->P_beta_rad2;
    out.P_total = est->P_beta_total_rad2;
    out.outliers = static_cast<int>(est->outliers.size());
    if (est->model_check) {
      const ModelCheck& mc = *est->model_check;
      out.checked = true;
      out.flagged = !mc.consistent;
      out.tests = mc.tests;
      for (const ModelCheckTest& t : mc.tests)
        if (t.failed) out.failed_groups.push_back(t.group);
      for (const ModelCheckTest& t : mc.type_tests)
        if (t.failed) out.failed_groups.push_back("imu_type " + t.group);
      out.declared_error_rad = BetaErrorRad(mc.declared_C_vf_to_mf, s->truth.beta_rad);
      out.P_declared = mc.declared_P_beta_total_rad2;
    }
    std::set<int64_t> found;
    for (int n : est->outliers) {
      const Increment& inc = cal->increments()[static_cast<size_t>(n)];
      for (int64_t epoch : {inc.from_epoch_n, inc.to_epoch_n})
        if (faulty.count(epoch)) found.insert(epoch);
    }
    out.faults_found = static_cast<int>(found.size());
  }
}

AdaptiveStatistics Summarize(const MonteCarloOptions& options, const std::vector<Run>& runs) {
  AdaptiveStatistics a;
  size_t k_default = options.estimators.size();
  for (size_t k = 0; k < options.estimators.size(); ++k)
    if (options.estimators[k] == kDefaultEstimator) k_default = k;
  int reached = 0, with_target = 0;
  for (const Run& run : runs) {
    if (!run.adaptive) continue;
    ++a.runs;
    a.minutes.push_back(run.duration_s / 60.0);
    a.stopped_by_planner += run.stopped_by_planner ? 1.0 : 0.0;
    a.mean_target_rad += run.target_rad;
    if (k_default < run.estimates.size() && run.estimates[k_default].ok &&
        (run.target_rad.array() > 0).any()) {
      ++with_target;
      const Vector3d sigma = SigmaOf(run.estimates[k_default].P_total);
      bool ok = true;
      for (int i = 0; i < 3; ++i)
        ok = ok && (run.target_rad[i] <= 0 || sigma[i] <= run.target_rad[i] * (1 + 1e-9));
      reached += ok ? 1 : 0;
    }
  }
  if (a.runs > 0) {
    a.median_minutes = Quantile(a.minutes, 0.5);
    a.p90_minutes = Quantile(a.minutes, 0.9);
    a.max_minutes = Quantile(a.minutes, 1.0);
    a.stopped_by_planner /= a.runs;
    a.mean_target_rad /= a.runs;
  }
  a.reached_target = with_target > 0 ? static_cast<double>(reached) / with_target : std::nan("");
  return a;
}

}  // namespace

Result<Calibration> SimulateAndSolve(const SimulationOptions& o, const SkyIndex& sky,
                                     const CalibrationOptions& calibration) {
  Result<Station> station = Station::Create(o);
  if (!station.ok()) return station.status();
  Result<SimulatedSession> s = station->Simulate(sky);
  if (!s.ok()) return s.status();
  Result<IncrementalCalibration> cal = IncrementalCalibration::Create(s->device, calibration);
  if (!cal.ok()) return cal.status();
  if (Status st = ReplaySession(s->epochs, s->imu, *cal); !st.ok()) return st;
  EstimatorOptions eo = calibration.estimator;
  eo.model_check.imu_type_evidence.reset();  // the unit's alone
  return cal->Solve(eo);
}

MonteCarloReport RunMonteCarlo(const MonteCarloOptions& options, const SkyIndex& sky) {
  const auto start = std::chrono::steady_clock::now();
  std::vector<Run> runs(static_cast<size_t>(std::max(options.runs, 0)));
  std::atomic<int> done{0};
  ForEachIndex(options.runs, options.threads, [&](int r) {
    SolveRun(options, sky, r, runs[static_cast<size_t>(r)]);
    const int finished = ++done;
    if (options.progress) options.progress(finished);
  });
  // Units of one IMU type in run order: the batch of run r again, its check pooled with the header-model
  // tests of runs r − W … r − 1 (which the first pass gave; they do not depend on the pooling).
  const auto batch = std::find(options.estimators.begin(), options.estimators.end(), EstimatorKind::kBatch);
  if (options.imu_type_history > 0 && batch != options.estimators.end()) {
    const size_t k = static_cast<size_t>(batch - options.estimators.begin());
    std::vector<std::optional<std::vector<ModelCheckTest>>> header_tests(runs.size());
    for (size_t r = 0; r < runs.size(); ++r)
      if (runs[r].estimates[k].checked) header_tests[r] = runs[r].estimates[k].tests;
    ForEachIndex(options.runs, options.threads, [&](int r) {
      ImuTypeEvidence ev;
      ev.imu_type = "simulated";
      for (int q = std::max(0, r - options.imu_type_history); q < r; ++q)
        if (const auto& tests = header_tests[static_cast<size_t>(q)]) ev.Add(*tests);
      if (ev.sessions == 0) return;
      MonteCarloOptions o = options;
      o.estimators = {EstimatorKind::kBatch};
      o.calibration.estimator.model_check.imu_type_evidence = std::move(ev);
      Run again;
      SolveRun(o, sky, r, again);
      runs[static_cast<size_t>(r)].estimates[k] = std::move(again.estimates[0]);
    });
  }

  MonteCarloReport report;
  report.runs = options.runs;
  Vector3d bound_var = Vector3d::Zero(), known_var = Vector3d::Zero();
  for (const Run& run : runs) {
    if (!run.has_bound) continue;
    ++report.bound_runs;
    bound_var += run.bound.diagonal();
    known_var += run.bound_known.diagonal();
  }
  if (report.bound_runs > 0) {
    report.bound_sigma_rad = (bound_var / report.bound_runs).cwiseSqrt();
    report.bound_known_sigma_rad = (known_var / report.bound_runs).cwiseSqrt();
  }
  for (size_t k = 0; k < options.estimators.size(); ++k) {
    EstimatorStatistics st;
    st.kind = options.estimators[k];
    Vector3d sq = Vector3d::Zero();
    int faults = 0, faults_found = 0, nees_count = 0, nees_total_count = 0;
    int flagged = 0, declared_count = 0, flagged_count = 0, unflagged_count = 0;
    std::map<std::string, int> group_failed;
    for (const Run& run : runs) {
      const EstimateOfRun& e = run.estimates[k];
      if (!e.ok) {
        st.failures.push_back(e.error);
        continue;
      }
      ++st.solved;
      st.mean_error_rad += e.error_rad;
      sq += e.error_rad.cwiseAbs2();
      const Vector3d sigma_own = SigmaOf(e.P), sigma_total = SigmaOf(e.P_total);
      st.mean_sigma_rad += sigma_own;
      st.mean_sigma_total_rad += sigma_total;
      if (const double v = Nees(e.error_rad, e.P); std::isfinite(v)) {
        st.mean_nees += v;
        ++nees_count;
      }
      if (const double v = Nees(e.error_rad, e.P_total); std::isfinite(v)) {
        st.mean_nees_total += v;
        ++nees_total_count;
        if (e.checked) {
          (e.flagged ? st.mean_nees_flagged : st.mean_nees_unflagged) += v;
          ++(e.flagged ? flagged_count : unflagged_count);
        }
      }
      if (e.checked) {
        ++st.checked;
        flagged += e.flagged ? 1 : 0;
        for (const std::string& g : e.failed_groups) ++group_failed[g];
        if (const double v = Nees(e.declared_error_rad, e.P_declared); std::isfinite(v)) {
          st.mean_nees_declared += v;
          ++declared_count;
        }
      }
      for (int i = 0; i < 3; ++i) {
        st.inside_3sigma[i] += std::abs(e.error_rad[i]) <= 3.0 * sigma_own[i] ? 1.0 : 0.0;
        st.inside_3sigma_total[i] += std::abs(e.error_rad[i]) <= 3.0 * sigma_total[i] ? 1.0 : 0.0;
      }
      st.outliers_found += e.outliers;
      faults += run.faults;
      faults_found += e.faults_found;
    }
    if (st.solved > 0) {
      const double n = st.solved;
      st.mean_error_rad /= n;
      st.rms_error_rad = (sq / n).cwiseSqrt();
      st.mean_sigma_rad /= n;
      st.mean_sigma_total_rad /= n;
      st.inside_3sigma /= n;
      st.inside_3sigma_total /= n;
      st.outliers_found /= n;
      st.mean_nees = nees_count > 0 ? st.mean_nees / nees_count : std::nan("");
      st.mean_nees_total = nees_total_count > 0 ? st.mean_nees_total / nees_total_count : std::nan("");
      st.outliers_true_found = faults > 0 ? static_cast<double>(faults_found) / faults : 0.0;
      st.nees_band_lo = ChiSquareQuantile(3.0 * n, -1.959964) / n;
      st.nees_band_hi = ChiSquareQuantile(3.0 * n, 1.959964) / n;
      const auto mean = [](double sum, int count) { return count > 0 ? sum / count : std::nan(""); };
      st.mean_nees_declared = mean(st.mean_nees_declared, declared_count);
      st.mean_nees_flagged = mean(st.mean_nees_flagged, flagged_count);
      st.mean_nees_unflagged = mean(st.mean_nees_unflagged, unflagged_count);
      if (st.checked > 0) {
        st.flagged_fraction = static_cast<double>(flagged) / st.checked;
        for (const auto& [g, count] : group_failed)
          st.group_failed_fraction.emplace_back(g, static_cast<double>(count) / st.checked);
      }
      if (report.bound_runs > 0) st.rms_over_bound = st.rms_error_rad.cwiseQuotient(report.bound_sigma_rad);
    }
    report.estimators.push_back(std::move(st));
  }
  if (options.base.scenario == Scenario::kAdaptive) report.adaptive = Summarize(options, runs);
  report.elapsed_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

}  // namespace astrocal::sim
