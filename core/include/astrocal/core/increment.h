// One attitude increment between consecutive usable epochs: the IMU's (SPEC §4) and the star unit's
// (SPEC §5.5), with their covariances and axes (SPEC §6).
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <string>

#include "astrocal/core/session_data.h"

namespace astrocal {

struct Increment {
  int64_t from_epoch_n = 0;  // epoch numbers as the station sent them
  int64_t to_epoch_n = 0;
  int from_epoch = 0;  // indices into the list of usable epochs
  int to_epoch = 0;
  Matrix3d A_imu = Matrix3d::Identity();     // MF(t_En) → MF(t_E(n−1)), §4.2
  Matrix3d E_imu_rad2 = Matrix3d::Zero();    // §4.3
  Matrix3d E_white_rad2 = Matrix3d::Zero();  // its sample-to-sample white part (ARW only), §3 [beyond]
  Eigen::Matrix<double, 3, 12> S_imu = Eigen::Matrix<double, 3, 12>::Zero();  // ∂ε_imu/∂m, §13 (gyro.h)
  Matrix3d A_avu = Matrix3d::Identity();       // VF(t_En) → VF(t_E(n−1)), §5.5
  Matrix3d P_eps_avu_rad2 = Matrix3d::Zero();  // §5.5
  double phi_imu_rad = 0.0;                    // rotation angles (§6, §9)
  double phi_avu_rad = 0.0;
  double sigma_imu_rad = 0.0;            // √tr E_imu (§4.3)
  double sigma_avu_rad = 0.0;            // √tr P_εavu (§5.5)
  Vector3d axis_mf = Vector3d::UnitZ();  // axis of A_imu in MF
  Vector3d axis_vf = Vector3d::UnitZ();  // axis of A_avu in VF
  int64_t first_sample = 0;              // i0 … K of §4.2
  int64_t last_sample = 0;
};

// An increment that could not be formed, and why (names the epochs and sample indices).
struct RejectedIncrement {
  int64_t from_epoch_n = 0;
  int64_t to_epoch_n = 0;
  std::string reason;
};

// An epoch that gave no attitude (fewer than 2 usable stars, parallel stars); dropped, not fatal.
struct DroppedEpoch {
  int64_t n = 0;
  double t_s = 0.0;
  std::string reason;
};

// SPEC §5.5: A_avu,n = C(n−1)ᵀ C(n); P_εavu,n = P_avu,n + A_avu,nᵀ P_avu,(n−1) A_avu,n.
Matrix3d StarIncrement(const Matrix3d& C_vf_to_gcrs_prev, const Matrix3d& C_vf_to_gcrs);
Matrix3d StarIncrementCovariance(const Matrix3d& A_avu, const Matrix3d& P_avu_prev_rad2,
                                 const Matrix3d& P_avu_rad2);

}  // namespace astrocal
