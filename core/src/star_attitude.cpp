// SPEC §5.1–§5.4.
#include "astrocal/core/star_attitude.h"

#include <erfa.h>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <cmath>
#include <sstream>

#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"

namespace astrocal {

double StandardAtmosphereRefractiveIndex(double height_m) {
  constexpr double kSeaLevelRefractivity = 2.7784e-4;  // dry air, 15 °C, 101325 Pa, 550 nm (Edlén)
  const double T_ratio = (288.15 - 0.0065 * height_m) / 288.15;
  const double density_ratio = std::pow(T_ratio, 4.25588);
  return 1.0 + kSeaLevelRefractivity * density_ratio;
}

Vector3d RemoveRefraction(const Vector3d& b, const Vector3d& u, double n) {
  const double cos_z = u.dot(b);
  if (cos_z <= 0.0) return b;
  const double root = 1.0 - n * n * (1.0 - cos_z * cos_z);  // cos² of the true zenith distance
  if (root <= 0.0) return b;
  return (n * b + (std::sqrt(root) - n * cos_z) * u).normalized();
}

Vector3d UpInGcrs(const Site& site, const UtcInstant& t0, double t_s) {
  double utc1 = 0.0, utc2 = 0.0;
  eraDtf2d("UTC", t0.year, t0.month, t0.day, t0.hour, t0.minute, t0.second, &utc1, &utc2);
  utc2 += t_s / 86400.0;  // seconds per day (a leap second inside a session is ignored)
  double tai1 = 0.0, tai2 = 0.0, tt1 = 0.0, tt2 = 0.0;
  eraUtctai(utc1, utc2, &tai1, &tai2);
  eraTaitt(tai1, tai2, &tt1, &tt2);
  double rc2t[3][3];
  eraC2t06a(tt1, tt2, utc1, utc2, 0.0, 0.0, rc2t);  // r_itrs = rc2t · r_gcrs; UT1 taken = UTC
  Matrix3d C_gcrs_to_itrs;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) C_gcrs_to_itrs(i, j) = rc2t[i][j];
  const double cl = std::cos(site.latitude_rad);
  const Vector3d up_itrs(cl * std::cos(site.longitude_rad), cl * std::sin(site.longitude_rad),
                         std::sin(site.latitude_rad));
  return C_gcrs_to_itrs.transpose() * up_itrs;
}

