// SPEC §5: refraction by hand, Wahba against known rotations, P_avu against Monte Carlo of noisy Wahba with
// camera errors, and the vertical from ERFA against an independent sidereal-time formula.
#include "astrocal/core/star_attitude.h"

#include <gtest/gtest.h>

#include <random>

#include "astrocal/core/so3.h"

namespace astrocal {
namespace {

using so3::kArcsecToRad;
using so3::kDegToRad;

TEST(Refraction, SnellByHandAt45Degrees) {
  const double n = 1.000272;
  const Vector3d up = Vector3d::UnitZ();
  // Apparent zenith distance 45°.
  const Vector3d b(std::sqrt(0.5), 0.0, std::sqrt(0.5));
  const Vector3d vac = RemoveRefraction(b, up, n);
  const double z_true = std::acos(vac.dot(up));
  EXPECT_NEAR(std::sin(z_true), n * std::sin(45.0 * kDegToRad), 1e-15);
  EXPECT_NEAR(vac.norm(), 1.0, 1e-15);
  EXPECT_NEAR(vac.y(), 0.0, 1e-18);  // stays in the vertical plane
  // ≈ 56″ at 45° for n − 1 = 2.72e-4 (tan z · (n − 1) to first order).
  EXPECT_NEAR((z_true - 45.0 * kDegToRad) / kArcsecToRad, 2.72e-4 / kArcsecToRad, 0.1);
  // The zenith is not refracted; applying 1/n undoes it.
  EXPECT_LT((RemoveRefraction(up, up, n) - up).norm(), 1e-15);
  EXPECT_LT((RemoveRefraction(vac, up, 1.0 / n) - b).norm(), 1e-14);
}

TEST(Refraction, StandardAtmosphere) {
  EXPECT_NEAR(StandardAtmosphereRefractiveIndex(0.0) - 1.0, 2.7784e-4, 1e-9);
  // The golden sessions' header gives 1.000272 at 200 m.
  EXPECT_NEAR(StandardAtmosphereRefractiveIndex(200.0), 1.000272, 1e-6);
  EXPECT_LT(StandardAtmosphereRefractiveIndex(3000.0), StandardAtmosphereRefractiveIndex(200.0));
}

std::vector<Vector3d> RandomDirectionsNear(const Vector3d& axis, int count, double half_angle,
                                           std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0, 1);
  const Matrix3d frame = so3::Orthonormalize(
      (Matrix3d() << axis.unitOrthogonal(), axis.cross(axis.unitOrthogonal()), axis).finished());
  std::vector<Vector3d> out;
  for (int i = 0; i < count; ++i) {
    const double r = half_angle * std::sqrt(u(rng)), a = 2 * so3::kPi * u(rng);
    out.push_back(frame * Vector3d(std::sin(r) * std::cos(a), std::sin(r) * std::sin(a), std::cos(r)));
  }
  return out;
}

TEST(Wahba, RecoversAKnownRotationExactly) {
  std::mt19937_64 rng(3);
  const Matrix3d C = so3::EulerToMatrix(Vector3d(2.0, -0.7, 1.1));
  const auto b = RandomDirectionsNear(Vector3d::UnitZ(), 12, 0.08, rng);
  std::vector<Vector3d> r;
  for (const auto& v : b) r.push_back(C * v);
  const std::vector<double> w(b.size(), 1.0);
  const auto result = SolveWahba(b, r, w);
  ASSERT_TRUE(result.ok());
  EXPECT_LT(so3::AngleBetween(*result, C), 1e-13);
  // Two stars are enough.
  const auto two = SolveWahba(std::span(b).first(2), std::span(r).first(2), std::span(w).first(2));
  ASSERT_TRUE(two.ok());
  EXPECT_LT(so3::AngleBetween(*two, C), 1e-12);
}

TEST(Wahba, RefusesOneStarAndParallelStars) {
  const std::vector<Vector3d> one = {Vector3d::UnitZ()};
  const std::vector<double> w1 = {1.0};
  EXPECT_EQ(SolveWahba(one, one, w1).status().code(), StatusCode::kInvalidArgument);
  const std::vector<Vector3d> par = {Vector3d::UnitZ(), Vector3d::UnitZ()};
  const std::vector<double> w2 = {1.0, 1.0};
  const auto r = SolveWahba(par, par, w2);
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("parallel"), std::string::npos);
}

