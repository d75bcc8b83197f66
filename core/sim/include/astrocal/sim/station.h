// The project's physics model of a calibration station (issue 3): a site on the rotating Earth (ERFA), a
// 2-axis stand with a schedule of static segments and smooth turns, a star unit of I cameras looking at the
// real sky through the atmosphere, and a strapdown IMU with the error model of SPEC §3. No I/O here: the
// result is core data (device, epochs, IMU blocks) plus the truth; `astrocal simulate` writes it to a file.
//
// Frames: ENU of the site; TABLE, the stand's table: C_table_to_enu = Rz(azimuth)·Rx(tilt) (azimuth about Up,
// then tilt about the table's horizontal x axis); the unit's MF is mounted on the table with C_mf_to_table
// (identity by default); VF relative to MF is β (SPEC §1).
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "astrocal/core/planner.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"
#include "astrocal/sim/catalog.h"

namespace astrocal::sim {

using Eigen::Matrix3d;

// A deterministic normal generator: the same seed gives the same numbers on every platform (the standard
// fixes mt19937_64 but not normal_distribution).
class Random {
 public:
  explicit Random(uint64_t seed) : engine_(seed) {}
  double Uniform();  // [0, 1)
  double Normal();   // N(0, 1), Box–Muller
  Vector3d Normal3() { return {Normal(), Normal(), Normal()}; }
  uint64_t Next() { return engine_(); }

 private:
  std::mt19937_64 engine_;
  bool has_spare_ = false;
  double spare_ = 0.0;
};

// The site on the rotating Earth. Earth orientation from ERFA at t0 (IAU 2006/2000A, UT1 = UTC, no polar
// motion: C_gcrs_to_itrs = R3(ERA)·C_gcrs_to_cirs); over a session the Earth then turns at the constant ERA
// rate about the CIP (the change of precession–nutation in an hour is below 1e-9 rad).
class SiteModel {
 public:
  SiteModel(const Site& site, const UtcInstant& t0_utc);
  Matrix3d C_enu_to_gcrs(double t_s) const;
  // Earth rotation rate in ENU (constant).
  const Vector3d& earth_rate_enu() const { return earth_rate_enu_; }
  Vector3d up_gcrs(double t_s) const { return C_enu_to_gcrs(t_s).col(2); }

 private:
  Matrix3d C_cirs_to_gcrs_;
  Matrix3d C_enu_to_itrs_;
  double era0_rad_ = 0.0;
  Vector3d earth_rate_enu_;
};

using astrocal::kEarthRotationRateRadPerS;  // planner.h

// One segment of the stand's schedule: a hold, or a smooth turn (raised-cosine angle profile) of one axis.
struct StandSegment {
  enum class Kind { kHold, kAzimuthTurn, kTiltTurn } kind = Kind::kHold;
  double duration_s = 0.0;
  double amplitude_rad = 0.0;  // turns only
  int epochs = 0;              // holds: how many epochs the star unit takes in it
};

// The stand's angles as functions of time.
class StandSchedule {
 public:
  StandSchedule(std::vector<StandSegment> segments, double azimuth0_rad, double tilt0_rad);
  double duration_s() const { return duration_s_; }
  // Azimuth and tilt and their rates at t.
  void Angles(double t_s, double* azimuth_rad, double* tilt_rad, double* azimuth_rate,
              double* tilt_rate) const;
  // Times inside a turn where the rate's derivative jumps (a turn's start and end): quadrature splits there.
  const std::vector<double>& kinks_s() const { return kinks_s_; }
  // Whether [t0, t1] lies in one hold (or after the last segment): the angles are those of t0 throughout and
  // the rates zero, so that the body rate is one value there.
  bool StillThrough(double t0_s, double t1_s) const;
  const std::vector<StandSegment>& segments() const { return segments_; }
  const std::vector<double>& segment_starts_s() const { return starts_s_; }

