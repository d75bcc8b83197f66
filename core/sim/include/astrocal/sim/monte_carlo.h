// Monte Carlo of seeded simulated sessions: every estimator on the same sessions, its error against the
// truth, its own and its total covariance (SPEC §13), NEES with the χ² band, 3σ coverage, and the ratio of
// its RMS error to the Cramér–Rao bound of each session (computed at the truth). Used by
// `astrocal montecarlo`, by docs/ACCURACY.md's script and, with a short scenario, by the tests.
#pragma once

#include <functional>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "astrocal/core/calibration.h"
#include "astrocal/sim/adaptive.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/station.h"

namespace astrocal::sim {

struct MonteCarloOptions {
  SimulationOptions base;  // run r uses seed base.seed + r
  int runs = 100;
  std::vector<EstimatorKind> estimators = {EstimatorKind::kPaper, EstimatorKind::kWeighted,
                                           EstimatorKind::kRobust, EstimatorKind::kBatch};
  CalibrationOptions calibration;  // everything but the estimator's kind
  // base.scenario = adaptive: the closed-loop station of adaptive.h with these options. With
  // target_from_scenario, each run's target is the σ_total that the default estimator gives on the same unit
  // (seed, β) with that schedule (issue 16's goal: the paper schedule's σ in a third of its time).
  AdaptiveOptions adaptive;
  std::optional<Scenario> target_from_scenario;
  // > 0: the runs are units of one IMU type calibrated in order, and run r's batch model check pools the gyro
  // groups of runs r − W … r − 1 (SPEC §15 "Units of one type"; the batch solved again with the pool).
  int imu_type_history = 0;
  int threads = 1;
  std::function<void(int finished)> progress;  // called after every run (from any worker thread)
};

struct EstimatorStatistics {
  EstimatorKind kind = EstimatorKind::kPaper;
  int solved = 0;
  std::vector<std::string> failures;  // one message per run that gave no β
  Vector3d mean_error_rad = Vector3d::Zero();
  Vector3d rms_error_rad = Vector3d::Zero();
  Vector3d mean_sigma_rad = Vector3d::Zero();        // of its own P_β
  Vector3d mean_sigma_total_rad = Vector3d::Zero();  // of P_β,total
  double mean_nees = 0.0;                            // with its own P_β
  double mean_nees_total = 0.0;                      // with P_β,total
  Vector3d inside_3sigma = Vector3d::Zero();  // fraction of runs with |error| ≤ 3σ (own P_β), per angle
  Vector3d inside_3sigma_total = Vector3d::Zero();  // the same with σ_total
  Vector3d rms_over_bound = Vector3d::Zero();       // RMS error / √(mean CRB variance), per angle
  double outliers_found = 0.0;                      // mean count of flagged increments per run
  double outliers_true_found = 0.0;                 // fraction of faulty epochs with a flagged increment
  double nees_band_lo = 0.0, nees_band_hi = 0.0;    // 95 % band of the mean NEES over `solved` runs
  // The model check of SPEC §15 (the batch): runs checked, the fraction flagged (not consistent), per group
  // the fraction that failed, the mean NEES with the header's model (before any widening), and the mean NEES
  // with P_β,total over the flagged and the other runs apart (NaN when there are none).
  int checked = 0;
  double flagged_fraction = 0.0;
  std::vector<std::pair<std::string, double>> group_failed_fraction;
  double mean_nees_declared = 0.0;
  double mean_nees_flagged = 0.0;
  double mean_nees_unflagged = 0.0;
  bool NeesTotalInsideBand() const {
    return mean_nees_total >= nees_band_lo && mean_nees_total <= nees_band_hi;
  }
};

// The adaptive runs' station time and whether their stored σ_total met their target.
struct AdaptiveStatistics {
  int runs = 0;  // that gave a session
  double median_minutes = 0.0, p90_minutes = 0.0, max_minutes = 0.0;
  double stopped_by_planner = 0.0;  // fraction of runs the stop rule ended (not max_minutes)
  double reached_target =
      0.0;  // fraction whose stored σ_total (default estimator) is ≤ target on every angle
  Vector3d mean_target_rad = Vector3d::Zero();
  std::vector<double> minutes;  // per run, in run order
};

struct MonteCarloReport {
  int runs = 0;
  std::optional<AdaptiveStatistics> adaptive;
  std::vector<EstimatorStatistics> estimators;
  Vector3d bound_sigma_rad = Vector3d::Zero();        // √(mean CRB variance), systematics unknown
  Vector3d bound_known_sigma_rad = Vector3d::Zero();  // the same with the systematics known
  int bound_runs = 0;
  double elapsed_s = 0.0;
};

MonteCarloReport RunMonteCarlo(const MonteCarloOptions& options, const SkyIndex& sky);

// One session of the station `o`, solved as the service solves it at its finish (the estimator of
// `calibration`, the unit's model check alone, not pooled with its IMU type's), or why it gave no β.
Result<Calibration> SimulateAndSolve(const SimulationOptions& o, const SkyIndex& sky,
                                     const CalibrationOptions& calibration);

}  // namespace astrocal::sim
