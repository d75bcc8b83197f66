// SPEC §17 [beyond]: the verdict on a calibration against its acceptance limits.
#include "astrocal/core/verdict.h"

#include <cmath>

#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"
#include "words.h"

namespace astrocal {

namespace {

using words::kAngleNames;

std::string Arcsec(double rad, int digits) {
  return words::Printf("%.*f″", digits, rad * so3::kRadToArcsec);
}

}  // namespace

std::string_view VerdictName(Verdict verdict) {
  switch (verdict) {
    case Verdict::kInProgress:
      return "IN_PROGRESS";
    case Verdict::kStalled:
      return "STALLED";
    case Verdict::kFailing:
      return "FAILING";
    case Verdict::kAccepted:
      return "ACCEPTED";
    case Verdict::kAcceptedWidened:
      return "ACCEPTED_WIDENED";
    case Verdict::kOutsideLimits:
      return "OUTSIDE_LIMITS";
    case Verdict::kCancelled:
      return "CANCELLED";
  }
  return "IN_PROGRESS";
}

Status AcceptanceLimits::Validate() const {
  if (!(sigma_total_rad.allFinite() && (sigma_total_rad.array() >= 0).all()))
    return InvalidArgument("acceptance.sigma_total_arcsec must be finite and not negative (0: no limit)");
  return Status::Ok();
}

std::string AnglesArcsecText(const Vector3d& angles_rad, int digits) {
  std::string out;
  for (int i = 0; i < 3; ++i)
    out += std::string(i ? ", " : "") + kAngleNames[i] + " " + Arcsec(angles_rad[i], digits);
  return out;
}

Judgement JudgeCalibration(const BetaEstimate& estimate, const AcceptanceLimits& limits) {
  const Vector3d sigma_rad = SigmaOf(estimate.P_beta_total_rad2);
  std::string over;
  for (int i = 0; i < 3; ++i) {
    const double limit = limits.sigma_total_rad[i];
    if (limit > 0 && !(sigma_rad[i] <= limit))  // a NaN σ is outside too
      over += std::string(over.empty() ? "" : "; ") + "σ total " + kAngleNames[i] + " " +
              Arcsec(sigma_rad[i], 2) + " is above the limit " + Arcsec(limit, 2);
  }
  const ModelCheck* check = estimate.model_check ? &*estimate.model_check : nullptr;
  const bool widened = check && check->widened;
  const bool untrusted = check && !check->consistent && !check->widened;
  Judgement j;
  if (!over.empty() || (widened && !limits.allow_widened) || untrusted) {
    j.verdict = Verdict::kOutsideLimits;
    j.reason = over;
    if (widened && !limits.allow_widened)
      j.reason += std::string(j.reason.empty() ? "" : "; ") +
                  "the model check widened σ_β and acceptance.allow_widened is false: " + check->advice;
    if (untrusted)
      j.reason += std::string(j.reason.empty() ? "" : "; ") +
                  "the model check failed and σ_β was not widened, so it cannot be trusted: " + check->advice;
    j.reason += ": look into the unit and its session before it is used, then calibrate it again";
    return j;
  }
  const std::string sigma = "σ total " + AnglesArcsecText(sigma_rad);
  const std::string within = limits.any() ? " within the acceptance limits" : "";
  if (widened) {
    j.verdict = Verdict::kAcceptedWidened;
    j.reason = sigma + within + ", widened by the model check: " + check->advice;
    return j;
  }
  j.verdict = Verdict::kAccepted;
  j.reason = sigma + within + (check ? "; the model check passes" : "");
  return j;
}

}  // namespace astrocal
