#include "astrocal/adapter/convert.h"

#include <algorithm>
#include <cmath>

#include "astrocal/adapter/document_json.h"
#include "astrocal/core/covariance.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/utc.h"

namespace astrocal::adapter {

using so3::kArcsecToRad;
using so3::kDegToRad;
using so3::kRadToArcsec;
using so3::kRadToDeg;

namespace {

// `field` names it for people ("epochs[2] (epoch 7).stars[0].b"); `path` is its path in the request
// ("epochs[2].stars[0].b", the BadRequest field), the same when not given.
template <typename Repeated>
Status Vec3(const Repeated& values, const std::string& field, Vector3d* out, std::string path = "") {
  if (path.empty()) path = field;
  if (values.size() != 3)
    return InvalidArgument(field + " must have 3 numbers, got " + std::to_string(values.size()))
        .WithField(path);
  for (int i = 0; i < 3; ++i) (*out)[i] = values[i];
  if (!out->allFinite()) return InvalidArgument(field + " is not finite").WithField(path);
  return Status::Ok();
}

// A vector appended to a repeated field (a list of them: Add3 again), or set as its only value (SetVec3).
template <typename Repeated>
void Add3(const Vector3d& v, Repeated* out) {
  for (int i = 0; i < 3; ++i) out->Add(v[i]);
}
template <typename Repeated>
void SetVec3(const Vector3d& v, Repeated* out) {
  out->Clear();
  Add3(v, out);
}

bool Finite(double x) {
  return std::isfinite(x);
}

}  // namespace

Result<DeviceDescription> FromProto(const v1::SessionHeader& h) {
  DeviceDescription d;
  d.serial = h.serial();
  d.unit_type = h.unit_type();
  auto t0 = ParseUtc(h.t0_utc());
  if (!t0.ok()) return InvalidArgument("header.t0_utc: " + t0.status().message()).WithField("header.t0_utc");
  d.t0_utc = *t0;
  if (!h.has_site()) return InvalidArgument("header.site is missing").WithField("header.site");
  if (!h.has_imu()) return InvalidArgument("header.imu is missing").WithField("header.imu");
  const v1::Site& s = h.site();
  if (!Finite(s.latitude_rad()) || !Finite(s.longitude_rad()) || !Finite(s.height_m()))
    return InvalidArgument("header.site: a value is not finite").WithField("header.site");
  d.site.latitude_rad = s.latitude_rad();
  d.site.longitude_rad = s.longitude_rad();
  d.site.height_m = s.height_m();
  if (s.has_refractive_index()) d.site.refractive_index = s.refractive_index();
  const v1::ImuSpec& imu = h.imu();
  d.imu.period_s = imu.period_s();
  d.imu.t_imu0_s = imu.t_imu0_s();
  d.imu.sigma_misalignment_rad = imu.sigma_misalignment_rad();
  d.imu.sigma_scale_factor = imu.sigma_scale_factor();
  d.imu.arw_rad_per_sqrt_s = imu.arw_rad_per_sqrt_s();
  d.imu.sigma_bias_rad_per_s = imu.sigma_bias_rad_per_s();
  for (int i = 0; i < h.cameras_size(); ++i) {
    const v1::Camera& c = h.cameras(i);
    const std::string where = "header.cameras[" + std::to_string(i) + "]";
    CameraSpec cam;
    cam.id = c.id();
    if (Status st = Vec3(c.alpha_rad(), where + ".alpha_rad", &cam.alpha_rad); !st.ok()) return st;
    if (c.alpha_cov_rad2_size() != 9)
      return InvalidArgument(where + ".alpha_cov_rad2 must have 9 numbers (3×3 row by row)")
          .WithField(where + ".alpha_cov_rad2");
    for (int k = 0; k < 9; ++k) cam.P_alpha_rad2(k / 3, k % 3) = c.alpha_cov_rad2(k);
    cam.sigma_star_rad = c.sigma_star_rad();
    d.cameras.push_back(cam);
  }
  if (h.has_stand()) {
    const v1::Stand& ps = h.stand();
    StandSpec stand;
    if (ps.tilt_limits_rad_size() != 0) {
      if (ps.tilt_limits_rad_size() != 2)
        return InvalidArgument("header.stand.tilt_limits_rad must have 2 numbers [lowest, highest], got " +
                               std::to_string(ps.tilt_limits_rad_size()))
            .WithField("header.stand.tilt_limits_rad");
      stand.tilt_min_rad = ps.tilt_limits_rad(0);
      stand.tilt_max_rad = ps.tilt_limits_rad(1);
    }
    if (ps.has_max_rate_rad_per_s()) stand.max_rate_rad_per_s = ps.max_rate_rad_per_s();
    if (ps.has_settle_s()) stand.settle_s = ps.settle_s();
    if (ps.mount_rad_size() != 0)
      if (Status st = Vec3(ps.mount_rad(), "header.stand.mount_rad", &stand.mount_rad); !st.ok()) return st;
    d.stand = stand;
  }
  if (Status st = ValidateDevice(d); !st.ok()) return st;
  return d;
}

v1::SessionHeader ToProto(const DeviceDescription& d) {
  v1::SessionHeader h;
  h.set_serial(d.serial);
  h.set_unit_type(d.unit_type);
  h.set_t0_utc(FormatUtc(d.t0_utc));
  h.mutable_site()->set_latitude_rad(d.site.latitude_rad);
  h.mutable_site()->set_longitude_rad(d.site.longitude_rad);
  h.mutable_site()->set_height_m(d.site.height_m);
  if (d.site.refractive_index) h.mutable_site()->set_refractive_index(*d.site.refractive_index);
  v1::ImuSpec* imu = h.mutable_imu();
  imu->set_period_s(d.imu.period_s);
  imu->set_t_imu0_s(d.imu.t_imu0_s);
  imu->set_sigma_misalignment_rad(d.imu.sigma_misalignment_rad);
  imu->set_sigma_scale_factor(d.imu.sigma_scale_factor);
  imu->set_arw_rad_per_sqrt_s(d.imu.arw_rad_per_sqrt_s);
  imu->set_sigma_bias_rad_per_s(d.imu.sigma_bias_rad_per_s);
  for (const CameraSpec& c : d.cameras) {
    v1::Camera* pc = h.add_cameras();
    pc->set_id(c.id);
    SetVec3(c.alpha_rad, pc->mutable_alpha_rad());
    for (int k = 0; k < 9; ++k) pc->add_alpha_cov_rad2(c.P_alpha_rad2(k / 3, k % 3));
    pc->set_sigma_star_rad(c.sigma_star_rad);
  }
  if (d.stand) {
    v1::Stand* ps = h.mutable_stand();
    ps->add_tilt_limits_rad(d.stand->tilt_min_rad);
    ps->add_tilt_limits_rad(d.stand->tilt_max_rad);
    ps->set_max_rate_rad_per_s(d.stand->max_rate_rad_per_s);
    ps->set_settle_s(d.stand->settle_s);
    SetVec3(d.stand->mount_rad, ps->mutable_mount_rad());
  }
  return h;
}

Result<EpochMeasurement> FromProto(const v1::Epoch& pe, const DeviceDescription& d,
                                   const std::string& where) {
  EpochMeasurement e;
  e.n = pe.n();
  e.t_s = pe.t_s();
  const std::string at = where + " (epoch " + std::to_string(e.n) + ")";
  if (pe.enu_rad_size() != 0) {
    Vector3d enu;
    if (Status s = Vec3(pe.enu_rad(), at + ".enu_rad", &enu, where + ".enu_rad"); !s.ok()) return s;
    e.enu_rad = enu;
  }
  if (pe.stand_rad_size() != 0) {
    if (pe.stand_rad_size() != 2)
      return InvalidArgument(at + ".stand_rad must have 2 numbers [azimuth, tilt], got " +
                             std::to_string(pe.stand_rad_size()))
          .WithField(where + ".stand_rad");
    e.stand_rad = Eigen::Vector2d(pe.stand_rad(0), pe.stand_rad(1));
  }
  for (int j = 0; j < pe.stars_size(); ++j) {
    const v1::Star& ps = pe.stars(j);
    const std::string sw = at + ".stars[" + std::to_string(j) + "]";
    const std::string sw_path = where + ".stars[" + std::to_string(j) + "]";
    StarObservation s;
    s.camera_index = -1;
    for (size_t c = 0; c < d.cameras.size(); ++c)
      if (d.cameras[c].id == ps.camera()) s.camera_index = static_cast<int>(c);
    if (s.camera_index < 0)
      return InvalidArgument(sw + ".camera: " + std::to_string(ps.camera()) +
                             " is not a camera of the header")
          .WithField(sw_path + ".camera");
    if (Status st = Vec3(ps.b(), sw + ".b", &s.b_cf, sw_path + ".b"); !st.ok()) return st;
    if (Status st = Vec3(ps.r(), sw + ".r", &s.r_gcrs, sw_path + ".r"); !st.ok()) return st;
    s.sigma_rad = ps.has_sigma_rad() ? ps.sigma_rad() : d.cameras[s.camera_index].sigma_star_rad;
    s.hip = ps.hip();
    e.stars.push_back(s);
  }
  if (Status st = ValidateEpoch(d, e); !st.ok())
    return InvalidArgument(where + ": " + st.message()).WithField(where);
  return e;
}

v1::Epoch ToProto(const EpochMeasurement& e, const DeviceDescription& d) {
  v1::Epoch pe;
  pe.set_n(e.n);
  pe.set_t_s(e.t_s);
  if (e.enu_rad) SetVec3(*e.enu_rad, pe.mutable_enu_rad());
  if (e.stand_rad) {
    pe.add_stand_rad((*e.stand_rad)[0]);
    pe.add_stand_rad((*e.stand_rad)[1]);
  }
  for (const StarObservation& s : e.stars) {
    v1::Star* ps = pe.add_stars();
    ps->set_camera(d.cameras[s.camera_index].id);
    SetVec3(s.b_cf, ps->mutable_b());
    SetVec3(s.r_gcrs, ps->mutable_r());
    ps->set_sigma_rad(s.sigma_rad);
    ps->set_hip(s.hip);
  }
  return pe;
}

Result<ImuBlock> FromProto(const v1::ImuBatch& batch) {
  ImuBlock b;
  b.first_k = batch.first_k();
  if (batch.rho_rad_size() % 3 != 0)
    return InvalidArgument("imu.rho_rad has " + std::to_string(batch.rho_rad_size()) +
                           " numbers: it must hold 3 per sample")
        .WithField("imu.rho_rad");
  if (b.first_k < 0) return InvalidArgument("imu.first_k must not be negative").WithField("imu.first_k");
  if (b.first_k > (int64_t{1} << 50))
    return InvalidArgument("imu.first_k is too large to be a sample index (above 2^50)")
        .WithField("imu.first_k");
  b.rho_rad.resize(static_cast<size_t>(batch.rho_rad_size() / 3));
  for (size_t i = 0; i < b.rho_rad.size(); ++i) {
    const int o = static_cast<int>(3 * i);
    b.rho_rad[i] = Vector3d(batch.rho_rad(o), batch.rho_rad(o + 1), batch.rho_rad(o + 2));
  }
  return b;
}

void AppendToProto(int64_t first_k, const Vector3d* rho, size_t count, v1::ImuBatch* batch) {
  if (batch->rho_rad_size() == 0) batch->set_first_k(first_k);
  for (size_t i = 0; i < count; ++i)
    for (int c = 0; c < 3; ++c) batch->add_rho_rad(rho[i][c]);
}

void ToProto(const ConditionReport& c, v1::Condition* out) {
  out->set_holds(c.holds);
  out->set_discrete_holds(c.discrete_holds);
  out->set_rank_holds(c.rank_holds);
  out->set_min_eigenvalue(c.min_eigenvalue);
  out->set_min_eigenvalue_ratio(c.min_eigenvalue_ratio);
  SetVec3(c.eigenvalues, out->mutable_eigenvalues());
  SetVec3(c.worst_axis_mf, out->mutable_worst_axis_mf());
  SetVec3(c.worst_axis_vf, out->mutable_worst_axis_vf());
  out->set_increments(c.increments);
  out->set_significant_increments(c.significant_increments);
  out->set_largest_bundle_separation_deg(c.largest_bundle_separation_rad * kRadToDeg);
  out->clear_bundles();
  for (const AxisBundle& b : c.bundles) {
    v1::AxisBundle* pb = out->add_bundles();
    SetVec3(b.axis_vf, pb->mutable_axis_vf());
    SetVec3(b.axis_mf, pb->mutable_axis_mf());
    pb->set_increments(b.increments);
    pb->set_total_angle_deg(b.total_angle_rad * kRadToDeg);
    pb->set_largest_angle_deg(b.largest_angle_rad * kRadToDeg);
  }
  out->set_advice(c.advice);
  out->clear_predicted_sigma_vf_arcsec();
  if (c.rank_holds)
    SetVec3(c.predicted_sigma_vf_rad * kRadToArcsec, out->mutable_predicted_sigma_vf_arcsec());
}

namespace {

using Doubles = google::protobuf::RepeatedField<double>;

void Add9(const Matrix3d& m, Doubles* out) {  // row by row
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) out->Add(m(r, k));
}

void EstimateToProto(const BetaEstimate& e, v1::SolvedEstimate* out) {
  out->set_estimator(e.estimator);
  Add3(e.beta_rad * kRadToDeg, out->mutable_beta_deg());
  Add3(SigmaOf(e.P_beta_rad2) * kRadToArcsec, out->mutable_sigma_beta_arcsec());
  Add3(SigmaOf(e.P_beta_total_rad2) * kRadToArcsec, out->mutable_sigma_beta_total_arcsec());
  Add9(e.P_beta_rad2, out->mutable_p_beta_rad2());
  Add9(e.P_beta_total_rad2, out->mutable_p_beta_total_rad2());
  out->set_termination(TerminationName(e.summary.termination));
  out->set_iterations(e.summary.iterations);
}

void ModelCheckToProto(const ModelCheck& m, v1::ModelCheck* out) {
  out->set_consistent(m.consistent);
  out->set_level(m.level);
  for (const ModelCheckTest& t : m.tests) ToProto(t, out->add_tests());
  out->set_advice(m.advice);
  out->set_widened(m.widened);
  Add3(SigmaOf(m.declared_P_beta_total_rad2) * kRadToArcsec, out->mutable_sigma_beta_total_declared_arcsec());
  Add9(m.declared_P_beta_total_rad2, out->mutable_p_beta_total_declared_rad2());
  v1::ImuTypeCheck* type = out->mutable_imu_type();
  type->set_key(m.imu_type);
  type->set_sessions(m.type_sessions);
  for (const ModelCheckTest& t : m.type_tests) ToProto(t, type->add_tests());
}

void ValidationToProto(const Calibration& cal, v1::Validation* out) {
  const ValidationFigures& v = cal.validation;
  for (const IncrementCheck& c : v.before_calibration) {
    v1::IncrementCheck* pc = out->add_before_calibration();
    pc->set_to_epoch(c.to_epoch_n);
    pc->set_t_s(c.t_s);
    pc->set_phi_difference_arcsec(c.phi_difference_rad * kRadToArcsec);
    pc->set_sigma_sum_arcsec(c.sigma_sum_rad * kRadToArcsec);
  }
  out->set_increments_beyond_3sigma_before(v.increments_beyond_3sigma_before);
  Add3(v.residual_mean_rad * kRadToArcsec, out->mutable_residual_mean_arcsec());
  Add3(v.residual_rms_rad * kRadToArcsec, out->mutable_residual_rms_arcsec());
  const BetaEstimate& e = cal.estimate;
  for (size_t n = 0; n < e.residuals_rad.size(); ++n) {
    v1::IncrementResidual* r = out->add_residuals();
    r->set_to_epoch(cal.increments[n].to_epoch_n);
    Add3(e.residuals_rad[n] * kRadToArcsec, r->mutable_f_arcsec());
  }
  for (const DeadReckoningPoint& p : v.dead_reckoning) {
    v1::DeadReckoningPoint* pd = out->add_dead_reckoning();
    pd->set_epoch(p.epoch_n);
    pd->set_t_s(p.t_s);
    Add3(p.theta_difference_rad * kRadToArcsec, pd->mutable_theta_difference_arcsec());
    Add3(p.sigma_rad * kRadToArcsec, pd->mutable_sigma_arcsec());
  }
  Add3(v.fraction_inside_3sigma, out->mutable_dead_reckoning_fraction_inside_3sigma());
  out->set_dead_reckoning_fraction_inside_3sigma_all(v.fraction_inside_3sigma_all);
}

void ArtefactsToProto(const Calibration& cal, v1::Artefacts* out) {
  for (size_t n = 0; n < cal.epochs.size(); ++n) {
    const EpochAttitude& e = cal.epochs[n];
    v1::EpochArtefact* pe = out->add_epochs();
    pe->set_n(e.n);
    pe->set_t_s(e.t_s);
    pe->set_stars(e.star_count);
    pe->set_vertical(VerticalSourceName(e.vertical));
    Add9(e.C_vf_to_gcrs, pe->mutable_c_vf_gcrs());
    Add9(e.P_avu_rad2, pe->mutable_p_avu_rad2());
    Add9(cal.P_mfa_rad2[n], pe->mutable_p_mfa_rad2());
  }
  const BetaEstimate& est = cal.estimate;
  for (size_t n = 0; n < cal.increments.size(); ++n) {
    const Increment& i = cal.increments[n];
    v1::IncrementArtefact* pi = out->add_increments();
    pi->set_from_epoch(i.from_epoch_n);
    pi->set_to_epoch(i.to_epoch_n);
    pi->set_first_sample(i.first_sample);
    pi->set_last_sample(i.last_sample);
    Add9(i.A_imu, pi->mutable_a_imu());
    Add9(i.E_imu_rad2, pi->mutable_e_imu_rad2());
    Add9(i.A_avu, pi->mutable_a_avu());
    Add9(i.P_eps_avu_rad2, pi->mutable_p_eps_avu_rad2());
    pi->set_phi_imu_rad(i.phi_imu_rad);
    pi->set_phi_avu_rad(i.phi_avu_rad);
    Add3(i.axis_mf, pi->mutable_axis_mf());
    Add3(i.axis_vf, pi->mutable_axis_vf());
    Add3(est.residuals_rad[n], pi->mutable_f_rad());
    pi->set_outlier(std::find(est.outliers.begin(), est.outliers.end(), static_cast<int>(n)) !=
                    est.outliers.end());
  }
}

}  // namespace

