// Gyro error model (SPEC §3) and the IMU attitude increment between asynchronous epochs (SPEC §4).
//
// GyroIntegrator is a streaming integrator: it keeps O(1) state (the running quaternion since the last
// epoch, its covariance E, the previous sample) and never the raw stream, so a session's memory does not
// grow with the samples already integrated. Epoch times are announced before the samples that close their
// interval (SPEC §12: a live stream sends an epoch before the IMU samples that close it).
#pragma once

#include <Eigen/Dense>
#include <array>
#include <cstdint>
#include <deque>
#include <string>
#include <vector>

#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"

namespace astrocal {

using Eigen::Vector4d;

// The constants of Q_k (SPEC §3): Q_k = diag(σ_kG² ρ_i² + σ_φG²(|ρ|² − ρ_i²)) + white·I, white = (σ_bG T)² +
// σ_wG² T. The one place they are derived; GyroSampleVarianceDiagonal and the integrator's hot loop both use
// it.
struct GyroVarianceTerms {
  double sigma_phi2 = 0.0;  // σ_φG²
  double sigma_k2 = 0.0;    // σ_kG²
  double white = 0.0;       // (σ_bG T)² + σ_wG² T
  static GyroVarianceTerms From(const ImuSpec& imu);
};

// The 12 constant gyro errors of SPEC §3 (1) and §13, in the order of the sensitivity columns:
// m = [φ_xy, φ_xz, φ_yx, φ_yz, φ_zx, φ_zy, k_x, k_y, k_z, b_x, b_y, b_z], where M_G = [[k_x, φ_xy, φ_xz],
// [φ_yx, k_y, φ_yz], [φ_zx, φ_zy, k_z]] and δb_G = b·T_IMU (b in rad/s, so δρ_k = M_G ρ̄_k + b·T + w_k).
inline constexpr int kGyroConstants = 12;
using GyroSensitivity = Eigen::Matrix<double, 3, kGyroConstants>;
using GyroConstants = Eigen::Matrix<double, kGyroConstants, 1>;
// Index in m of the element (row, col) of M_G.
int GyroMatrixIndex(int row, int col);
// M_G and b (rad/s) from m, and back.
Matrix3d GyroMatrixFromConstants(const GyroConstants& m);
Vector3d GyroBiasFromConstants(const GyroConstants& m);
GyroConstants GyroConstantsFrom(const Matrix3d& M_G, const Vector3d& bias_rad_per_s);
// The prior of m from the specification: diag(σ_φG² ×6, σ_kG² ×3, σ_bG² ×3).
GyroConstants GyroConstantsVariance(const ImuSpec& imu);

// Diagonal of Q_k, SPEC §3: σ_kG² ρ_x² + σ_φG²(ρ_y² + ρ_z²), … + (σ_bG T)² + σ_wG² T on each axis.
Vector3d GyroSampleVarianceDiagonal(const ImuSpec& imu, const Vector3d& rho_rad);

// φ_k(τ) of SPEC §4.1 for the fraction s = τ/T ∈ [0, 1]:
// s·(ρ_k + ρ_(k−1))/2 + s²·Δρ_k/2 + s³·(ρ_(k−1) × ρ_k)/12.
Vector3d RateModelRotationVector(const Vector3d& rho_prev_rad, const Vector3d& rho_rad, double fraction);

// One interval between two consecutive announced epochs, as the integrator closes it.
struct ImuInterval {
  int from_epoch = 0;  // ordinals of the announced epochs (0, 1, 2, … in announcement order)
  int to_epoch = 0;
  Vector4d q = Vector4d(1, 0, 0, 0);       // q(t_En) of SPEC §4.2 (Hamilton [q0..q3])
  Matrix3d A_imu = Matrix3d::Identity();   // C from MF(t_En) to MF(t_E(n−1))
  Matrix3d E_imu_rad2 = Matrix3d::Zero();  // E_K of SPEC §4.3, in MF at t_En
  int64_t first_sample = 0;                // i0
  int64_t last_sample = 0;                 // K
  // SPEC §13: ∂ε_imu/∂m, the sensitivity of the increment's error (MF at t_En, §1) to the 12 constants,
  // S_K = Δ_Kᵀ S_(K−1) + ∂δρ_K/∂m, S_(i0) = 0 (same samples as E_K; the fractional ends are neglected as
  // in §4.3).
  GyroSensitivity S_imu = GyroSensitivity::Zero();
  // The part of E_K that is white from sample to sample (angle random walk only): σ_wG² T·(K − i0)·I.
  // With the constants carried by S_imu this is the increment's random covariance (SPEC §3 [beyond]).
  Matrix3d E_white_rad2 = Matrix3d::Zero();
  bool usable = true;  // false: a gap or missing data; see reason
  std::string reason;  // why it is unusable, naming sample indices
};

// The covariance recursion of §4.3, E_k = Δ_kᵀ E_(k−1) Δ_k + Q_k, is carried in the frame of the interval's
// start epoch: with B_k the rotation from the epoch to t_Ik (the running quaternion, which the increment
// needs anyway), E_k = B_kᵀ G_k B_k and G_k = G_(k−1) + B_k Q_k B_kᵀ. It is the same number
// (tests/core/gyro_test.cpp checks it against the recursion as written) at a fraction of the cost per
// sample, because Q_k = c·I + d·diag(ρ_k²) and B(c·I)Bᵀ = c·I.
// The integrator's samples integrated but not yet summed (structure of arrays, so that the per-sample sums
// vectorise; see gyro.cpp).
struct GyroChunk {
  static constexpr int kSize = 256;
  alignas(64) double q0[kSize], q1[kSize], q2[kSize], q3[kSize];  // B_k as a quaternion
  alignas(64) double rx[kSize], ry[kSize], rz[kSize];             // ρ_k
};

class GyroIntegrator {
 public:
  explicit GyroIntegrator(const ImuSpec& imu);

