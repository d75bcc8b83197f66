// See sim_args.h.
#include "sim_args.h"

#include "astrocal/core/so3.h"

namespace astrocal::cli {

using so3::kDegToRad;

void SimArgs::Add(CLI::App* cmd) {
  cmd->add_option("--scenario", scenario, "paper | single-axis | static | short | adaptive")
      ->capture_default_str()
      ->check(CLI::IsMember({"paper", "single-axis", "static", "short", "adaptive"}));
  cmd->add_option("--beta-deg", beta_deg, "true β = ψ ϑ γ in degrees")->expected(3)->capture_default_str();
  cmd->add_flag("--noiseless", noiseless, "turn every error off (gyro, star noise, camera α errors)");
  cmd->add_flag("--no-enu", no_enu, "leave enu_deg out of the epochs (the vertical then comes from ERFA)");
  cmd->add_option("--serial", serial, "unit serial in the header")->capture_default_str();
  cmd->add_flag("--no-gyro-noise", no_gyro_noise, "no gyro white noise (angle random walk)");
  cmd->add_flag("--no-gyro-bias", no_gyro_bias, "no gyro bias");
  cmd->add_flag("--no-gyro-scale-misalignment", no_gyro_scale_misalignment,
                "no gyro scale factor or misalignment");
  cmd->add_flag("--no-star-noise", no_star_noise, "no star direction noise");
  cmd->add_flag("--no-camera-errors", no_camera_errors, "header camera angles α are exact");
  cmd->add_flag("--no-refraction", no_refraction, "no atmosphere (vacuum)");
  cmd->add_option("--sigma-star-arcsec", sigma_star_arcsec, "σ of one bright star's direction")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 100.0));
  cmd->add_option("--sigma-alpha-arcsec", sigma_alpha_arcsec, "stage-one σ of cameras 2.. per axis")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 100.0));
  cmd->add_option("--magnitude-limit", magnitude_limit, "faintest star the cameras see (V)")
      ->capture_default_str()
      ->check(CLI::Range(2.0, 8.0));
  cmd->add_option("--imu-rate-hz", imu_rate_hz, "the IMU's sample rate (1 / T_IMU, SPEC §1)")
      ->capture_default_str()
      ->check(CLI::Range(10.0, 2000.0));
  cmd->add_option("--outlier-epochs", outlier_epochs,
                  "epochs with a time-sync fault: all their stars turned by --outlier-arcsec")
      ->capture_default_str()
      ->check(CLI::Range(0, 1000));
  cmd->add_option("--outlier-arcsec", outlier_arcsec, "size of a time-sync fault")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 3600.0));
  cmd->add_option("--error-scale", error_scale,
                  "GROUP=K: the unit's true errors are K× the σ its header declares (repeatable); GROUP is "
                  "gyro_misalignment, gyro_scale_factor, gyro_bias, camera_alpha, star_noise or gyro_noise")
      ->take_all();
}

Status SimArgs::ApplyErrorScales(sim::SimulationOptions& o) const {
  for (const std::string& item : error_scale) {
    const size_t eq = item.find('=');
    const std::string group = item.substr(0, eq);
    double k = 0.0;
    try {
      size_t used = 0;
      k = eq == std::string::npos ? -1.0 : std::stod(item.substr(eq + 1), &used);
      if (eq != std::string::npos && used != item.size() - eq - 1) k = -1.0;
    } catch (const std::exception&) {
      k = -1.0;
    }
    if (!(k >= 0.0 && k <= 1000.0))
      return InvalidArgument("--error-scale " + item + ": expected GROUP=K with K in [0, 1000]");
    sim::SimulationOptions::ErrorScale& s = o.true_error_scale;
    double* target = group == "gyro_misalignment"   ? &s.gyro_misalignment
                     : group == "gyro_scale_factor" ? &s.gyro_scale_factor
                     : group == "gyro_bias"         ? &s.gyro_bias
                     : group == "camera_alpha"      ? &s.camera_alpha
                     : group == "star_noise"        ? &s.star_noise
                     : group == "gyro_noise"        ? &s.gyro_noise
                                                    : nullptr;
    if (target == nullptr)
      return InvalidArgument("--error-scale " + item + ": unknown group \"" + group +
                             "\" (gyro_misalignment, gyro_scale_factor, gyro_bias, camera_alpha, star_noise, "
                             "gyro_noise)");
    *target = k;
  }
  return Status::Ok();
}

Result<sim::SimulationOptions> SimArgs::Options() const {
  auto scen = sim::ParseScenario(scenario);
  if (!scen.ok()) return scen.status();
  sim::SimulationOptions o;
  o.scenario = *scen;
  o.seed = seed;
  o.serial = serial;
  o.beta_rad = Vector3d(beta_deg[0], beta_deg[1], beta_deg[2]) * kDegToRad;
  o.with_enu = !no_enu;
  for (size_t i = 0; i < o.cameras.size(); ++i) {
    o.cameras[i].sigma_star_arcsec = sigma_star_arcsec;
    if (i > 0) o.cameras[i].sigma_alpha_arcsec = sigma_alpha_arcsec;
    o.cameras[i].magnitude_limit = magnitude_limit;
  }
  o.imu.period_s = 1.0 / imu_rate_hz;
  o.outlier_epochs = outlier_epochs;
  o.outlier_arcsec = outlier_arcsec;
  if (Status s = ApplyErrorScales(o); !s.ok()) return s;
  if (noiseless) o.SetNoiseless();
  if (no_gyro_noise) o.gyro_white_noise = false;
  if (no_gyro_bias) o.gyro_bias = false;
  if (no_gyro_scale_misalignment) o.gyro_scale_and_misalignment = false;
  if (no_star_noise) o.star_noise = false;
  if (no_camera_errors) o.camera_alpha_errors = false;
  if (no_refraction) {
    o.refraction = false;
    o.site.refractive_index = 1.0;
  }
  return o;
}

std::vector<double> Arcsec(const Vector3d& v_rad) {
  return {v_rad[0] * so3::kRadToArcsec, v_rad[1] * so3::kRadToArcsec, v_rad[2] * so3::kRadToArcsec};
}

}  // namespace astrocal::cli
