// SPEC §17: the verdict on a calibration against its acceptance limits, on estimates made by hand (σ from a
// diagonal P_β,total, so each angle's σ is known without the function's own arithmetic).
#include "astrocal/core/verdict.h"

#include <gtest/gtest.h>

#include <cmath>

#include "astrocal/core/so3.h"
#include "astrocal/core/version_change.h"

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

namespace astrocal {
namespace {

// SPEC §18 (issue 28): a version against the one before, against a direct computation: the Mahalanobis
// distance by Cramer's rule and χ²₃'s survival in closed form, erfc(√(x/2)) + √(2x/π) e^(−x/2).
TEST(VersionChange, TheDistanceAndItsProbabilityAreTheDirectComputations) {
  const double arcsec = so3::kArcsecToRad;
  const Vector3d before(0.3, -0.2, 0.5);
  Matrix3d P1, P2;
  P1 << 9, 2, 1, 2, 4, 0.5, 1, 0.5, 16;
  P2 << 4, -1, 0, -1, 9, 1, 0, 1, 4;
  P1 *= arcsec * arcsec;
  P2 *= arcsec * arcsec;
  // A move small in Euler angles: the difference is then the angles' difference to first order.
  const Vector3d moved = before + Vector3d(6, -4, 2) * arcsec;
  const VersionChange c = CompareVersions(2, "2026-12-20T10:00:00Z", before, P1, moved, P2);
  const Vector3d d = c.delta_rad;
  EXPECT_NEAR(d[0] / arcsec, 6.0, 0.01);
  EXPECT_NEAR(d[1] / arcsec, -4.0, 0.01);
  EXPECT_NEAR(d[2] / arcsec, 2.0, 0.01);
  const Matrix3d P = P1 + P2;
  const double det = P.determinant();
  Matrix3d adj;  // the adjugate, entry by entry
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) {
      const int r1 = (k + 1) % 3, r2 = (k + 2) % 3, c1 = (r + 1) % 3, c2 = (r + 2) % 3;
      adj(r, k) = P(r1, c1) * P(r2, c2) - P(r1, c2) * P(r2, c1);
    }
  const double d2 = d.dot((adj / det) * d);
  EXPECT_NEAR(c.distance_sigma, std::sqrt(d2), 1e-9 * std::sqrt(d2));
  const double survival = std::erfc(std::sqrt(d2 / 2)) + std::sqrt(2 * d2 / so3::kPi) * std::exp(-d2 / 2);
  EXPECT_NEAR(c.p_value, survival, 1e-9);
  EXPECT_NEAR(c.sigma_rad[0], std::sqrt(13.0) * arcsec, 1e-12 * arcsec);
  EXPECT_EQ(c.from_version, 2);
  EXPECT_FALSE(c.shifted);  // ≈ 1.5σ
  EXPECT_NE(c.advice.find("within the two calibrations' σ"), std::string::npos) << c.advice;
  EXPECT_NE(c.advice.find("since version 2 of 2026-12-20T10:00:00Z"), std::string::npos) << c.advice;
  // Across the 0.1 % level: χ²₃ = 16.27 is its quantile.
  const Matrix3d I = Matrix3d::Identity() * 0.5 * arcsec * arcsec;  // P1 + P2 = 1 arcsec² per angle
  const double at = std::sqrt(16.2662);
  EXPECT_FALSE(CompareVersions(1, "", before, I, before + Vector3d(at - 0.02, 0, 0) * arcsec, I).shifted);
  const VersionChange slipped =
      CompareVersions(1, "", before, I, before + Vector3d(0, 0, at + 0.02) * arcsec, I);
  EXPECT_TRUE(slipped.shifted);
  EXPECT_NE(slipped.advice.find("in γ"), std::string::npos) << slipped.advice;
  EXPECT_NE(slipped.advice.find("check the star unit's mounting"), std::string::npos) << slipped.advice;
  // An earlier version without σ_total is not judged.
  const VersionChange unjudged = CompareVersions(1, "", before, Matrix3d::Zero(), moved, Matrix3d::Zero());
  EXPECT_FALSE(unjudged.shifted);
  EXPECT_TRUE(std::isnan(unjudged.distance_sigma));
  EXPECT_NE(unjudged.advice.find("not judged"), std::string::npos) << unjudged.advice;
}

}  // namespace
}  // namespace astrocal
