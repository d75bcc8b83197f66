// SPEC §17: the verdict of a session that has not ended with a calibration, in the order the rules are
// written there: the end it came to, the final solve, a silent station, a failure the data cannot undo, and
// otherwise in progress with what it waits for.
#include "session_verdict.h"

#include <fmt/format.h>

#include <cmath>

namespace astrocal::server {

namespace {

std::string Triple(const google::protobuf::RepeatedField<double>& v, const char* unit) {
  if (v.size() != 3) return "—";
  return fmt::format("ψ {:.2f}{u}, ϑ {:.2f}{u}, γ {:.2f}{u}", v[0], v[1], v[2], fmt::arg("u", unit));
}

void Set(v1::Progress* p, v1::Verdict::Value verdict, std::string reason) {
  p->set_verdict(verdict);
  p->set_verdict_reason(std::move(reason));
}

}  // namespace

std::string DurationText(double seconds) {
  const auto s = static_cast<int64_t>(std::llround(std::max(0.0, seconds)));
  if (s < 60) return fmt::format("{} s", s);
  if (s < 3600) return fmt::format("{} min {} s", s / 60, s % 60);
  return fmt::format("{} h {} min", s / 3600, (s % 3600) / 60);
}

void JudgeSession(double idle_s, const Limits& limits, v1::Progress* p) {
  switch (p->state()) {
    case v1::CALIBRATED:
      if (p->verdict() == v1::Verdict::VERDICT_UNSPECIFIED)
        Set(p, v1::Verdict::ACCEPTED,
            "calibrated before verdicts were kept (issue 25): whether its σ was widened is in its stored "
            "calibration's verdict (the unit's page, astrocal get " +
                p->serial() + ")");
      return;
    case v1::CANCELLED: {
      const std::string by =
          p->audit().has_cancelled_by() ? " by " + p->audit().cancelled_by().token() : std::string();
      return Set(p, v1::Verdict::CANCELLED,
                 fmt::format("cancelled{}: {}", by,
                             p->state_reason().empty() ? "no reason given" : p->state_reason()));
    }
    case v1::NEEDS_REPAIR:
      return Set(
          p, v1::Verdict::FAILING,
          "its stored packets cannot be replayed (" + p->state_reason() +
              "): the server tries again at every start, and the station's OpenSession opens it once it "
              "replays; an engineer repairs the stored data, or cancel it");
    case v1::ABANDONED:
      return Set(p, v1::Verdict::STALLED,
                 "abandoned: " + p->state_reason() +
                     "; the station opens it again with its key to go on, or cancel it");
    default:
      break;
  }
  if (p->solving())
    return Set(p, v1::Verdict::IN_PROGRESS, "the final solve is running (FinishSession): it ends with it");
  const v1::Condition& c = p->condition();
  // A failing session whose station is silent too says both: what cannot end well, and since when.
  const std::string silent = idle_s >= limits.stalled_after_s
                                 ? fmt::format("; no packet for {}", DurationText(idle_s))
                                 : std::string();
  if (!p->estimate_failure().empty())
    return Set(p, v1::Verdict::FAILING,
               fmt::format("the {} estimate of the {} increments so far failed ({}): check the header's σ's "
                           "and the stand's turns, or cancel the session",
                           p->estimate().estimator().empty() ? "live" : p->estimate().estimator(),
                           p->increments_used(), p->estimate_failure()) +
                   silent);
  if (!c.holds() && p->increments_used() >= limits.condition_due_increments)
    return Set(p, v1::Verdict::FAILING,
               fmt::format("{} increments and the two-distinct-axes condition still fails "
                           "(limits.condition_due_increments = {}): {}",
                           p->increments_used(), limits.condition_due_increments, c.advice()) +
                   silent);
  const v1::Plan& plan = p->plan();
  bool has_target = false;
  for (double t : plan.target_sigma_arcsec()) has_target = has_target || t > 0;
  if (p->has_plan() && plan.unavailable().empty() && has_target && !plan.target_reachable())
    return Set(p, v1::Verdict::FAILING,
               fmt::format("the target σ total ({}) cannot be reached on this stand (at best {}): finish to "
                           "store σ total {}, or open the session with a target it can reach",
                           Triple(plan.target_sigma_arcsec(), "″"), Triple(plan.floor_sigma_arcsec(), "″"),
                           Triple(plan.sigma_total_arcsec(), "″")) +
                   silent);
  if (idle_s >= limits.stalled_after_s)
    return Set(p, v1::Verdict::STALLED,
               fmt::format("no packet for {} (limits.stalled_after_s = {:g} s): is the station streaming? It "
                           "goes on with its key; after limits.abandon_after_s = {:g} s the session is "
                           "ABANDONED",
                           DurationText(idle_s), limits.stalled_after_s, limits.abandon_after_s));
  if (!c.holds())
    return Set(p, v1::Verdict::IN_PROGRESS,
               p->increments_used() == 0 ? "waiting for increments: " + c.advice()
                                         : "the condition does not hold yet: " + c.advice());
  std::string reason = "σ total now " + Triple(p->estimate().sigma_beta_total_arcsec(), "″");
  if (p->has_plan() && plan.unavailable().empty())
    reason += plan.enough() ? "; enough: finish the session"
                            : fmt::format("; next: azimuth {:.1f}°, tilt {:.1f}°, hold {} epochs",
                                          plan.next_azimuth_deg(), plan.next_tilt_deg(), plan.hold_epochs());
  Set(p, v1::Verdict::IN_PROGRESS, std::move(reason));
}

}  // namespace astrocal::server
