// The two-distinct-axes condition (SPEC §6), kept up to date one increment at a time.
//
// Quantitative form: N_mf = Σ HₙᵀHₙ with Hₙ = A_imu,nᵀ − I (information about a left rotation error of
// C_vf_to_mf, MF), and the same built from the star increments in VF, N_vf = Σ (A_avu,nᵀ − I)ᵀ(A_avu,nᵀ − I);
// both have the same eigenvalues (A_imu = C A_avu Cᵀ), and their worst eigenvectors are the worst axis in MF
// and in VF, so neither needs β. The predicted σ comes from the weighted information in VF,
// N_w = Σ (A_avu,nᵀ − I)ᵀ W_n (A_avu,nᵀ − I) with W_n = (P_εavu,n + E_imu,n)⁻¹ (SPEC §7.1's Cov(f_n) seen in
// VF, taking E_imu, which is nearly isotropic, as it is): the σ a weighted estimator would reach (§7.4), per
// VF axis and, at a given β, per angle. Neighbouring increments share an epoch (§5.5); that is ignored here.
// Discrete form: increments with φ ≥ φ_min are grouped into bundles of VF axes (an increment joins the
// nearest bundle whose mean axis is within δ_min/2; axes as lines, e ≡ −e); the condition needs two bundles
// at least δ_min apart.
#pragma once

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "astrocal/core/increment.h"
#include "astrocal/core/status.h"

namespace astrocal {

struct ConditionOptions {
  double phi_min_rad = 0.5 * 3.14159265358979323846 / 180.0;     // smallest rotation that counts (0.5°)
  double delta_min_rad = 10.0 * 3.14159265358979323846 / 180.0;  // smallest angle between two axes (10°)
  // Full rank of N_mf: smallest eigenvalue at least this fraction of the largest. Two rotations about
  // axes δ_min = 10° apart give ≈ 0.0075; one axis plus Earth rotation gives ≈ 1e-4.
  double min_eigenvalue_ratio = 1e-3;
  Status Validate() const;
};

struct AxisBundle {
  Vector3d axis_vf = Vector3d::UnitZ();  // sign-aligned mean axis of the bundle, unit
  Vector3d axis_mf = Vector3d::UnitZ();
  int increments = 0;
  double total_angle_rad = 0.0;
  double largest_angle_rad = 0.0;
};

struct ConditionReport {
  bool holds = false;  // discrete_holds && rank_holds
  bool discrete_holds = false;
  bool rank_holds = false;
  int increments = 0;                                   // increments counted
  int significant_increments = 0;                       // with φ ≥ φ_min
  Matrix3d information_mf = Matrix3d::Zero();           // Σ HₙᵀHₙ (unweighted)
  Matrix3d information_weighted_vf = Matrix3d::Zero();  // N_w (rad⁻²), VF
  Vector3d eigenvalues = Vector3d::Zero();              // of information_mf, ascending
  double min_eigenvalue = 0.0;
  double min_eigenvalue_ratio = 0.0;  // the threshold it was judged by (ConditionOptions)
  Vector3d worst_axis_mf = Vector3d::UnitZ();
  Vector3d worst_axis_vf = Vector3d::UnitZ();
  Vector3d predicted_sigma_vf_rad = Vector3d::Constant(std::numeric_limits<double>::infinity());
  std::vector<AxisBundle> bundles;
  double largest_bundle_separation_rad = 0.0;
  std::string advice;  // in words: what is missing and what to do, or that the condition holds
};

class ConditionTracker {
 public:
  explicit ConditionTracker(const ConditionOptions& options = {}) : options_(options) {}
  void Add(const Increment& increment);  // O(bundles)
  ConditionReport Report() const;
  const ConditionOptions& options() const { return options_; }

 private:
  struct BundleSum {
    Vector3d sum_vf = Vector3d::Zero();  // Σ φ e (sign-aligned)
    Vector3d sum_mf = Vector3d::Zero();
    int increments = 0;
    double total_angle_rad = 0.0;
    double largest_angle_rad = 0.0;
  };
  ConditionOptions options_;
  int increments_ = 0;
  int significant_ = 0;
  Matrix3d info_mf_ = Matrix3d::Zero();
  Matrix3d info_vf_ = Matrix3d::Zero();
  Matrix3d info_weighted_vf_ = Matrix3d::Zero();
  std::vector<BundleSum> bundles_;
};

// Predicted σ of each angle of β (SPEC §6): the rotation error in VF has P = N_w⁻¹, in MF C P Cᵀ, and
// δβ = J(β)⁻¹θ_clb (§8), so P_β = J⁻¹ C N_w⁻¹ Cᵀ J⁻ᵀ at the given β (the current estimate). Infinite while
// the rank condition fails.
Vector3d PredictedBetaSigmaRad(const ConditionReport& report, const Vector3d& beta_rad);

// Angle between two axes taken as lines (e ≡ −e), in [0, π/2].
double AngleBetweenAxes(const Vector3d& a, const Vector3d& b);

}  // namespace astrocal