DeviceDescription ThreeCameraUnit(double sigma_alpha_arcsec) {
  DeviceDescription d;
  d.serial = "T";
  const Vector3d alphas[3] = {Vector3d::Zero(), Vector3d(3, 9, 0.5) * kDegToRad,
                              Vector3d(-2, 0.4, -9) * kDegToRad};
  for (int i = 0; i < 3; ++i) {
    CameraSpec c;
    c.id = i + 1;
    c.alpha_rad = alphas[i];
    c.P_alpha_rad2 = (i == 0 ? 0.0 : std::pow(sigma_alpha_arcsec * kArcsecToRad, 2)) * Matrix3d::Identity();
    c.sigma_star_rad = 2.0 * kArcsecToRad;
    d.cameras.push_back(c);
  }
  return d;
}

// P_avu of §5.4 against repeated noisy Wahba with fresh star noise and fresh camera errors δα each run.
void CheckCovarianceByMonteCarlo(StarWeighting weighting) {
  const DeviceDescription device = ThreeCameraUnit(1.5);
  StarUnitOptions options;
  options.correct_refraction = false;
  options.weighting = weighting;
  const StarUnit unit(device, options);
  std::mt19937_64 rng(11);
  std::normal_distribution<double> n01(0, 1);
  const Matrix3d C_vf_gcrs = so3::EulerToMatrix(Vector3d(0.4, 0.2, -1.0));
  EpochMeasurement truth;
  truth.n = 1;
  std::vector<double> sigmas;
  for (int i = 0; i < 3; ++i) {
    for (const Vector3d& b : RandomDirectionsNear(Vector3d::UnitZ(), 8 + 4 * i, 0.07, rng)) {
      StarObservation s;
      s.camera_index = i;
      s.b_cf = b;
      s.r_gcrs = C_vf_gcrs * unit.C_cf_to_vf(i) * b;
      s.sigma_rad = (1.5 + 2.0 * std::abs(n01(rng))) * kArcsecToRad;  // unequal σ per star
      truth.stars.push_back(s);
    }
  }
  const auto nominal = unit.Solve(truth);
  ASSERT_TRUE(nominal.ok());
  const int runs = 4000;
  Matrix3d sum = Matrix3d::Zero();
  for (int run = 0; run < runs; ++run) {
    EpochMeasurement noisy = truth;
    Vector3d dalpha[3];
    for (int i = 0; i < 3; ++i) {
      const Eigen::LLT<Matrix3d> llt(device.cameras[i].P_alpha_rad2 + 1e-30 * Matrix3d::Identity());
      dalpha[i] = llt.matrixL() * Vector3d(n01(rng), n01(rng), n01(rng));
    }
    for (StarObservation& s : noisy.stars) {
      // A misalignment δα of camera i (in CF_i) moves its vectors by δα × b (SPEC §5.4).
      s.b_cf = so3::Exp(dalpha[s.camera_index]) * s.b_cf;
      s.b_cf = so3::Exp(s.sigma_rad * Vector3d(n01(rng), n01(rng), n01(rng))) * s.b_cf;
    }
    const auto est = unit.Solve(noisy);
    ASSERT_TRUE(est.ok());
    const Vector3d theta = so3::Log(C_vf_gcrs.transpose() * est->C_vf_to_gcrs);  // Ĉ = C·Exp(θ)
    sum += theta * theta.transpose();
  }
  const Matrix3d sample = sum / runs;
  const Matrix3d& P = nominal->P_avu_rad2;
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(sample(i, i) / P(i, i), 1.0, 0.08) << "axis " << i;
  for (int i = 0; i < 3; ++i)
    for (int j = i + 1; j < 3; ++j)
      EXPECT_NEAR(sample(i, j) / std::sqrt(sample(i, i) * sample(j, j)),
                  P(i, j) / std::sqrt(P(i, i) * P(j, j)), 0.06);
}

