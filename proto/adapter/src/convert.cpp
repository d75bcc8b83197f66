#include "astrocal/adapter/convert.h"

#include <cmath>

#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/utc.h"

namespace astrocal::adapter {

using so3::kArcsecToRad;
using so3::kDegToRad;
using so3::kRadToArcsec;
using so3::kRadToDeg;

namespace {

template <typename Repeated>
Status Vec3(const Repeated& values, const std::string& field, Vector3d* out) {
  if (values.size() != 3)
    return InvalidArgument(field + " must have 3 numbers, got " + std::to_string(values.size()));
  for (int i = 0; i < 3; ++i) (*out)[i] = values[i];
  if (!out->allFinite()) return InvalidArgument(field + " is not finite");
  return Status::Ok();
}

template <typename Repeated>
void SetVec3(const Vector3d& v, Repeated* out) {
  out->Clear();
  for (int i = 0; i < 3; ++i) out->Add(v[i]);
}

bool Finite(double x) {
  return std::isfinite(x);
}

}  // namespace

Result<DeviceDescription> FromProto(const v1::SessionHeader& h) {
  DeviceDescription d;
  d.serial = h.serial();
  auto t0 = ParseUtc(h.t0_utc());
  if (!t0.ok()) return InvalidArgument("header.t0_utc: " + t0.status().message());
  d.t0_utc = *t0;
  if (!h.has_site()) return InvalidArgument("header.site is missing");
  if (!h.has_imu()) return InvalidArgument("header.imu is missing");
  const v1::Site& s = h.site();
  if (!Finite(s.latitude_rad()) || !Finite(s.longitude_rad()) || !Finite(s.height_m()))
    return InvalidArgument("header.site: a value is not finite");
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
      return InvalidArgument(where + ".alpha_cov_rad2 must have 9 numbers (3×3 row by row)");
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
                               std::to_string(ps.tilt_limits_rad_size()));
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
    if (Status s = Vec3(pe.enu_rad(), at + ".enu_rad", &enu); !s.ok()) return s;
    e.enu_rad = enu;
  }
  if (pe.stand_rad_size() != 0) {
    if (pe.stand_rad_size() != 2)
      return InvalidArgument(at + ".stand_rad must have 2 numbers [azimuth, tilt], got " +
                             std::to_string(pe.stand_rad_size()));
    e.stand_rad = Eigen::Vector2d(pe.stand_rad(0), pe.stand_rad(1));
  }
  for (int j = 0; j < pe.stars_size(); ++j) {
    const v1::Star& ps = pe.stars(j);
    const std::string sw = at + ".stars[" + std::to_string(j) + "]";
    StarObservation s;
    s.camera_index = -1;
    for (size_t c = 0; c < d.cameras.size(); ++c)
      if (d.cameras[c].id == ps.camera()) s.camera_index = static_cast<int>(c);
    if (s.camera_index < 0)
      return InvalidArgument(sw + ".camera: " + std::to_string(ps.camera()) +
                             " is not a camera of the header");
    if (Status st = Vec3(ps.b(), sw + ".b", &s.b_cf); !st.ok()) return st;
    if (Status st = Vec3(ps.r(), sw + ".r", &s.r_gcrs); !st.ok()) return st;
    s.sigma_rad = ps.has_sigma_rad() ? ps.sigma_rad() : d.cameras[s.camera_index].sigma_star_rad;
    s.hip = ps.hip();
    e.stars.push_back(s);
  }
  if (Status st = ValidateEpoch(d, e); !st.ok()) return InvalidArgument(where + ": " + st.message());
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
                           " numbers: it must hold 3 per sample");
  if (b.first_k < 0) return InvalidArgument("imu.first_k must not be negative");
  if (b.first_k > (int64_t{1} << 50))
    return InvalidArgument("imu.first_k is too large to be a sample index (above 2^50)");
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
  out->set_min_eigenvalue(c.min_eigenvalue);
  out->set_min_eigenvalue_ratio(c.min_eigenvalue_ratio);
  SetVec3(c.eigenvalues, out->mutable_eigenvalues());
  SetVec3(c.worst_axis_mf, out->mutable_worst_axis_mf());
  SetVec3(c.worst_axis_vf, out->mutable_worst_axis_vf());
  out->clear_bundles();
  for (const AxisBundle& b : c.bundles) {
    v1::AxisBundle* pb = out->add_bundles();
    SetVec3(b.axis_vf, pb->mutable_axis_vf());
    SetVec3(b.axis_mf, pb->mutable_axis_mf());
    pb->set_increments(b.increments);
    pb->set_total_angle_deg(b.total_angle_rad * kRadToDeg);
  }
  out->set_advice(c.advice);
  out->clear_predicted_sigma_vf_arcsec();
  if (c.rank_holds)
    SetVec3(c.predicted_sigma_vf_rad * kRadToArcsec, out->mutable_predicted_sigma_vf_arcsec());
}

v1::Calibration ToProto(const Calibration& cal) {
  v1::Calibration c;
  const BetaEstimate& e = cal.estimate;
  const auto add3 = [](const Vector3d& v, google::protobuf::RepeatedField<double>* out) {
    for (int i = 0; i < 3; ++i) out->Add(v[i]);
  };
  const auto add9 = [](const Matrix3d& m, google::protobuf::RepeatedField<double>* out) {
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k) out->Add(m(r, k));
  };
  c.set_estimator(e.estimator);
  add3(e.beta_rad * kRadToDeg, c.mutable_beta_deg());
  add3(SigmaOf(e.P_beta_rad2) * kRadToArcsec, c.mutable_sigma_beta_arcsec());
  add9(e.P_beta_rad2, c.mutable_p_beta_rad2());
  add9(cal.P_clb_rad2, c.mutable_p_clb_rad2());
  add3(SigmaOf(e.P_beta_total_rad2) * kRadToArcsec, c.mutable_sigma_beta_total_arcsec());
  add9(e.P_beta_total_rad2, c.mutable_p_beta_total_rad2());
  if (cal.paper) {
    add3(cal.paper->beta_rad * kRadToDeg, c.mutable_paper_beta_deg());
    add3(SigmaOf(cal.paper->P_beta_total_rad2) * kRadToArcsec, c.mutable_paper_sigma_beta_total_arcsec());
  }
  if (e.model_check) {
    const ModelCheck& m = *e.model_check;
    v1::ModelCheck* out = c.mutable_model_check();
    out->set_consistent(m.consistent);
    out->set_level(m.level);
    out->set_advice(m.advice);
    out->set_widened(m.widened);
    add3(SigmaOf(m.declared_P_beta_total_rad2) * kRadToArcsec,
         out->mutable_sigma_beta_total_declared_arcsec());
    for (const ModelCheckTest& t : m.tests) ToProto(t, out->add_tests());
    out->set_imu_type(m.imu_type);
    out->set_type_sessions(m.type_sessions);
    for (const ModelCheckTest& t : m.type_tests) ToProto(t, out->add_type_tests());
  }
  c.set_verdict(ToProto(cal.verdict.verdict));
  c.set_verdict_reason(cal.verdict.reason);
  add3(cal.acceptance.sigma_total_rad * kRadToArcsec, c.mutable_acceptance()->mutable_sigma_total_arcsec());
  c.mutable_acceptance()->set_allow_widened(cal.acceptance.allow_widened);
  return c;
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
  out->set_sum_r(t.sum_r);
  out->set_sum_r2(t.sum_r2);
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
