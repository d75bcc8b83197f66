// SPEC §6.
#include "astrocal/core/condition.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <cmath>
#include <iomanip>
#include <limits>
#include <sstream>

#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"

namespace astrocal {

namespace {
// Added to the diagonal of P_εavu + E_imu before the LDLT of the weighted information, so that a session
// without noise (a covariance of exactly 0) still gives one. (1e-15 rad)² is below the round-off of any real
// covariance, so it changes nothing else; unlike the estimators' kGyroWhiteFloorRad2 (1e-20 rad²,
// estimators_internal.h), a noise floor that is part of their weights.
constexpr double kZeroCovarianceGuardRad2 = 1e-30;
}  // namespace

Status ConditionOptions::Validate() const {
  if (!(phi_min_rad > 0.0 && phi_min_rad < so3::kPi)) return InvalidArgument("phi_min must be in (0, 180)°");
  if (!(delta_min_rad > 0.0 && delta_min_rad <= 0.5 * so3::kPi))
    return InvalidArgument("delta_min must be in (0, 90]°");
  if (!(min_eigenvalue_ratio > 0.0 && min_eigenvalue_ratio < 1.0))
    return InvalidArgument("min_eigenvalue_ratio must be in (0, 1)");
  return Status::Ok();
}

double AngleBetweenAxes(const Vector3d& a, const Vector3d& b) {
  return std::atan2(a.cross(b).norm(), std::abs(a.dot(b)));
}

Vector3d PredictedBetaSigmaRad(const ConditionReport& r, const Vector3d& beta_rad) {
  if (!r.rank_holds) return Vector3d::Constant(std::numeric_limits<double>::infinity());
  const Matrix3d C = so3::EulerToMatrix(beta_rad);
  return SigmaOf(ThetaToBetaCovariance(beta_rad, C * r.information_weighted_vf.inverse() * C.transpose()));
}

void ConditionTracker::Add(const Increment& inc) {
  ++increments_;
  const Matrix3d H_mf = inc.A_imu.transpose() - Matrix3d::Identity();
  const Matrix3d H_vf = inc.A_avu.transpose() - Matrix3d::Identity();
  info_mf_ += H_mf.transpose() * H_mf;
  info_vf_ += H_vf.transpose() * H_vf;
  Matrix3d cov = inc.P_eps_avu_rad2 + inc.E_imu_rad2;
  cov.diagonal().array() += kZeroCovarianceGuardRad2;
  info_weighted_vf_ += H_vf.transpose() * cov.ldlt().solve(H_vf);

  if (inc.phi_avu_rad < options_.phi_min_rad) return;
  ++significant_;
  // An increment joins the nearest bundle whose mean axis is within δ_min/2, so that two bundles δ_min apart
  // (the paper's azimuth turns at tilts 0° and 10°) stay apart whatever the order of the turns.
  BundleSum* best = nullptr;
  double best_angle = 0.5 * options_.delta_min_rad;
  for (BundleSum& b : bundles_) {
    const double angle = AngleBetweenAxes(b.sum_vf.normalized(), inc.axis_vf);
    if (angle < best_angle) {
      best_angle = angle;
      best = &b;
    }
  }
  if (best == nullptr) {
    bundles_.emplace_back();
    best = &bundles_.back();
  }
  const double sign = (best->increments == 0 || best->sum_vf.dot(inc.axis_vf) >= 0.0) ? 1.0 : -1.0;
  best->sum_vf += sign * inc.phi_avu_rad * inc.axis_vf;
  best->sum_mf += sign * inc.phi_avu_rad * inc.axis_mf;
  best->increments += 1;
  best->total_angle_rad += inc.phi_avu_rad;
  best->largest_angle_rad = std::max(best->largest_angle_rad, inc.phi_avu_rad);
}

namespace {
std::string FormatAxis(const Vector3d& v) {
  std::ostringstream os;
  os << std::fixed << std::setprecision(3) << "[" << v.x() << ", " << v.y() << ", " << v.z() << "]";
  return os.str();
}
}  // namespace

ConditionReport ConditionTracker::Report() const {
  ConditionReport r;
  r.increments = increments_;
  r.significant_increments = significant_;
  r.information_mf = info_mf_;
  r.information_weighted_vf = info_weighted_vf_;
  Eigen::SelfAdjointEigenSolver<Matrix3d> eig_mf(info_mf_);
  Eigen::SelfAdjointEigenSolver<Matrix3d> eig_vf(info_vf_);
  r.eigenvalues = eig_mf.eigenvalues();
  r.min_eigenvalue = r.eigenvalues[0];
  r.worst_axis_mf = eig_mf.eigenvectors().col(0);
  r.worst_axis_vf = eig_vf.eigenvectors().col(0);
  // A sign for readability: largest component positive.
  for (Vector3d* axis : {&r.worst_axis_mf, &r.worst_axis_vf}) {
    Eigen::Index i = 0;
    axis->cwiseAbs().maxCoeff(&i);
    if ((*axis)[i] < 0) *axis = -*axis;
  }
  for (const BundleSum& b : bundles_) {
    AxisBundle out;
    out.axis_vf = b.sum_vf.normalized();
    out.axis_mf = b.sum_mf.normalized();
    out.increments = b.increments;
    out.total_angle_rad = b.total_angle_rad;
    out.largest_angle_rad = b.largest_angle_rad;
    Eigen::Index i = 0;
    out.axis_vf.cwiseAbs().maxCoeff(&i);
    if (out.axis_vf[i] < 0) {  // axes are lines: show the sign with the largest component positive
      out.axis_vf = -out.axis_vf;
      out.axis_mf = -out.axis_mf;
    }
    r.bundles.push_back(out);
  }
  for (size_t i = 0; i < r.bundles.size(); ++i)
    for (size_t j = i + 1; j < r.bundles.size(); ++j)
      r.largest_bundle_separation_rad = std::max(
          r.largest_bundle_separation_rad, AngleBetweenAxes(r.bundles[i].axis_vf, r.bundles[j].axis_vf));
  r.discrete_holds = r.bundles.size() >= 2 && r.largest_bundle_separation_rad >= options_.delta_min_rad;
  r.min_eigenvalue_ratio = options_.min_eigenvalue_ratio;
  r.rank_holds =
      r.eigenvalues[2] > 0.0 && r.eigenvalues[0] >= options_.min_eigenvalue_ratio * r.eigenvalues[2];
  r.holds = r.discrete_holds && r.rank_holds;
  if (r.rank_holds) {
    r.predicted_sigma_vf_rad = SigmaOf(info_weighted_vf_.inverse());
  }

  const double phi_min_deg = options_.phi_min_rad * so3::kRadToDeg;
  const double delta_min_deg = options_.delta_min_rad * so3::kRadToDeg;
  std::ostringstream os;
  os << std::setprecision(3);
  if (r.holds) {
    os << "the two-distinct-axes condition holds: " << r.bundles.size() << " axis bundles, widest "
       << r.largest_bundle_separation_rad * so3::kRadToDeg << "° apart; the worst-determined axis is MF "
       << FormatAxis(r.worst_axis_mf) << " (VF " << FormatAxis(r.worst_axis_vf) << ")";
  } else if (r.bundles.empty()) {
    os << "no rotation of at least " << phi_min_deg << "° yet: turn the unit about two axes at least "
       << delta_min_deg << "° apart (for example in azimuth, then in tilt)";
  } else if (!r.discrete_holds) {
    os << "missing axis: every rotation so far is about one axis, VF " << FormatAxis(r.bundles[0].axis_vf)
       << " (MF " << FormatAxis(r.bundles[0].axis_mf) << "), so the rotation about it is not determined; "
       << "turn the unit about an axis at least " << delta_min_deg
       << "° away from it, best perpendicular to it";
  } else {
    os << "missing axis: the rotations are about distinct axes but the information about MF "
       << FormatAxis(r.worst_axis_mf) << " (VF " << FormatAxis(r.worst_axis_vf)
       << ") is still weak (smallest/largest eigenvalue "
       << r.eigenvalues[0] / std::max(r.eigenvalues[2], 1e-300)
       << "); turn the unit about an axis perpendicular to it";
  }
  r.advice = os.str();
  return r;
}

}  // namespace astrocal