void ToProto(std::span<const Increment> used, std::span<const RejectedIncrement> rejected,
             std::span<const DroppedEpoch> dropped, v1::IncrementCounts* out) {
  out->set_used(static_cast<int32_t>(used.size()));
  out->set_rejected(static_cast<int32_t>(rejected.size()));
  for (const RejectedIncrement& r : rejected) {
    v1::RejectedIncrement* pr = out->add_rejected_list();
    pr->set_from_epoch(r.from_epoch_n);
    pr->set_to_epoch(r.to_epoch_n);
    pr->set_reason(r.reason);
  }
  for (const DroppedEpoch& d : dropped) {
    v1::DroppedEpoch* pd = out->add_dropped_epochs();
    pd->set_epoch(d.n);
    pd->set_t_s(d.t_s);
    pd->set_reason(d.reason);
  }
}

v1::Calibration ToProto(const Calibration& cal, bool with_artefacts) {
  v1::Calibration c;
  const BetaEstimate& e = cal.estimate;
  c.set_schema_version(kDocumentSchemaVersion);
  c.set_serial(cal.serial);
  c.set_unit_type(cal.unit_type);
  c.set_estimator(e.estimator);
  Add3(e.beta_rad * kRadToDeg, c.mutable_beta_deg());
  Add3(e.beta_rad, c.mutable_beta_rad());
  Add3(SigmaOf(e.P_beta_rad2) * kRadToArcsec, c.mutable_sigma_beta_arcsec());
  Add9(e.P_beta_rad2, c.mutable_p_beta_rad2());
  Add3(SigmaOf(e.P_beta_total_rad2) * kRadToArcsec, c.mutable_sigma_beta_total_arcsec());
  Add9(e.P_beta_total_rad2, c.mutable_p_beta_total_rad2());
  v1::Systematics* sys = c.mutable_systematics();
  Add9(e.P_beta_camera_rad2, sys->mutable_p_beta_camera_rad2());
  Add9(e.P_beta_gyro_rad2, sys->mutable_p_beta_gyro_rad2());
  Add3(SigmaOf(e.P_beta_camera_rad2) * kRadToArcsec, sys->mutable_sigma_beta_camera_arcsec());
  Add3(SigmaOf(e.P_beta_gyro_rad2) * kRadToArcsec, sys->mutable_sigma_beta_gyro_arcsec());
  if (e.gyro_constants.size() == 12)
    for (int i = 0; i < 12; ++i) sys->add_gyro_constants(e.gyro_constants[i]);
  for (const Vector3d& a : e.camera_errors_rad) Add3(a * kRadToArcsec, sys->mutable_camera_errors_arcsec());
  for (int n : e.outliers) {
    const auto k = static_cast<size_t>(n);
    v1::Outlier* o = c.add_outliers();
    o->set_from_epoch(cal.increments[k].from_epoch_n);
    o->set_to_epoch(cal.increments[k].to_epoch_n);
    Add3(e.residuals_rad[k] * kRadToArcsec, o->mutable_f_arcsec());
  }
  if (cal.paper) {
    EstimateToProto(*cal.paper, c.mutable_paper());
  } else if (!cal.paper_status.empty()) {
    c.mutable_paper()->set_estimator(EstimatorKindName(EstimatorKind::kPaper));
    c.mutable_paper()->set_error(cal.paper_status);
  }
  if (cal.cramer_rao) {
    v1::CramerRaoBound* crb = c.mutable_cramer_rao();
    Add3(cal.cramer_rao->sigma_unknown_rad() * kRadToArcsec, crb->mutable_sigma_unknown_systematics_arcsec());
    Add3(cal.cramer_rao->sigma_known_rad() * kRadToArcsec, crb->mutable_sigma_known_systematics_arcsec());
    Add9(cal.cramer_rao->P_beta_unknown_rad2, crb->mutable_p_beta_unknown_rad2());
    Add9(cal.cramer_rao->P_beta_known_rad2, crb->mutable_p_beta_known_rad2());
  }
  Add9(cal.P_clb_rad2, c.mutable_p_clb_rad2());
  Add9(e.C_vf_to_mf, c.mutable_c_vf_mf());
  Add3(e.residual_sigma_rad * kRadToArcsec, c.mutable_residual_sigma_arcsec());
  for (const Matrix3d& P : cal.P_mfa_rad2) Add9(P, c.mutable_p_mfa_rad2());
  ToProto(cal.condition, c.mutable_condition());
  if (cal.condition.rank_holds)
    Add3(PredictedBetaSigmaRad(cal.condition, e.beta_rad) * kRadToArcsec,
         c.mutable_condition()->mutable_predicted_sigma_beta_arcsec());
  ToProto(cal.increments, cal.rejected, cal.dropped_epochs, c.mutable_increments());
  v1::SolveSummary* summary = c.mutable_summary();
  summary->set_termination(TerminationName(e.summary.termination));
  summary->set_iterations(e.summary.iterations);
  for (double x : e.summary.cost_per_iteration) summary->add_cost_per_iteration_rad2(x);
  summary->set_last_step_rad(e.summary.last_step_rad);
  summary->set_message(e.summary.message);
  ValidationToProto(cal, c.mutable_validation());
  if (e.model_check) ModelCheckToProto(*e.model_check, c.mutable_model_check());
  c.set_session_start_utc(cal.session_start_utc);
  c.set_imu_samples(cal.imu_samples);
  c.set_verdict(ToProto(cal.verdict.verdict));
  c.set_verdict_reason(cal.verdict.reason);
  Add3(cal.acceptance.sigma_total_rad.cwiseMax(0.0) * kRadToArcsec,
       c.mutable_acceptance()->mutable_sigma_total_arcsec());
  c.mutable_acceptance()->set_allow_widened(cal.acceptance.allow_widened);
  if (with_artefacts) ArtefactsToProto(cal, c.mutable_artefacts());
  return c;
}

