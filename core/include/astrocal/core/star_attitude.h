// The star unit's attitude at one epoch (SPEC §5.1–§5.4): measured vectors to VF, refraction removed,
// Wahba's problem by SVD, and the covariance P_avu with the cameras' stage-one errors P_α.
#pragma once

#include <Eigen/Dense>
#include <span>
#include <vector>

#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"

namespace astrocal {

// Refractive index of the standard atmosphere (ISA troposphere, dry air, visible light) at height_m:
// n − 1 = 2.7784·10⁻⁴ · ρ(H)/ρ₀ with ρ/ρ₀ = (T/T₀)^4.25588, T = 288.15 K − 0.0065 K/m · H (SPEC §5.2).
double StandardAtmosphereRefractiveIndex(double height_m);

// SPEC §5.2: b_vac = n·b + (√(1 − n²(1 − (u·b)²)) − n·(u·b))·u, normalised; u the local up in the same frame.
// Directions below the horizon are returned unchanged (the camera cannot see them; the caller rejects them).
Vector3d RemoveRefraction(const Vector3d& b_apparent, const Vector3d& up, double refractive_index);

// Local vertical (up, ellipsoid normal) in GCRS at session time t_s, from ERFA (IAU 2006/2000A, UT1 = UTC,
// no polar motion): u_gcrs = C_itrs_to_gcrs · u_itrs (SPEC §5.2 [beyond]).
Vector3d UpInGcrs(const Site& site, const UtcInstant& t0_utc, double t_s);

// SPEC §5.3: the rotation C (VF → GCRS) minimising Σ w_j |r_j − C b_j|² by SVD of B = Σ w_j r_j b_jᵀ.
// Needs at least two non-parallel directions (InvalidArgument otherwise).
Result<Matrix3d> SolveWahba(std::span<const Vector3d> b_vf, std::span<const Vector3d> r_gcrs,
                            std::span<const double> weights);

enum class VerticalSource { kNone, kEnuAngles, kEarthOrientation };
const char* VerticalSourceName(VerticalSource source);

// Weights of Wahba's problem (§5.3). SPEC §5.3 uses w_j = σ_j⁻² (the best linear weighting). kEqual gives
// every star the same weight, as the independent implementation behind shared/golden does (its figures are
// reproduced to 1e-9 with it); P_avu is then the sandwich covariance of the equally weighted solution.
enum class StarWeighting { kInverseVariance, kEqual };
const char* StarWeightingName(StarWeighting w);

struct StarUnitOptions {
  bool correct_refraction = true;  // §5.2; off only for vacuum simulations and tests
  StarWeighting weighting = StarWeighting::kInverseVariance;
};

// Attitude of VF at one epoch and its covariance (SPEC §5.3, §5.4).
struct EpochAttitude {
  int64_t n = 0;
  double t_s = 0.0;
  std::optional<Eigen::Vector2d> stand_rad;  // the stand's [azimuth, tilt], when the station sent them
  Matrix3d C_vf_to_gcrs = Matrix3d::Identity();
  Matrix3d P_avu_rad2 = Matrix3d::Zero();  // covariance of θ_avu (right error, VF)
  // The fluctuation part of P_avu alone (star noise, independent from epoch to epoch); P_avu minus it is
  // the cameras' stage-one term, which is the same error at every epoch (SPEC §13).
  Matrix3d P_avu_white_rad2 = Matrix3d::Zero();
  // ∂θ_avu/∂δα_i per camera (SPEC §5.4): −K Wᵢ C_CFᵢ^VF, δα_i the camera's misalignment in CF_i.
  std::vector<Matrix3d> D_camera;
  // What each camera's own stars say (the linearised per-star model at C_vf_to_gcrs, σ⁻² weights): with
  // Ĉ = C_true·Exp([φ×]) and δθ_i = C_CFᵢ^VF δα_i, g_i = Σ_(j∈i) σ_j⁻² (Ĉᵀ r_j) × b_j ≈ W_i (φ + δθ_i),
  // W_i = Σ_(j∈i) σ_j⁻² (I − b_j b_jᵀ). The combined attitude keeps only Σ W_i; the batch estimator uses
  // these per camera, so that the cameras' relative misalignments are seen in the stars themselves.
  std::vector<Matrix3d> W_camera;
  std::vector<Vector3d> g_camera;
  int star_count = 0;
  VerticalSource vertical = VerticalSource::kNone;
  double max_refraction_rad = 0.0;  // largest correction applied to one star
};

// The star unit of one device: its cameras' frames, refraction settings; solves epochs.
class StarUnit {
 public:
  StarUnit(const DeviceDescription& device, const StarUnitOptions& options);

  // InvalidArgument when the epoch cannot give an attitude (fewer than 2 usable, non-parallel stars);
  // the message names the epoch.
  Result<EpochAttitude> Solve(const EpochMeasurement& epoch) const;

  // SPEC §5.4 for vectors already in VF and the weights w_j the attitude was solved with:
  // P_avu = K (Σ_j w_j² σ_j² (I − b_j b_jᵀ)) K + K (Σᵢ Wᵢ C_iPαᵢC_iᵀ Wᵢ) K, K = (Σ_j w_j (I − b_j b_jᵀ))⁻¹,
  // Wᵢ = Σ_(j ∈ camera i) w_j (I − b_j b_jᵀ). With w_j = σ_j⁻² this is SPEC's K + K(ΣWᵢC_iPαᵢC_iᵀWᵢ)K.
  Matrix3d AttitudeCovariance(std::span<const Vector3d> b_vf, std::span<const int> camera_index,
                              std::span<const double> sigma_rad, std::span<const double> weights) const;
  // The same pieces apart: the fluctuation covariance and the per-camera sensitivities D_i = −K Wᵢ C_i,
  // so that P_avu = P_white + Σᵢ D_i P_αᵢ D_iᵀ.
  struct CovarianceParts {
    Matrix3d P_white = Matrix3d::Zero();
    std::vector<Matrix3d> D_camera;
  };
  CovarianceParts AttitudeCovarianceParts(std::span<const Vector3d> b_vf, std::span<const int> camera_index,
                                          std::span<const double> sigma_rad,
                                          std::span<const double> weights) const;
  // P_white + Σᵢ D_i P_αᵢ D_iᵀ with this device's P_α.
  Matrix3d CombinedCovariance(const CovarianceParts& parts) const;

  const Matrix3d& C_cf_to_vf(int camera_index) const { return C_cf_to_vf_[camera_index]; }
  double refractive_index() const { return refractive_index_; }

 private:
  DeviceDescription device_;  // a copy: a StarUnit may outlive or move with its owner
  StarUnitOptions options_;
  std::vector<Matrix3d> C_cf_to_vf_;
  double refractive_index_ = 1.0;
};

}  // namespace astrocal
