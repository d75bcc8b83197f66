// The verdict on a calibration (SPEC §17 [beyond], issue 25): one judgement, made where the calibration is
// made (IncrementalCalibration::Solve) against the acceptance limits of its options, and shown the same way
// by every output (solve --json, the stored document, the API, the console, the report). The verdicts of a
// session that has not ended (in progress, stalled, failing, cancelled) are the service's: they need its
// clock and its state, and it lays them over the calibration's when the session ends with one.
#pragma once

#include <string>
#include <string_view>

#include "astrocal/core/estimator.h"
#include "astrocal/core/status.h"

namespace astrocal {

// In the order of the proto's enum (Verdict.Value, 1 …): the names are a contract (JSON, text, CSS).
enum class Verdict {
  kInProgress = 1,
  kStalled = 2,
  kFailing = 3,
  kAccepted = 4,
  kAcceptedWidened = 5,
  kOutsideLimits = 6,
  kCancelled = 7,
};
// "IN_PROGRESS", "STALLED", "FAILING", "ACCEPTED", "ACCEPTED_WIDENED", "OUTSIDE_LIMITS", "CANCELLED".
std::string_view VerdictName(Verdict verdict);

// What a calibration must meet to be accepted (config `acceptance.*`; `astrocal solve --acceptance-…`).
struct AcceptanceLimits {
  // The largest σ_β,total (SPEC §13) of ψ, ϑ, γ; 0: no limit for that angle.
  Vector3d sigma_total_rad = Vector3d::Zero();
  // Whether a calibration whose σ_β the model check widened (SPEC §15) may be accepted (ACCEPTED_WIDENED);
  // false: it is OUTSIDE_LIMITS.
  bool allow_widened = true;
  bool any() const { return (sigma_total_rad.array() > 0).any() || !allow_widened; }
  Status Validate() const;
};

struct Judgement {
  Verdict verdict = Verdict::kInProgress;
  std::string reason;  // one line, for the operator: why, and what to do when it is not ACCEPTED
};

// SPEC §17: OUTSIDE_LIMITS when a σ_β,total is above its limit (each named, with its value), or when σ_β was
// widened and the limits do not allow it, or when the model check failed and σ_β was not widened (its σ
// cannot be trusted); else ACCEPTED_WIDENED when σ_β was widened (the check's advice), else ACCEPTED.
Judgement JudgeCalibration(const BetaEstimate& estimate, const AcceptanceLimits& limits);

// "ψ 3.1″, ϑ 2.9″, γ 4.0″" of three angles in radians, `digits` after the point.
std::string AnglesArcsecText(const Vector3d& angles_rad, int digits = 2);

}  // namespace astrocal
