// The closed-loop station (issue 16); see adaptive.h.
#include "astrocal/sim/adaptive.h"

#include <cmath>

#include "astrocal/core/estimators.h"

namespace astrocal::sim {

std::vector<StandSegment> PlannedSegments(const StandSpec& stand, double azimuth_rad, double tilt_rad,
                                          const HoldPlan& plan, double epoch_spacing_s) {
  StandSegment turn;
  const double d_az = plan.next_azimuth_rad - azimuth_rad, d_tilt = plan.next_tilt_rad - tilt_rad;
  turn.kind = std::abs(d_tilt) > 1e-12 ? StandSegment::Kind::kTiltTurn : StandSegment::Kind::kAzimuthTurn;
  turn.amplitude_rad = std::abs(d_tilt) > 1e-12 ? d_tilt : d_az;
  turn.duration_s = StandTurnDuration(stand, turn.amplitude_rad);
  return {turn, HoldSegment(plan.hold_epochs, stand.settle_s, epoch_spacing_s)};
}

Result<AdaptiveSession> SimulateAdaptive(const SimulationOptions& base, const AdaptiveOptions& adaptive,
                                         const SkyIndex& sky, const CalibrationOptions& calibration,
                                         const AdaptivePlanSource& plan_source) {
  if (!(adaptive.max_minutes > 0.0 && adaptive.max_minutes <= 600.0))
    return InvalidArgument("--max-minutes must be in (0, 600]");
  if (adaptive.first_hold_epochs < 2) return InvalidArgument("the first hold needs at least 2 epochs");
  SimulationOptions o = base;
  o.scenario = Scenario::kAdaptive;
  o.stand = adaptive.stand;
  o.prefix_stable_noise = true;
  o.segments = {HoldSegment(adaptive.first_hold_epochs, adaptive.stand.settle_s, o.epoch_spacing_s)};
  PlannerOptions planner = adaptive.planner;
  planner.epoch_spacing_s = o.epoch_spacing_s;

  AdaptiveSession out;
  double azimuth = 0.0, tilt = 0.0;         // the stand's angles now (the schedule starts at 0, 0)
  Matrix3d C_guess = Matrix3d::Identity();  // until the hand-eye solution exists (SPEC §16)
  for (;;) {
    Result<Station> station = Station::Create(o);
    if (!station.ok()) return station.status();
    Result<SimulatedSession> s = station->Simulate(sky);
    if (!s.ok()) return s.status();
    out.duration_s = station->schedule().duration_s();
    Result<IncrementalCalibration> cal = IncrementalCalibration::Create(s->device, calibration);
    if (!cal.ok()) return cal.status();
    if (Status st = ReplaySession(s->epochs, s->imu, *cal); !st.ok()) return st;
    const SessionView view{&cal->device(), cal->epochs(), cal->increments()};
    if (view.increments.size() >= 2)
      if (Result<Matrix3d> he = HandEyeRotation(view.increments); he.ok()) C_guess = *he;
    Result<HoldPlan> plan =
        plan_source ? plan_source(*s, view, C_guess) : PlanNextHold(view, C_guess, planner);
    out.session = std::move(*s);
    if (!plan.ok()) {
      out.stop_reason = plan.status().message();
      return out;
    }
    out.steps.push_back({view.epochs.empty() ? 0.0 : view.epochs.back().t_s, *plan});
    if (plan->enough) {
      out.stopped_by_planner = true;
      out.stop_reason = plan->reason;
      return out;
    }
    const std::vector<StandSegment> next =
        PlannedSegments(adaptive.stand, azimuth, tilt, *plan, o.epoch_spacing_s);
    double next_s = 0.0;
    for (const StandSegment& seg : next) next_s += seg.duration_s;
    if ((out.duration_s + next_s) / 60.0 > adaptive.max_minutes) {
      out.stop_reason = "the next hold would end after " + std::to_string(adaptive.max_minutes) +
                        " min of station time (--max-minutes)";
      return out;
    }
    o.segments.insert(o.segments.end(), next.begin(), next.end());
    azimuth = plan->next_azimuth_rad;
    tilt = plan->next_tilt_rad;
  }
}

}  // namespace astrocal::sim