TEST(StarAttitudeCovariance, MatchesMonteCarloWithInverseVarianceWeights) {
  CheckCovarianceByMonteCarlo(StarWeighting::kInverseVariance);
}

TEST(StarAttitudeCovariance, MatchesMonteCarloWithEqualWeights) {
  CheckCovarianceByMonteCarlo(StarWeighting::kEqual);
}

TEST(StarAttitudeCovariance, ReducesToTheFisherInverseWithoutCameraErrors) {
  const DeviceDescription device = ThreeCameraUnit(0.0);
  const StarUnit unit(device, {});
  const std::vector<Vector3d> b = {Vector3d(0.01, 0, 1).normalized(), Vector3d(0, 0.02, 1).normalized(),
                                   Vector3d(-0.03, 0.01, 1).normalized()};
  const std::vector<int> cam = {0, 0, 0};
  const std::vector<double> sigma = {1e-5, 2e-5, 3e-5}, w = {1e10, 0.25e10, 1e10 / 9};
  Matrix3d F = Matrix3d::Zero();
  for (int j = 0; j < 3; ++j) F += (Matrix3d::Identity() - b[j] * b[j].transpose()) / (sigma[j] * sigma[j]);
  const Matrix3d P = unit.AttitudeCovariance(b, cam, sigma, w);
  EXPECT_LT((P - F.inverse()).norm(), 1e-9 * F.inverse().norm());
}

TEST(EarthOrientation, UpVectorAgreesWithSiderealTime) {
  // Independent check of the ERFA call: the zenith's declination is close to the geodetic latitude and its
  // right ascension to the local mean sidereal time (GMST of the IAU 1982 series + longitude); precession
  // since J2000 and nutation keep them apart by under 0.5°.
  Site site{55.7 * kDegToRad, 37.6 * kDegToRad, 200.0, std::nullopt};
  const UtcInstant t0{2026, 2, 10, 19, 0, 0.0};
  for (double t_s : {0.0, 1800.0, 7200.0}) {
    const Vector3d up = UpInGcrs(site, t0, t_s);
    EXPECT_NEAR(up.norm(), 1.0, 1e-14);
    const double dec = std::asin(up.z()), ra = std::atan2(up.y(), up.x());
    // Days from J2000.0 (2000-01-01T12:00 UT) to 2026-02-10T19:00 UT: 9537.291667.
    const double d = 9537.2916666667 + t_s / 86400.0;
    const double gmst_deg = std::fmod(280.46061837 + 360.98564736629 * d, 360.0);
    double dra = std::remainder(ra - (gmst_deg * kDegToRad + site.longitude_rad), 2 * so3::kPi);
    EXPECT_LT(std::abs(dra) * std::cos(dec), 0.5 * kDegToRad) << t_s;
    // Geodetic latitude is ≈ 0.19° above the geocentric one; the zenith is the ellipsoid normal.
    EXPECT_NEAR(dec, site.latitude_rad, 0.5 * kDegToRad) << t_s;
  }
  // The zenith turns with the Earth about its pole (the CIP, not GCRS z): 15.041°/h, sidereal.
  const Vector3d a = UpInGcrs(site, t0, 0.0), b = UpInGcrs(site, t0, 3600.0), c = UpInGcrs(site, t0, 7200.0);
  const Vector3d pole = (a - b).cross(b - c).normalized();
  EXPECT_LT(std::acos(std::abs(pole.z())), 0.5 * kDegToRad);  // precession since J2000 is ≈ 0.15°
  const Vector3d pa = (a - a.dot(pole) * pole).normalized(), pb = (b - b.dot(pole) * pole).normalized();
  const double turn = std::atan2(pa.cross(pb).dot(pole), pa.dot(pb));
  EXPECT_NEAR(turn / kDegToRad, 15.0411, 0.0005);
}

}  // namespace
}  // namespace astrocal
