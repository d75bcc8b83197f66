#include "astrocal/format/calibration_json.h"

#include <algorithm>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/so3.h"

namespace astrocal::format {

using json = nlohmann::ordered_json;
using so3::kRadToArcsec;
using so3::kRadToDeg;

json JsonVector(const Vector3d& v) {
  return json::array({v.x(), v.y(), v.z()});
}

json JsonMatrix(const Matrix3d& m) {
  return json::array({JsonVector(m.row(0)), JsonVector(m.row(1)), JsonVector(m.row(2))});
}

namespace {
bool IsOutlier(const BetaEstimate& est, size_t n) {
  return std::find(est.outliers.begin(), est.outliers.end(), static_cast<int>(n)) != est.outliers.end();
}
}  // namespace

json EstimateToJson(const BetaEstimate& est) {
  return {{"estimator", est.estimator},
          {"beta_deg", JsonVector(est.beta_rad * kRadToDeg)},
          {"sigma_beta_arcsec", JsonVector(SigmaOf(est.P_beta_rad2) * kRadToArcsec)},
          {"sigma_beta_total_arcsec", JsonVector(SigmaOf(est.P_beta_total_rad2) * kRadToArcsec)},
          {"P_beta_rad2", JsonMatrix(est.P_beta_rad2)},
          {"P_beta_total_rad2", JsonMatrix(est.P_beta_total_rad2)},
          {"termination", TerminationName(est.summary.termination)},
          {"iterations", est.summary.iterations}};
}

json ModelCheckTestsToJson(const std::vector<ModelCheckTest>& list) {
  json tests = json::array();
  for (const ModelCheckTest& t : list) {
    json j = {{"group", t.group},   {"chi2", t.chi2},
              {"dof", t.dof},       {"p_value", t.p_value},
              {"scale", t.scale},   {"scale_upper", t.scale_upper},
              {"failed", t.failed}, {"applied_scale", t.applied_scale}};
    if (!IsResidualGroup(t.group)) {
      j["sum_r"] = t.sum_r;
      j["sum_r2"] = t.sum_r2;
    }
    tests.push_back(std::move(j));
  }
  return tests;
}

json ModelCheckToJson(const ModelCheck& m) {
  return {
      {"consistent", m.consistent},
      {"level", m.level},
      {"tests", ModelCheckTestsToJson(m.tests)},
      {"advice", m.advice},
      {"widened", m.widened},
      {"sigma_beta_total_declared_arcsec", JsonVector(SigmaOf(m.declared_P_beta_total_rad2) * kRadToArcsec)},
      {"P_beta_total_declared_rad2", JsonMatrix(m.declared_P_beta_total_rad2)},
      {"imu_type",
       {{"key", m.imu_type}, {"sessions", m.type_sessions}, {"tests", ModelCheckTestsToJson(m.type_tests)}}}};
}

json AcceptanceToJson(const AcceptanceLimits& limits) {
  json sigma = json::array();
  for (int i = 0; i < 3; ++i)
    sigma.push_back(limits.sigma_total_rad[i] > 0 ? json(limits.sigma_total_rad[i] * kRadToArcsec) : json());
  return {{"sigma_total_arcsec", sigma}, {"allow_widened", limits.allow_widened}};
}

json ConditionToJson(const ConditionReport& c) {
  json bundles = json::array();
  for (const AxisBundle& b : c.bundles) {
    bundles.push_back({{"axis_vf", JsonVector(b.axis_vf)},
                       {"axis_mf", JsonVector(b.axis_mf)},
                       {"increments", b.increments},
                       {"total_angle_deg", b.total_angle_rad * kRadToDeg},
                       {"largest_angle_deg", b.largest_angle_rad * kRadToDeg}});
  }
  json sigma = nullptr;
  if (c.rank_holds) sigma = JsonVector(c.predicted_sigma_vf_rad * kRadToArcsec);
  return {{"holds", c.holds},
          {"discrete_holds", c.discrete_holds},
          {"rank_holds", c.rank_holds},
          {"min_eigenvalue", c.min_eigenvalue},
          {"eigenvalues", JsonVector(c.eigenvalues)},
          {"worst_axis_mf", JsonVector(c.worst_axis_mf)},
          {"worst_axis_vf", JsonVector(c.worst_axis_vf)},
          {"predicted_sigma_vf_arcsec", sigma},
          {"increments", c.increments},
          {"significant_increments", c.significant_increments},
          {"largest_bundle_separation_deg", c.largest_bundle_separation_rad * kRadToDeg},
          {"bundles", bundles},
          {"advice", c.advice}};
}

json IncrementsToJson(std::span<const Increment> used, std::span<const RejectedIncrement> rejected,
                      std::span<const DroppedEpoch> dropped) {
  json rej = json::array();
  for (const RejectedIncrement& r : rejected)
    rej.push_back({{"from_epoch", r.from_epoch_n}, {"to_epoch", r.to_epoch_n}, {"reason", r.reason}});
  json drop = json::array();
  for (const DroppedEpoch& d : dropped)
    drop.push_back({{"epoch", d.n}, {"t_s", d.t_s}, {"reason", d.reason}});
  return {
      {"used", used.size()}, {"rejected", rejected.size()}, {"rejected_list", rej}, {"dropped_epochs", drop}};
}

json CalibrationToJson(const Calibration& cal) {
  const BetaEstimate& est = cal.estimate;
  const ValidationFigures& v = cal.validation;
  json summary = {{"termination", TerminationName(est.summary.termination)},
                  {"iterations", est.summary.iterations},
                  {"cost_per_iteration_rad2", est.summary.cost_per_iteration},
                  {"last_step_rad", est.summary.last_step_rad},
                  {"message", est.summary.message}};
  json before = json::array();
  for (const IncrementCheck& c : v.before_calibration)
    before.push_back({{"to_epoch", c.to_epoch_n},
                      {"t_s", c.t_s},
                      {"phi_difference_arcsec", c.phi_difference_rad * kRadToArcsec},
                      {"sigma_sum_arcsec", c.sigma_sum_rad * kRadToArcsec}});
  json residuals = json::array();
  for (size_t n = 0; n < est.residuals_rad.size(); ++n)
    residuals.push_back({{"to_epoch", cal.increments[n].to_epoch_n},
                         {"f_arcsec", JsonVector(est.residuals_rad[n] * kRadToArcsec)}});
  json dr = json::array();
  for (const DeadReckoningPoint& p : v.dead_reckoning)
    dr.push_back({{"epoch", p.epoch_n},
                  {"t_s", p.t_s},
                  {"theta_difference_arcsec", JsonVector(p.theta_difference_rad * kRadToArcsec)},
                  {"sigma_arcsec", JsonVector(p.sigma_rad * kRadToArcsec)}});
  json validation = {{"before_calibration", before},
                     {"increments_beyond_3sigma_before", v.increments_beyond_3sigma_before},
                     {"residual_mean_arcsec", JsonVector(v.residual_mean_rad * kRadToArcsec)},
                     {"residual_rms_arcsec", JsonVector(v.residual_rms_rad * kRadToArcsec)},
                     {"residuals", residuals},
                     {"dead_reckoning", dr},
                     {"dead_reckoning_fraction_inside_3sigma", JsonVector(v.fraction_inside_3sigma)},
                     {"dead_reckoning_fraction_inside_3sigma_all", v.fraction_inside_3sigma_all}};
  json p_mfa = json::array();
  for (const Matrix3d& P : cal.P_mfa_rad2) p_mfa.push_back(JsonMatrix(P));
  const Vector3d sigma_rad = SigmaOf(est.P_beta_rad2);
  json outliers = json::array();
  for (int n : est.outliers)
    outliers.push_back({{"from_epoch", cal.increments[static_cast<size_t>(n)].from_epoch_n},
                        {"to_epoch", cal.increments[static_cast<size_t>(n)].to_epoch_n},
                        {"f_arcsec", JsonVector(est.residuals_rad[static_cast<size_t>(n)] * kRadToArcsec)}});
  json systematics = {
      {"P_beta_camera_rad2", JsonMatrix(est.P_beta_camera_rad2)},
      {"P_beta_gyro_rad2", JsonMatrix(est.P_beta_gyro_rad2)},
      {"sigma_beta_camera_arcsec", JsonVector(SigmaOf(est.P_beta_camera_rad2) * kRadToArcsec)},
      {"sigma_beta_gyro_arcsec", JsonVector(SigmaOf(est.P_beta_gyro_rad2) * kRadToArcsec)}};
  if (est.gyro_constants.size() == 12) {
    json m = json::array();
    for (int i = 0; i < 12; ++i) m.push_back(est.gyro_constants[i]);
    systematics["gyro_constants"] =
        m;  // φ_xy φ_xz φ_yx φ_yz φ_zx φ_zy (rad), k_x k_y k_z, b_x b_y b_z (rad/s)
  }
  if (!est.camera_errors_rad.empty()) {
    json c = json::array();
    for (const Vector3d& a : est.camera_errors_rad) c.push_back(JsonVector(a * kRadToArcsec));
    systematics["camera_errors_arcsec"] = c;
  }
  json paper = nullptr;
  if (cal.paper) {
    paper = EstimateToJson(*cal.paper);
  } else if (!cal.paper_status.empty()) {
    paper = {{"estimator", EstimatorKindName(EstimatorKind::kPaper)}, {"error", cal.paper_status}};
  }
  json crb = nullptr;
  if (cal.cramer_rao) {
    crb = {
        {"sigma_unknown_systematics_arcsec", JsonVector(cal.cramer_rao->sigma_unknown_rad() * kRadToArcsec)},
        {"sigma_known_systematics_arcsec", JsonVector(cal.cramer_rao->sigma_known_rad() * kRadToArcsec)},
        {"P_beta_unknown_rad2", JsonMatrix(cal.cramer_rao->P_beta_unknown_rad2)},
        {"P_beta_known_rad2", JsonMatrix(cal.cramer_rao->P_beta_known_rad2)}};
  }
  json out = {{"serial", cal.serial},
              {"estimator", est.estimator},
              {"beta_deg", JsonVector(est.beta_rad * kRadToDeg)},
              {"beta_rad", JsonVector(est.beta_rad)},
              {"sigma_beta_arcsec", JsonVector(sigma_rad * kRadToArcsec)},
              {"P_beta_rad2", JsonMatrix(est.P_beta_rad2)},
              {"sigma_beta_total_arcsec", JsonVector(SigmaOf(est.P_beta_total_rad2) * kRadToArcsec)},
              {"P_beta_total_rad2", JsonMatrix(est.P_beta_total_rad2)},
              {"systematics", systematics},
              {"outliers", outliers},
              {"paper", paper},
              {"cramer_rao", crb},
              {"P_clb_rad2", JsonMatrix(cal.P_clb_rad2)},
              {"C_vf_mf", JsonMatrix(est.C_vf_to_mf)},
              {"residual_sigma_arcsec", JsonVector(est.residual_sigma_rad * kRadToArcsec)},
              {"P_mfa_rad2", p_mfa},
              {"condition",
               [&] {
                 json c = ConditionToJson(cal.condition);
                 if (cal.condition.rank_holds)
                   c["predicted_sigma_beta_arcsec"] =
                       JsonVector(PredictedBetaSigmaRad(cal.condition, est.beta_rad) * kRadToArcsec);
                 return c;
               }()},
              {"increments", IncrementsToJson(cal.increments, cal.rejected, cal.dropped_epochs)},
              {"summary", summary},
              {"validation", validation}};
  if (est.model_check) out["model_check"] = ModelCheckToJson(*est.model_check);
  // SPEC §17: the verdict against the limits it was judged by (null: no limit for that angle).
  out["session_start_utc"] = cal.session_start_utc;
  out["imu_samples"] = cal.imu_samples;
  out["verdict"] = std::string(VerdictName(cal.verdict.verdict));
  out["verdict_reason"] = cal.verdict.reason;
  out["acceptance"] = AcceptanceToJson(cal.acceptance);
  return out;
}

json CalibrationArtefactsToJson(const Calibration& cal) {
  json epochs = json::array();
  for (size_t n = 0; n < cal.epochs.size(); ++n) {
    const EpochAttitude& e = cal.epochs[n];
    epochs.push_back({{"n", e.n},
                      {"t_s", e.t_s},
                      {"stars", e.star_count},
                      {"vertical", VerticalSourceName(e.vertical)},
                      {"C_vf_gcrs", JsonMatrix(e.C_vf_to_gcrs)},
                      {"P_avu_rad2", JsonMatrix(e.P_avu_rad2)},
                      {"P_mfa_rad2", JsonMatrix(cal.P_mfa_rad2[n])}});
  }
  json increments = json::array();
  for (size_t n = 0; n < cal.increments.size(); ++n) {
    const Increment& i = cal.increments[n];
    increments.push_back({{"from_epoch", i.from_epoch_n},
                          {"to_epoch", i.to_epoch_n},
                          {"first_sample", i.first_sample},
                          {"last_sample", i.last_sample},
                          {"A_imu", JsonMatrix(i.A_imu)},
                          {"E_imu_rad2", JsonMatrix(i.E_imu_rad2)},
                          {"A_avu", JsonMatrix(i.A_avu)},
                          {"P_eps_avu_rad2", JsonMatrix(i.P_eps_avu_rad2)},
                          {"phi_imu_rad", i.phi_imu_rad},
                          {"phi_avu_rad", i.phi_avu_rad},
                          {"axis_mf", JsonVector(i.axis_mf)},
                          {"axis_vf", JsonVector(i.axis_vf)},
                          {"f_rad", JsonVector(cal.estimate.residuals_rad[n])},
                          {"outlier", IsOutlier(cal.estimate, n)}});
  }
  return {{"epochs", epochs}, {"increments", increments}};
}

}  // namespace astrocal::format
