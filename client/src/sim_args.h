// The simulation options a command line can set; shared by simulate, montecarlo and line.
#pragma once

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

#include "adaptive_command.h"
#include "astrocal/core/status.h"
#include "astrocal/sim/station.h"

namespace astrocal::cli {

struct SimArgs {
  std::string scenario = "paper";
  uint64_t seed = 1;
  std::vector<double> beta_deg = {32.0, -7.0, 12.0};
  bool noiseless = false;
  bool no_enu = false;
  std::string serial = "SIM-0001";
  bool no_gyro_noise = false, no_gyro_bias = false, no_gyro_scale_misalignment = false;
  bool no_star_noise = false, no_camera_errors = false, no_refraction = false;
  double sigma_star_arcsec = 2.0;
  double sigma_alpha_arcsec = 1.5;
  double magnitude_limit = 6.8;
  double imu_rate_hz = 200.0;  // 1 / T_IMU
  int outlier_epochs = 0;
  double outlier_arcsec = 30.0;
  std::vector<std::string> error_scale;  // GROUP=K, SPEC §15
  AdaptiveArgs adaptive;                 // --scenario adaptive (issue 16)

  void Add(CLI::App* cmd);
  // "GROUP=K" into the simulator's true error scales.
  Status ApplyErrorScales(sim::SimulationOptions& o) const;
  Result<sim::SimulationOptions> Options() const;
};

// Three angles in radians as a JSON list of arcseconds.
std::vector<double> Arcsec(const Vector3d& v_rad);

}  // namespace astrocal::cli