void ToProto(const VersionChange& c, v1::VersionChange* out) {
  out->set_from_version(c.from_version);
  out->set_from_created_utc(c.from_created_utc);
  SetVec3(c.delta_rad * kRadToArcsec, out->mutable_delta_arcsec());
  SetVec3(c.sigma_rad * kRadToArcsec, out->mutable_sigma_arcsec());
  out->set_distance_sigma(c.distance_sigma);
  out->set_p_value(c.p_value);
  out->set_shifted(c.shifted);
  out->set_advice(c.advice);
}

void ToProto(const TypeCheck& c, v1::TypeCheck* out) {
  out->set_unit_type(c.unit_type);
  out->set_units(c.units);
  // A vector not computed (no other unit of the type) is left empty; a number not computed is NaN (null).
  const auto set = [](const Vector3d& v, google::protobuf::RepeatedField<double>* into) {
    if (v.allFinite()) SetVec3(v, into);
  };
  set(c.beta_mean_rad * kRadToDeg, out->mutable_beta_mean_deg());
  set(c.beta_spread_rad * kRadToArcsec, out->mutable_beta_spread_arcsec());
  out->set_distance_sigma(c.distance_sigma);
  out->set_outside(c.outside);
  out->set_advice(c.advice);
  out->set_units_inlying(c.units_inlying);
  set(c.mounting_spread_rad * kRadToArcsec, out->mutable_mounting_spread_arcsec());
  set(c.delta_rad * kRadToArcsec, out->mutable_delta_arcsec());
  set(c.sigma_rad * kRadToArcsec, out->mutable_sigma_arcsec());
  out->set_p_value(c.p_value);
  constexpr const char* kAxes[3] = {"ψ", "ϑ", "γ"};
  out->set_axis(c.axis >= 0 && c.axis < 3 ? kAxes[c.axis] : "");
  out->set_min_units(c.min_units);
}

