// SPEC §17: the verdict on a calibration against its acceptance limits, on estimates made by hand (σ from a
// diagonal P_β,total, so each angle's σ is known without the function's own arithmetic).
#include "astrocal/core/verdict.h"

#include <gtest/gtest.h>

#include "astrocal/core/so3.h"

namespace astrocal {
namespace {

constexpr double kArcsec = so3::kArcsecToRad;

// σ total of (3, 2, 1)″ exactly.
BetaEstimate Estimate() {
  BetaEstimate e;
  e.P_beta_total_rad2 = Vector3d(9.0, 4.0, 1.0).asDiagonal();
  e.P_beta_total_rad2 *= kArcsec * kArcsec;
  return e;
}

ModelCheck Check(bool consistent, bool widened) {
  ModelCheck m;
  m.consistent = consistent;
  m.widened = widened;
  m.advice = consistent ? "the header's error model agrees with the data"
                        : "camera 2's stage-one errors look 22× larger than the header's σ_α";
  return m;
}

TEST(Verdict, NamesAreTheContract) {
  EXPECT_EQ(VerdictName(Verdict::kInProgress), "IN_PROGRESS");
  EXPECT_EQ(VerdictName(Verdict::kStalled), "STALLED");
  EXPECT_EQ(VerdictName(Verdict::kFailing), "FAILING");
  EXPECT_EQ(VerdictName(Verdict::kAccepted), "ACCEPTED");
  EXPECT_EQ(VerdictName(Verdict::kAcceptedWidened), "ACCEPTED_WIDENED");
  EXPECT_EQ(VerdictName(Verdict::kOutsideLimits), "OUTSIDE_LIMITS");
  EXPECT_EQ(VerdictName(Verdict::kCancelled), "CANCELLED");
}

TEST(Verdict, WithoutLimitsAConsistentCalibrationIsAcceptedWithItsSigma) {
  BetaEstimate e = Estimate();
  e.model_check = Check(true, false);
  const Judgement j = JudgeCalibration(e, {});
  EXPECT_EQ(j.verdict, Verdict::kAccepted);
  EXPECT_EQ(j.reason, "σ total ψ 3.00″, ϑ 2.00″, γ 1.00″; the model check passes");
  e.model_check.reset();  // an estimator without a model check
  EXPECT_EQ(JudgeCalibration(e, {}).reason, "σ total ψ 3.00″, ϑ 2.00″, γ 1.00″");
}

TEST(Verdict, EachSigmaAboveItsLimitIsNamedWithItsValue) {
  AcceptanceLimits limits;
  limits.sigma_total_rad = Vector3d(2.5, 2.5, 0.0) * kArcsec;  // no limit on γ
  const Judgement j = JudgeCalibration(Estimate(), limits);
  EXPECT_EQ(j.verdict, Verdict::kOutsideLimits);
  EXPECT_NE(j.reason.find("σ total ψ 3.00″ is above the limit 2.50″"), std::string::npos) << j.reason;
  EXPECT_EQ(j.reason.find("ϑ 2.00″ is above"), std::string::npos) << j.reason;
  EXPECT_EQ(j.reason.find("γ"), std::string::npos) << j.reason;
  // At the limit is within it.
  limits.sigma_total_rad = Vector3d(3.0, 2.0, 1.0) * kArcsec * (1 + 1e-12);
  const Judgement at = JudgeCalibration(Estimate(), limits);
  EXPECT_EQ(at.verdict, Verdict::kAccepted) << at.reason;
  EXPECT_NE(at.reason.find("within the acceptance limits"), std::string::npos) << at.reason;
  // A σ that is not a number is never within a limit.
  BetaEstimate nan = Estimate();
  nan.P_beta_total_rad2(1, 1) = std::nan("");
  EXPECT_EQ(JudgeCalibration(nan, limits).verdict, Verdict::kOutsideLimits);
}

TEST(Verdict, AWidenedSigmaPassesOnlyWhereTheLimitsAllowIt) {
  BetaEstimate e = Estimate();
  e.model_check = Check(false, true);
  Judgement j = JudgeCalibration(e, {});
  EXPECT_EQ(j.verdict, Verdict::kAcceptedWidened);
  EXPECT_NE(j.reason.find("widened by the model check: camera 2's"), std::string::npos) << j.reason;
  AcceptanceLimits strict;
  strict.allow_widened = false;
  j = JudgeCalibration(e, strict);
  EXPECT_EQ(j.verdict, Verdict::kOutsideLimits);
  EXPECT_NE(j.reason.find("acceptance.allow_widened is false"), std::string::npos) << j.reason;
  // A failed check that did not widen σ_β leaves a σ nobody can trust.
  e.model_check = Check(false, false);
  j = JudgeCalibration(e, {});
  EXPECT_EQ(j.verdict, Verdict::kOutsideLimits);
  EXPECT_NE(j.reason.find("was not widened"), std::string::npos) << j.reason;
}

TEST(Verdict, LimitsAreCheckedWhenSet) {
  AcceptanceLimits limits;
  EXPECT_TRUE(limits.Validate().ok());
  EXPECT_FALSE(limits.any());
  limits.sigma_total_rad.x() = -1;
  EXPECT_FALSE(limits.Validate().ok());
  limits.sigma_total_rad.x() = std::nan("");
  EXPECT_FALSE(limits.Validate().ok());
  limits = {};
  limits.allow_widened = false;
  EXPECT_TRUE(limits.any());
}

}  // namespace
}  // namespace astrocal
