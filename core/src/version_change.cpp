#include "astrocal/core/version_change.h"

#include <cmath>
#include <limits>

#include "astrocal/core/estimator.h"
#include "astrocal/core/model_check.h"
#include "words.h"

namespace astrocal {

using words::kAngleNames;
using words::Printf;

VersionChange CompareVersions(int from_version, const std::string& from_created_utc,
                              const Vector3d& from_beta_rad, const Matrix3d& from_P_total_rad2,
                              const Vector3d& beta_rad, const Matrix3d& P_total_rad2, double false_alarm) {
  VersionChange c;
  c.from_version = from_version;
  c.from_created_utc = from_created_utc;
  c.delta_rad = EulerAngleDifferenceRad(beta_rad, from_beta_rad);
  const Matrix3d P = from_P_total_rad2 + P_total_rad2;
  c.sigma_rad = P.diagonal().cwiseMax(0.0).cwiseSqrt();
  const Vector3d delta_arcsec = c.delta_rad * so3::kRadToArcsec;
  const std::string since =
      "version " + std::to_string(from_version) + (from_created_utc.empty() ? "" : " of " + from_created_utc);
  const Eigen::LLT<Matrix3d> llt(0.5 * (P + P.transpose()));
  if (llt.info() != Eigen::Success || !P.allFinite() || !c.delta_rad.allFinite()) {
    c.distance_sigma = std::numeric_limits<double>::quiet_NaN();
    c.p_value = std::numeric_limits<double>::quiet_NaN();
    c.advice = "β differs from " + since + " by " +
               Printf("%+.1f″, %+.1f″, %+.1f″", delta_arcsec[0], delta_arcsec[1], delta_arcsec[2]) +
               " (ψ, ϑ, γ); not judged: the two have no σ_total to compare it with";
    return c;
  }
  const double d2 = c.delta_rad.dot(llt.solve(c.delta_rad));
  c.distance_sigma = std::sqrt(std::max(d2, 0.0));
  c.p_value = ChiSquareSurvival(3.0, std::max(d2, 0.0));
  c.shifted = c.p_value < false_alarm;
  // The angle that moved most against its own σ names the move.
  int worst = 0;
  for (int i = 1; i < 3; ++i)
    if (std::abs(c.delta_rad[i]) / c.sigma_rad[i] > std::abs(c.delta_rad[worst]) / c.sigma_rad[worst])
      worst = i;
  const std::string move = Printf("moved by %+.1f″ in ", delta_arcsec[worst]) + kAngleNames[worst] +
                           Printf(" (%.1fσ of that angle; %.1fσ in all)",
                                  std::abs(c.delta_rad[worst]) / c.sigma_rad[worst], c.distance_sigma);
  c.advice = c.shifted ? "β " + move + " since " + since +
                             ": more than the two calibrations' σ allow (p = " + Printf("%.2g", c.p_value) +
                             "); the mount may have slipped or the star unit been refitted: check the star "
                             "unit's mounting before this calibration is used"
                       : "β " + move + " since " + since + ": within the two calibrations' σ";
  return c;
}

}  // namespace astrocal