 private:
  std::vector<StandSegment> segments_;
  std::vector<double> starts_s_;
  std::vector<double> azimuth_before_, tilt_before_;
  std::vector<double> kinks_s_;
  double duration_s_ = 0.0;
};

enum class Scenario { kPaper, kSingleAxis, kStatic, kShort, kAdaptive };
Result<Scenario> ParseScenario(const std::string& name);
const char* ScenarioName(Scenario s);
// Built-in schedules: `paper` (13 holds, 12 turns of 10–15°, 73 epochs, three axis bundles, ≈ 36 min),
// `single-axis` (azimuth turns only), `static` (Earth rotation only), `short` (7 holds of 3 epochs and 6
// turns giving the paper's three bundles, ≈ 10 min: for Monte Carlo small enough for CI), `adaptive` (the
// first hold of 2 epochs; the closed-loop station of adaptive.h plans the rest, SPEC §16).
std::vector<StandSegment> ScenarioSegments(Scenario s);
// A hold of `epochs` epochs on a stand that settles for settle_s after a turn and before the next:
// 2·settle_s + (epochs − 1)·spacing (the built-in schedules: settle 7.5 s, spacing 30 s).
StandSegment HoldSegment(int epochs, double settle_s, double epoch_spacing_s);

struct CameraModel {
  Vector3d alpha_rad = Vector3d::Zero();  // true angles of CF_i relative to VF (β convention)
  double sigma_alpha_arcsec = 1.5;        // stage-one error σ per axis (P_α = σ² I); camera 0 has none
  double half_field_rad = 4.5 * 3.14159265358979323846 / 180.0;
  double magnitude_limit = 6.8;
  double sigma_star_arcsec = 2.0;  // for the brightest stars
};

struct SimulationOptions {
  Scenario scenario = Scenario::kPaper;
  uint64_t seed = 1;
  std::string serial = "SIM-0001";
  Vector3d beta_rad = Vector3d(32.0, -7.0, 12.0) * 3.14159265358979323846 / 180.0;
  Site site{55.7 * 3.14159265358979323846 / 180.0, 37.6 * 3.14159265358979323846 / 180.0, 200.0,
            std::nullopt};
  UtcInstant t0_utc{2026, 2, 10, 19, 0, 0.0};
  std::vector<CameraModel> cameras = DefaultCameras();
  ImuSpec imu = DefaultImu();
  // Mounting of the unit on the table; by default the star unit's VF is aligned with the table (VF z up at
  // tilt 0), i.e. C_mf_to_table = C_vf_to_mf(β)ᵀ, as on the golden sessions.
  std::optional<Matrix3d> C_mf_to_table;
  double min_elevation_rad = 15.0 * 3.14159265358979323846 / 180.0;  // stars lower are not seen
  double epoch_spacing_s = 30.0;
  bool star_sigma_grows_with_magnitude = true;
  bool with_enu = true;
  // The stand described in the header, and its angles on every epoch (`stand_deg`), when set (SPEC §16).
  std::optional<StandSpec> stand;
  // A schedule of its own instead of the scenario's (the adaptive station's, adaptive.h).
  std::vector<StandSegment> segments;
  // Epoch jitter, star noise and gyro noise from three streams of their own, so that a longer schedule
  // gives the same data for its first part (the adaptive station re-simulates as it goes). Off for the
  // built-in schedules, whose files stay byte for byte those of earlier versions.
  bool prefix_stable_noise = false;
  // Error switches (all on by default; --noiseless turns every one off).
  bool gyro_white_noise = true;
  bool gyro_bias = true;
  bool gyro_scale_and_misalignment = true;
  bool star_noise = true;
  bool camera_alpha_errors = true;
  bool refraction = true;
  // Time-sync faults: this many epochs (never the first or the last) have all their stars turned together
  // by outlier_arcsec about a random axis, as the paper's outlying increments (its Fig. 2). Drawn from a
  // separate stream, so the rest of the session does not change with them.
  int outlier_epochs = 0;
  double outlier_arcsec = 30.0;
  // True errors K× the σ the header declares (issue 17, SPEC §15): the header keeps the declared σ, the
  // simulated unit draws its errors with K·σ. 1 everywhere by default (the same session, byte for byte).
  struct ErrorScale {
    double gyro_misalignment = 1.0;  // φ_ij drawn with K·σ_φG
    double gyro_scale_factor = 1.0;  // k_i with K·σ_kG
    double gyro_bias = 1.0;          // b_i with K·σ_bG
    double camera_alpha = 1.0;       // every camera's stage-one error δα_i with K·σ_α
    double star_noise = 1.0;         // each star direction's noise with K·σ_j
    double gyro_noise = 1.0;         // the angle random walk with K·σ_wG
    bool IsDeclared() const;         // every factor 1
  } true_error_scale;

  static std::vector<CameraModel> DefaultCameras();
  static ImuSpec DefaultImu();
  void SetNoiseless();
  Status Validate() const;
};

struct EpochTruth {
  int64_t n = 0;
  double t_s = 0.0;
  Matrix3d C_vf_to_gcrs;
  int star_count = 0;
};

struct SimulationTruth {
  Vector3d beta_rad;
  Matrix3d C_vf_to_mf;
  std::vector<Vector3d> alpha_true_rad;
  Matrix3d M_G;     // gyro scale/misalignment (SPEC §3)
  Vector3d db_rad;  // bias per sample
  std::vector<EpochTruth> epochs;
  std::vector<double> turn_times_s;
  std::vector<int64_t> outlier_epochs;  // epoch numbers with a time-sync fault
};

struct SimulatedSession {
  DeviceDescription device;
  std::vector<EpochMeasurement> epochs;
  std::vector<ImuBlock> imu;
  SimulationTruth truth;
};

// The station: its models, and exact values of the unit's motion for tests.
class Station {
 public:
  static Result<Station> Create(const SimulationOptions& options);
  Result<SimulatedSession> Simulate(const SkyIndex& sky) const;

  Matrix3d C_mf_to_gcrs(double t_s) const;
  Vector3d omega_mf(double t_s) const;                      // body rate, rad/s
  Vector3d IntegratedRate(double t0_s, double t1_s) const;  // exact ∫ω dt (Gauss–Legendre, split at kinks)
  const StandSchedule& schedule() const { return schedule_; }
  const SiteModel& site() const { return site_; }
  const SimulationOptions& options() const { return options_; }
  std::vector<double> EpochTimes(Random& rng) const;

 private:
  Station(const SimulationOptions& options, StandSchedule schedule);
  SimulationOptions options_;
  StandSchedule schedule_;
  SiteModel site_;
  Matrix3d C_mf_to_table_;
};

}  // namespace astrocal::sim