v1::Verdict::Value ToProto(Verdict verdict) {
  return static_cast<v1::Verdict::Value>(static_cast<int>(verdict));  // the same numbers (verdict.h)
}

void ToProto(const ModelCheckTest& t, v1::ModelCheckTest* out) {
  out->set_group(t.group);
  out->set_chi2(t.chi2);
  out->set_dof(t.dof);
  out->set_p_value(t.p_value);
  out->set_scale(t.scale);
  out->set_scale_upper(t.scale_upper);
  out->set_failed(t.failed);
  out->set_applied_scale(t.applied_scale);
  if (!IsResidualGroup(t.group)) {  // what pooling adds: the prior groups' sums
    out->set_sum_r(t.sum_r);
    out->set_sum_r2(t.sum_r2);
  }
}

ModelCheckTest FromProto(const v1::ModelCheckTest& t) {
  ModelCheckTest m;
  m.group = t.group();
  m.chi2 = t.chi2();
  m.dof = t.dof();
  m.p_value = t.p_value();
  m.scale = t.scale();
  m.scale_upper = t.scale_upper();
  m.failed = t.failed();
  m.applied_scale = t.applied_scale();
  m.sum_r = t.sum_r();
  m.sum_r2 = t.sum_r2();
  return m;
}

}  // namespace astrocal::adapter