  // Announces the next epoch time. Epoch times must increase, and an epoch must come before the IMU
  // sample that closes its interval (the first sample with t_Ik > t_En).
  Status AddEpochTime(double t_s);

  // Consumes consecutive samples ρ_k, k = first_k …; appends every interval they close to *closed.
  // Sample indices must increase; a jump is a gap: the intervals across it are closed as unusable.
  Status AddSamples(int64_t first_k, const Vector3d* rho_rad, size_t count, std::vector<ImuInterval>* closed);

  // Where the integrator's order stands, so that data can be checked before they are taken
  // (IncrementalCalibration::Prepare): the last epoch time announced and the last sample consumed.
  struct Order {
    double last_epoch_time_s = -1e300;
    bool has_samples = false;
    int64_t last_sample = -1;
  };
  Order order() const { return {last_epoch_time_s_, has_last_, last_k_}; }
  // The refusal AddEpochTime(t_s) or AddSamples(first_k, count) would give after `order`, or Ok and `order`
  // advanced as they would advance it. The Add functions check by these, so the two never disagree.
  Status CheckEpochTime(double t_s, Order* order) const;
  Status CheckSamples(int64_t first_k, size_t count, Order* order) const;

  // Announced epochs whose closing sample has not arrived yet.
  size_t pending_epochs() const { return pending_.size(); }
  bool has_samples() const { return has_last_; }
  int64_t last_sample() const { return last_k_; }
  const ImuSpec& spec() const { return imu_; }

 private:
  void FlushChunk();
  void ReachEpoch(double t_s, const Vector4d& q_to_epoch, const Matrix3d& E_at_epoch,
                  const GyroSensitivity& S_at_epoch, int64_t closing_sample,
                  std::vector<ImuInterval>* closed);

  ImuSpec imu_;
  std::deque<double> pending_;  // announced, not yet reached, epoch times
  int announced_ = 0;           // epochs announced so far
  int reached_ = 0;             // epochs reached (their closing sample consumed)
  double last_epoch_time_s_ = -1e300;

  bool has_last_ = false;
  int64_t last_k_ = -1;
  Vector3d last_rho_ = Vector3d::Zero();

  // The open interval, from the last reached epoch to t_I(last_k_).
  Vector4d q_run_ = Vector4d(1, 0, 0, 0);  // from the last epoch to t_I(last_k_)
  // The open interval's sums in the epoch frame (gyro.cpp's ChunkSums layout): Σ B_k·diag(d·ρ_k²)·B_kᵀ (6),
  // Σ c_k (1) — together G = Σ B_k Q_k B_kᵀ — and the §13 sums Σ B_k[:, i]·ρ_kj (27) and Σ B_k[:, i] (9).
  std::array<double, 43> sums_{};
  // Samples integrated but not yet summed: the per-sample sums run vectorised over chunks whose ends depend
  // only on the data (epochs, gaps, every kChunk samples), never on how the samples were split into calls,
  // so a streamed session sums exactly as its file does.
  GyroChunk chunk_{};
  int chunk_count_ = 0;
  GyroVarianceTerms q_terms_;  // of Q_k (§3)
  int64_t open_first_sample_ = 0;
  bool open_usable_ = true;
  std::string open_reason_;
  int steps_since_normalize_ = 0;
};

}  // namespace astrocal
