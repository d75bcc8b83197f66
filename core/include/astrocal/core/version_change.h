// Each calibration against the unit's last (SPEC §18 [beyond], issue 28): a new version of a serial compared
// with the version before it. A mount that slipped, or a star unit taken off and put back askew, moves β by
// more than the two calibrations' σ allow.
#pragma once

#include <string>

#include "astrocal/core/covariance.h"

namespace astrocal {

struct VersionChange {
  int from_version = 0;          // the version compared with
  std::string from_created_utc;  // when it was stored
  Vector3d delta_rad =
      Vector3d::Zero();  // this β − that β, as Euler angles ψ, ϑ, γ (EulerAngleDifferenceRad)
  Vector3d sigma_rad = Vector3d::Zero();  // per angle, √ of the diagonal of P_this + P_that (σ_β,total)
  double distance_sigma = 0.0;            // √(δᵀ (P_this + P_that)⁻¹ δ), the Mahalanobis distance
  double p_value = 1.0;  // P(χ²₃ ≥ distance²): how often two calibrations of one mount differ so
  bool shifted = false;  // p_value below the false-alarm level
  std::string advice;    // in words, for the line
};

// SPEC §18: the two calibrations are independent sessions of one mount, each β with its σ_β,total, so under
// "nothing moved" δ ~ N(0, P_this + P_that) and distance² ~ χ²₃; shifted when P(χ²₃ ≥ distance²) is below
// `false_alarm` (0.1 %: a distance above 4.03). An earlier version without a usable σ_total (not positive
// definite) is not judged (shifted false, distance NaN, the advice says so).
VersionChange CompareVersions(int from_version, const std::string& from_created_utc,
                              const Vector3d& from_beta_rad, const Matrix3d& from_P_total_rad2,
                              const Vector3d& beta_rad, const Matrix3d& P_total_rad2,
                              double false_alarm = 1e-3);

}  // namespace astrocal
