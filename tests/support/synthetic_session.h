// A small synthetic station for tests, independent of the core's integrator: the unit's attitude is an
// analytic function of time (Earth rotation about a fixed GCRS axis, then stand turns about MF axes with
// raised-cosine profiles), the gyro samples are ∫ω dt by 5-point Gauss–Legendre per sample, the stars are
// directions around each camera's boresight. The real station simulator is astrocal::sim (issue 3).
#pragma once

#include <random>
#include <vector>

#include "astrocal/core/session_data.h"
#include "astrocal/format/session_file.h"

namespace astrocal::testing {

struct Turn {
  double start_s;
  double duration_s;
  Vector3d axis_mf;  // unit
  double angle_rad;
};

struct SyntheticOptions {
  Vector3d beta_rad = Vector3d(0.3, -0.2, 0.4);
  double earth_rate_rad_per_s = 7.2921159e-5;
  double period_s = 0.005;
  double t_imu0_s = 0.0023;
  double duration_s = 600.0;
  std::vector<double> epoch_times_s;  // empty: every 20 s from 1.7 s
  std::vector<Turn> turns;            // empty: the default two-axis schedule
  int stars_per_camera = 15;
  double star_sigma_rad = 0.0;    // noise added to b (0: noiseless)
  double gyro_white_rad = 0.0;    // σ of white noise added per sample (0: noiseless)
  double refractive_index = 1.0;  // 1: vacuum
  bool with_enu = true;
  unsigned seed = 1;
};

// Two-axis schedule: turns about MF z, then x, then z and y.
std::vector<Turn> DefaultTurns();

struct SyntheticSession {
  format::SessionFile file;
  // Truth, for tests only.
  Matrix3d C_vf_to_mf;
};

class SyntheticStation {
 public:
  explicit SyntheticStation(SyntheticOptions options);
  // True MF attitude (MF → GCRS) and body rate (MF) at time t.
  Matrix3d C_mf_to_gcrs(double t_s) const;
  Vector3d omega_mf(double t_s) const;
  // Exact ∫ω dt over [t0, t1] (Gauss–Legendre, 5 points).
  Vector3d IntegratedRate(double t0_s, double t1_s) const;
  SyntheticSession Generate() const;
  const SyntheticOptions& options() const { return options_; }

 private:
  // Attitude of the stand part S(t) (MF at t → MF at 0) and the turn in progress.
  Matrix3d Stand(double t_s) const;
  SyntheticOptions options_;
  std::vector<Matrix3d> after_turn_;  // S after turns 0..i, all of them over
  Matrix3d C_mf0_to_gcrs_;
  Vector3d earth_axis_gcrs_;
  Vector3d up0_gcrs_;
};

}  // namespace astrocal::testing