Result<Matrix3d> SolveWahba(std::span<const Vector3d> b, std::span<const Vector3d> r,
                            std::span<const double> w) {
  if (b.size() < 2)
    return InvalidArgument("Wahba's problem needs at least 2 stars, got " + std::to_string(b.size()));
  double max_cross = 0.0;
  for (size_t j = 1; j < b.size(); ++j) max_cross = std::max(max_cross, b[j].cross(b[0]).norm());
  if (max_cross < 1e-9) return InvalidArgument("all stars are parallel: the attitude is not determined");
  Matrix3d B = Matrix3d::Zero();
  for (size_t j = 0; j < b.size(); ++j) B += w[j] * r[j] * b[j].transpose();
  Eigen::JacobiSVD<Matrix3d> svd(B, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Matrix3d& U = svd.matrixU();
  const Matrix3d& V = svd.matrixV();
  Matrix3d D = Matrix3d::Identity();
  D(2, 2) = U.determinant() * V.determinant();
  return Matrix3d(U * D * V.transpose());
}

const char* VerticalSourceName(VerticalSource source) {
  switch (source) {
    case VerticalSource::kNone:
      return "none";
    case VerticalSource::kEnuAngles:
      return "enu_deg";
    case VerticalSource::kEarthOrientation:
      return "earth_orientation";
  }
  return "unknown";
}

StarUnit::StarUnit(const DeviceDescription& device, const StarUnitOptions& options)
    : device_(device), options_(options) {
  for (const CameraSpec& cam : device.cameras) C_cf_to_vf_.push_back(so3::EulerToMatrix(cam.alpha_rad));
  refractive_index_ =
      device.site.refractive_index.value_or(StandardAtmosphereRefractiveIndex(device.site.height_m));
}

StarUnit::CovarianceParts StarUnit::AttitudeCovarianceParts(std::span<const Vector3d> b,
                                                            std::span<const int> cam,
                                                            std::span<const double> sigma,
                                                            std::span<const double> w) const {
  const size_t num_cameras = C_cf_to_vf_.size();
  std::vector<Matrix3d> W(num_cameras, Matrix3d::Zero());
  Matrix3d noise = Matrix3d::Zero();
  for (size_t j = 0; j < b.size(); ++j) {
    const Matrix3d projector = Matrix3d::Identity() - b[j] * b[j].transpose();
    W[cam[j]] += w[j] * projector;
    noise += (w[j] * w[j] * sigma[j] * sigma[j]) * projector;
  }
  Matrix3d F = Matrix3d::Zero();
  for (size_t i = 0; i < num_cameras; ++i) F += W[i];
  const Matrix3d K = F.ldlt().solve(Matrix3d::Identity());
  CovarianceParts parts;
  parts.P_white = Symmetrized(K * noise * K);
  for (size_t i = 0; i < num_cameras; ++i) parts.D_camera.push_back(-K * W[i] * C_cf_to_vf_[i]);
  return parts;
}

Matrix3d StarUnit::AttitudeCovariance(std::span<const Vector3d> b, std::span<const int> cam,
                                      std::span<const double> sigma, std::span<const double> w) const {
  return CombinedCovariance(AttitudeCovarianceParts(b, cam, sigma, w));
}

Matrix3d StarUnit::CombinedCovariance(const CovarianceParts& parts) const {
  Matrix3d P = parts.P_white;
  for (size_t i = 0; i < parts.D_camera.size(); ++i)
    P += parts.D_camera[i] * device_.cameras[i].P_alpha_rad2 * parts.D_camera[i].transpose();
  return Symmetrized(P);
}

const char* StarWeightingName(StarWeighting w) {
  return w == StarWeighting::kEqual ? "equal" : "inverse_variance";
}

Result<EpochAttitude> StarUnit::Solve(const EpochMeasurement& epoch) const {
  const size_t m = epoch.stars.size();
  std::vector<Vector3d> b_vf(m), r(m);
  std::vector<double> weights(m), sigma(m);
  std::vector<int> cam(m);
  for (size_t j = 0; j < m; ++j) {
    const StarObservation& s = epoch.stars[j];
    b_vf[j] = C_cf_to_vf_[s.camera_index] * s.b_cf;  // §5.1
    r[j] = s.r_gcrs;
    sigma[j] = s.sigma_rad;
    weights[j] = options_.weighting == StarWeighting::kEqual ? 1.0 : 1.0 / (s.sigma_rad * s.sigma_rad);
    cam[j] = s.camera_index;
  }
  auto wahba = SolveWahba(b_vf, r, weights);
  if (!wahba.ok()) {
    std::ostringstream os;
    os << "epoch " << epoch.n << ": " << wahba.status().message();
    return InvalidArgument(os.str());
  }
  EpochAttitude out;
  out.n = epoch.n;
  out.t_s = epoch.t_s;
  out.stand_rad = epoch.stand_rad;
  out.star_count = static_cast<int>(m);

  if (options_.correct_refraction && refractive_index_ != 1.0) {
    Vector3d up_vf;
    if (epoch.enu_rad) {
      up_vf = so3::EnuAnglesToMatrix(*epoch.enu_rad).transpose() * Vector3d::UnitZ();
      out.vertical = VerticalSource::kEnuAngles;
    } else {
      // One iteration from the uncorrected solution is enough (§5.2): refraction is ≈ 1′.
      up_vf = wahba.value().transpose() * UpInGcrs(device_.site, device_.t0_utc, epoch.t_s);
      out.vertical = VerticalSource::kEarthOrientation;
    }
    for (size_t j = 0; j < m; ++j) {
      const Vector3d corrected = RemoveRefraction(b_vf[j], up_vf, refractive_index_);
      out.max_refraction_rad = std::max(out.max_refraction_rad, corrected.cross(b_vf[j]).norm());
      b_vf[j] = corrected;
    }
    wahba = SolveWahba(b_vf, r, weights);
    if (!wahba.ok())
      return InvalidArgument("epoch " + std::to_string(epoch.n) + ": " + wahba.status().message());
  }
  out.C_vf_to_gcrs = wahba.value();
  CovarianceParts parts = AttitudeCovarianceParts(b_vf, cam, sigma, weights);
  out.P_avu_rad2 = CombinedCovariance(parts);
  out.P_avu_white_rad2 = parts.P_white;
  out.D_camera = std::move(parts.D_camera);
  out.W_camera.assign(C_cf_to_vf_.size(), Matrix3d::Zero());
  out.g_camera.assign(C_cf_to_vf_.size(), Vector3d::Zero());
  for (size_t j = 0; j < m; ++j) {
    const double w = 1.0 / (sigma[j] * sigma[j]);
    const Vector3d v = out.C_vf_to_gcrs.transpose() * r[j];
    out.W_camera[cam[j]] += w * (Matrix3d::Identity() - b_vf[j] * b_vf[j].transpose());
    out.g_camera[cam[j]] += w * v.cross(b_vf[j]);
  }
  return out;
}

}  // namespace astrocal
