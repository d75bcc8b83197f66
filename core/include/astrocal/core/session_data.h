// In-memory form of a calibration session (SPEC §2). Everything in SI units inside (rad, s); the session
// file library (session/) converts from the interface units of SPEC §12 (deg, arcsec, deg/h) exactly once.
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace astrocal {

using Eigen::Matrix3d;
using Eigen::Vector3d;

// A UTC calendar instant (session time zero). Core has no clocks; this is only data.
struct UtcInstant {
  int year = 2000, month = 1, day = 1, hour = 0, minute = 0;
  double second = 0.0;
};

struct Site {
  double latitude_rad = 0.0;   // geodetic
  double longitude_rad = 0.0;  // east positive
  double height_m = 0.0;
  std::optional<double> refractive_index;  // when absent: standard atmosphere at height_m (§5.2)
};

// The gyro error specification of SPEC §3.
struct ImuSpec {
  double period_s = 0.005;              // T_IMU
  double t_imu0_s = 0.0;                // time stamp of sample k = 0
  double sigma_misalignment_rad = 0.0;  // σ_φG
  double sigma_scale_factor = 0.0;      // σ_kG (dimensionless)
  double arw_rad_per_sqrt_s = 0.0;      // σ_wG
  double sigma_bias_rad_per_s = 0.0;    // σ_bG

  double SampleTime(int64_t k) const { return t_imu0_s + static_cast<double>(k) * period_s; }
};

struct CameraSpec {
  int id = 1;                             // as named in the session; camera index 0 is VF (α = 0)
  Vector3d alpha_rad = Vector3d::Zero();  // α_i of CF_i relative to VF, β convention (§1, §5.1)
  Matrix3d P_alpha_rad2 = Matrix3d::Zero();
  double sigma_star_rad = 0.0;  // one-axis σ of one star direction
};

// The 2-axis stand that turns and holds the unit (SPEC §16 [beyond]): azimuth about Up, then tilt about the
// table's x axis, C_table_to_enu = Rz(azimuth)·Rx(tilt); the unit sits on the table with its VF at
// C_vf_to_table = C(mount) (β convention; zero: VF aligned with the table, VF z up at tilt 0). Azimuth has no
// limit. The planner (planner.h) turns within these limits.
struct StandSpec {
  double tilt_min_rad = -45.0 * 3.14159265358979323846 / 180.0;
  double tilt_max_rad = 45.0 * 3.14159265358979323846 / 180.0;
  double max_rate_rad_per_s = 2.0 * 3.14159265358979323846 / 180.0;  // of either axis
  double settle_s = 7.5;                  // after a turn, before the first epoch of the hold
  Vector3d mount_rad = Vector3d::Zero();  // VF relative to the table
};

struct DeviceDescription {
  std::string serial;
  // The unit's type as the line names it ("SNS-4 rev B"; issue 28), "" when not named: the model check pools
  // the units of one named type (SPEC §15), else of one declared gyro model.
  std::string unit_type;
  UtcInstant t0_utc;
  Site site;
  ImuSpec imu;
  std::vector<CameraSpec> cameras;
  std::optional<StandSpec> stand;  // when the station describes its stand
};

struct StarObservation {
  int camera_index = 0;                 // index into DeviceDescription::cameras (not the id)
  Vector3d b_cf = Vector3d::UnitZ();    // measured unit vector in CF_i, through the atmosphere
  Vector3d r_gcrs = Vector3d::UnitZ();  // catalogue unit vector in GCRS
  double sigma_rad = 0.0;               // one-axis σ of this star's direction
  int64_t hip = 0;                      // catalogue number, 0 when unknown
};

struct EpochMeasurement {
  int64_t n = 0;                    // epoch number as sent by the station
  double t_s = 0.0;                 // session time
  std::optional<Vector3d> enu_rad;  // heading, pitch, roll of VF in ENU (§1 choice), when known
  std::optional<Eigen::Vector2d>
      stand_rad;  // the stand's [azimuth, tilt] at t_s, when the station sends them
  std::vector<StarObservation> stars;
};

// Consecutive IMU samples ρ_k, k = first_k … first_k + rho_rad.size() − 1 (SPEC §2).
struct ImuBlock {
  int64_t first_k = 0;
  std::vector<Vector3d> rho_rad;
};

}  // namespace astrocal
