// The closed-loop station of the simulator (issue 16, SPEC §16): it holds, asks the planner of core
// (planner.h) which turn and hold come next, turns, holds, and stops when the planner says `enough` or at
// max_minutes. Each step re-simulates the schedule so far with prefix-stable noise (station.h), so the
// planner sees exactly the data the final session holds.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "astrocal/core/calibration.h"
#include "astrocal/core/planner.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/station.h"

namespace astrocal::sim {

struct AdaptiveOptions {
  PlannerOptions planner;     // its target_sigma_rad is the session's target
  double max_minutes = 30.0;  // of station time; the planner is not asked beyond
  int first_hold_epochs = 2;
  StandSpec stand;  // described in the header (its mount is the station's, station.h)
};

struct AdaptiveStep {
  double t_s = 0.0;  // the last epoch the plan was made at
  HoldPlan plan;
};

struct AdaptiveSession {
  SimulatedSession session;
  std::vector<AdaptiveStep> steps;
  bool stopped_by_planner = false;  // false: max_minutes, or a plan could not be made
  std::string stop_reason;
  double duration_s = 0.0;  // of the schedule
};

// Where the plan comes from at each step: given the session so far (the simulated data, and the core's view
// of it with the station's current guess of C_VF^MF), the plan of the next hold. The default is the planner
// of core in process; `astrocal simulate --server` streams the new data to astrocal-server and follows the
// plan in its progress instead, as a station would.
using AdaptivePlanSource = std::function<Result<HoldPlan>(const SimulatedSession& so_far,
                                                          const SessionView& view, const Matrix3d& C_guess)>;

// options.scenario is ignored; options.stand, segments and prefix_stable_noise are set here.
Result<AdaptiveSession> SimulateAdaptive(const SimulationOptions& options, const AdaptiveOptions& adaptive,
                                         const SkyIndex& sky, const CalibrationOptions& calibration = {},
                                         const AdaptivePlanSource& plan_source = {});

// The segments of a planned hold from the stand's angles (azimuth, tilt): a single-axis turn by the
// planner's profile (StandTurnDuration), then the hold.
std::vector<StandSegment> PlannedSegments(const StandSpec& stand, double azimuth_rad, double tilt_rad,
                                          const HoldPlan& plan, double epoch_spacing_s);

}  // namespace astrocal::sim
