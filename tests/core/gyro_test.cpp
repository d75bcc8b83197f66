// SPEC §3 and §4: Q_k by hand, the rate model, the increment against an exact rotation, E_k against
// Monte Carlo of the same error model, and gaps.
#include "astrocal/core/gyro.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <random>

#include "astrocal/core/so3.h"
#include "synthetic_session.h"

namespace astrocal {
namespace {

using so3::kArcsecToRad;

TEST(GyroModel, SampleVarianceByHand) {
  ImuSpec imu;
  imu.period_s = 0.01;
  imu.sigma_misalignment_rad = 2e-5;
  imu.sigma_scale_factor = 3e-5;
  imu.arw_rad_per_sqrt_s = 1e-6;
  imu.sigma_bias_rad_per_s = 4e-7;
  const Vector3d rho(1e-3, -2e-3, 0.5e-3);
  const double white = (4e-7 * 0.01) * (4e-7 * 0.01) + 1e-12 * 0.01;
  const double sk2 = 9e-10, sp2 = 4e-10;
  const Vector3d expected(sk2 * 1e-6 + sp2 * (4e-6 + 0.25e-6) + white,
                          sk2 * 4e-6 + sp2 * (1e-6 + 0.25e-6) + white,
                          sk2 * 0.25e-6 + sp2 * (1e-6 + 4e-6) + white);
  EXPECT_LT((GyroSampleVarianceDiagonal(imu, rho) - expected).norm(), 1e-24);
}

TEST(GyroModel, RateModelEndsAndConingTerm) {
  const Vector3d rp(1e-3, 2e-4, -3e-4), r(1.2e-3, -1e-4, 2e-4);
  EXPECT_EQ(RateModelRotationVector(rp, r, 0.0), Vector3d::Zero());
  EXPECT_LT((RateModelRotationVector(rp, r, 1.0) - (r + rp.cross(r) / 12.0)).norm(), 1e-18);
  // With a constant rate (ρ_(k−1) = ρ_k) the rotation vector grows linearly.
  EXPECT_LT((RateModelRotationVector(r, r, 0.3) - 0.3 * r).norm(), 1e-18);
}

// Runs the integrator over the samples of a synthetic station between two epochs.
std::vector<ImuInterval> Integrate(const testing::SyntheticStation& station, const ImuSpec& imu,
                                   const std::vector<double>& epochs, double t_end) {
  GyroIntegrator integrator(imu);
  std::vector<ImuInterval> closed;
  size_t next = 0;
  for (int64_t k = 0; imu.SampleTime(k) <= t_end; ++k) {
    const double t = imu.SampleTime(k);
    while (next < epochs.size() && epochs[next] < t)
      EXPECT_TRUE(integrator.AddEpochTime(epochs[next++]).ok());
    const Vector3d rho = station.IntegratedRate(t - imu.period_s, t);
    EXPECT_TRUE(integrator.AddSamples(k, &rho, 1, &closed).ok());
  }
  return closed;
}

TEST(GyroIntegrator, MatchesExactRotationOverThirtySecondsWithFifteenDegreeTurn) {
  testing::SyntheticOptions o;
  o.turns = {{10.0, 10.0, Vector3d(0.3, -0.4, 0.866).normalized(), 15.0 * so3::kDegToRad}};
  const testing::SyntheticStation station(o);
  ImuSpec imu;
  imu.period_s = 0.005;
  imu.t_imu0_s = 0.0023;
  const double ta = 3.14159, tb = ta + 30.0;
  const auto closed = Integrate(station, imu, {ta, tb}, tb + 1.0);
  ASSERT_EQ(closed.size(), 1u);
  ASSERT_TRUE(closed[0].usable);
  const Matrix3d A_true = station.C_mf_to_gcrs(ta).transpose() * station.C_mf_to_gcrs(tb);
  EXPECT_NEAR(so3::RotationAngle(A_true), 15.0 * so3::kDegToRad, 0.01);  // the turn plus Earth rotation
  EXPECT_LE(so3::AngleBetween(closed[0].A_imu, A_true), 1e-9);
  std::printf("increment error over 30 s with a 15 deg turn: %.3g rad\n",
              so3::AngleBetween(closed[0].A_imu, A_true));
  // i0 and K of §4.2: t_I(i0) ≤ t_a < t_I(i0+1), t_I(K−1) ≤ t_b < t_I(K).
  EXPECT_LE(imu.SampleTime(closed[0].first_sample), ta);
  EXPECT_GT(imu.SampleTime(closed[0].first_sample + 1), ta);
  EXPECT_LE(imu.SampleTime(closed[0].last_sample - 1), tb);
  EXPECT_GT(imu.SampleTime(closed[0].last_sample), tb);
}

TEST(GyroIntegrator, EpochsInsideOneSampleAndOnASampleTime) {
  testing::SyntheticOptions o;
  o.turns = {{0.0, 4.0, Vector3d::UnitX(), 0.2}};
  const testing::SyntheticStation station(o);
  ImuSpec imu;
  imu.period_s = 0.005;
  imu.t_imu0_s = 0.0;
  // 1.0011 and 1.0032 share one sample interval; 1.2 lies exactly on sample k = 240.
  const std::vector<double> epochs = {1.0011, 1.0032, 1.2, 1.5};
  const auto closed = Integrate(station, imu, epochs, 2.0);
  ASSERT_EQ(closed.size(), 3u);
  for (size_t i = 0; i < closed.size(); ++i) {
    const Matrix3d A_true = station.C_mf_to_gcrs(epochs[i]).transpose() * station.C_mf_to_gcrs(epochs[i + 1]);
    // Mid-turn the rate is not linear; the rate model of §4.1 then errs by ≈ ω̈T³/12 at each fractional end
    // (here ω̈ ≈ 0.05 rad/s³, so a few 1e-10 rad).
    EXPECT_LE(so3::AngleBetween(closed[i].A_imu, A_true), 1e-9) << i;
  }
}

TEST(GyroIntegrator, CovarianceEqualsTheRecursionOfSpec43) {
  // The integrator accumulates in the frame of the first step; here the recursion exactly as SPEC §4.3 writes
  // it: E_(i0) = 0, E_k = Δ_kᵀ E_(k−1) Δ_k + Q_k.
  testing::SyntheticOptions o;
  o.turns = {{0.0, 2.0, Vector3d(1, 2, 3).normalized(), 0.5}};
  const testing::SyntheticStation station(o);
  ImuSpec imu;
  imu.period_s = 0.005;
  imu.t_imu0_s = 0.0;
  imu.sigma_misalignment_rad = 1e-4;
  imu.sigma_scale_factor = 5e-4;
  imu.arw_rad_per_sqrt_s = 1e-5;
  const double ta = 0.0025;  // mid-sample; i0 = 0
  GyroIntegrator integrator(imu);
  ASSERT_TRUE(integrator.AddEpochTime(ta).ok());
  ASSERT_TRUE(integrator.AddEpochTime(2.0025).ok());
  std::vector<ImuInterval> closed;
  Matrix3d E = Matrix3d::Zero();
  Vector3d rho_prev;
  for (int64_t k = 0; k <= 401; ++k) {
    const double t = imu.SampleTime(k);
    const Vector3d rho = station.IntegratedRate(t - imu.period_s, t);
    ASSERT_TRUE(integrator.AddSamples(k, &rho, 1, &closed).ok());
    if (k >= 1) {
      const Matrix3d Delta = so3::Exp(RateModelRotationVector(rho_prev, rho, 1.0));
      E = Delta.transpose() * E * Delta;
      E.diagonal() += GyroSampleVarianceDiagonal(imu, rho);
    }
    rho_prev = rho;
  }
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_LT((closed[0].E_imu_rad2 - E).norm(), 1e-9 * E.norm());
}

TEST(GyroModel, ConstantsIndexingRoundTrips) {
  Matrix3d M;
  M << 1, 2, 3, 4, 5, 6, 7, 8, 9;
  const GyroConstants m = GyroConstantsFrom(M, Vector3d(10, 11, 12));
  // φ_xy, φ_xz, φ_yx, φ_yz, φ_zx, φ_zy, k_x, k_y, k_z, b_x, b_y, b_z
  GyroConstants expected;
  expected << 2, 3, 4, 6, 7, 8, 1, 5, 9, 10, 11, 12;
  EXPECT_EQ(m, expected);
  EXPECT_EQ(GyroMatrixFromConstants(m), M);
  EXPECT_EQ(GyroBiasFromConstants(m), Vector3d(10, 11, 12));
}

// SPEC §13: the sensitivity S carried through the integration against the increment actually formed from
// samples with the constants applied, ε = Log(A_trueᵀ Â) (the §1 error convention Â = A·exp([ε×])).
TEST(GyroIntegrator, SensitivityToTheConstantsMatchesPerturbedSamples) {
  testing::SyntheticOptions o;
  o.turns = {{10.0, 10.0, Vector3d(0.3, -0.4, 0.866).normalized(), 15.0 * so3::kDegToRad}};
  const testing::SyntheticStation station(o);
  ImuSpec imu;
  imu.period_s = 0.005;
  imu.t_imu0_s = 0.0023;
  const double ta = 3.14159, tb = ta + 30.0;
  const auto integrate = [&](const GyroConstants& m) {
    const Matrix3d M = GyroMatrixFromConstants(m);
    const Vector3d bias_per_sample = GyroBiasFromConstants(m) * imu.period_s;
    GyroIntegrator integrator(imu);
    std::vector<ImuInterval> closed;
    std::vector<double> epochs = {ta, tb};
    size_t next = 0;
    for (int64_t k = 0; imu.SampleTime(k) <= tb + 1.0; ++k) {
      const double t = imu.SampleTime(k);
      while (next < epochs.size() && epochs[next] < t)
        EXPECT_TRUE(integrator.AddEpochTime(epochs[next++]).ok());
      const Vector3d rho_true = station.IntegratedRate(t - imu.period_s, t);
      const Vector3d rho = rho_true + M * rho_true + bias_per_sample;
      EXPECT_TRUE(integrator.AddSamples(k, &rho, 1, &closed).ok());
    }
    EXPECT_EQ(closed.size(), 1u);
    return closed.at(0);
  };
  const ImuInterval exact = integrate(GyroConstants::Zero());
  // A bias of 1 rad/s turns the increment by ≈ the interval's 30 s about each axis.
  EXPECT_NEAR(exact.S_imu.rightCols<3>().norm(), 30.0 * std::sqrt(3.0), 0.5);
  for (int c = 0; c < kGyroConstants; ++c) {
    GyroConstants m = GyroConstants::Zero();
    m[c] = c < 9 ? 2e-5 : 1e-6;  // 4″ of misalignment or scale, 0.2 °/h of bias
    const ImuInterval perturbed = integrate(m);
    const Vector3d eps = so3::Log(exact.A_imu.transpose() * perturbed.A_imu);
    const Vector3d predicted = perturbed.S_imu * m;
    // The fractional sample at each end is neglected (as §4.3 does for E): ≤ 1 sample of 6000, and the
    // substitution ρ̄ ≈ ρ is second order.
    EXPECT_LT((eps - predicted).norm(), 5e-4 * eps.norm() + 1e-12) << "constant " << c;
    EXPECT_GT(eps.norm(), 1e-10) << "constant " << c;
  }
  // The white part: ARW only, σ_wG² T per sample.
  ImuSpec noisy = imu;
  noisy.arw_rad_per_sqrt_s = 2e-6;
  GyroIntegrator integrator(noisy);
  std::vector<ImuInterval> closed;
  ASSERT_TRUE(integrator.AddEpochTime(ta).ok());
  ASSERT_TRUE(integrator.AddEpochTime(tb).ok());
  for (int64_t k = 0; noisy.SampleTime(k) <= tb + 1.0; ++k) {
    const Vector3d rho = station.IntegratedRate(noisy.SampleTime(k) - noisy.period_s, noisy.SampleTime(k));
    ASSERT_TRUE(integrator.AddSamples(k, &rho, 1, &closed).ok());
  }
  ASSERT_EQ(closed.size(), 1u);
  const double samples = static_cast<double>(closed[0].last_sample - closed[0].first_sample);
  EXPECT_NEAR(closed[0].E_white_rad2(0, 0), 4e-12 * 0.005 * samples, 1e-20);
  EXPECT_NEAR(closed[0].E_white_rad2.trace(), closed[0].E_imu_rad2.trace(),
              1e-6 * closed[0].E_imu_rad2.trace());
}

TEST(GyroIntegrator, CovarianceMatchesMonteCarloOfTheSameModel) {
  // The recursion treats every term of (1) as independent per sample; sample them so and compare.
  testing::SyntheticOptions o;
  o.turns = {{0.0, 2.0, Vector3d(0.2, 1, 0.1).normalized(), 0.6}};
  const testing::SyntheticStation station(o);
  ImuSpec imu;
  imu.period_s = 0.005;
  imu.t_imu0_s = 0.001;
  imu.sigma_misalignment_rad = 2e-3;
  imu.sigma_scale_factor = 4e-3;
  imu.arw_rad_per_sqrt_s = 2e-5;
  imu.sigma_bias_rad_per_s = 1e-3;
  const double ta = 0.0031, tb = 2.0017;
  std::vector<Vector3d> truth;
  for (int64_t k = 0; imu.SampleTime(k) <= tb + 0.01; ++k)
    truth.push_back(station.IntegratedRate(imu.SampleTime(k) - imu.period_s, imu.SampleTime(k)));
  const Matrix3d A_true = station.C_mf_to_gcrs(ta).transpose() * station.C_mf_to_gcrs(tb);

  std::mt19937_64 rng(42);
  std::normal_distribution<double> n01(0.0, 1.0);
  const int runs = 3000;
  Matrix3d sum = Matrix3d::Zero();
  Matrix3d E_mean = Matrix3d::Zero();
  for (int run = 0; run < runs; ++run) {
    GyroIntegrator integrator(imu);
    ASSERT_TRUE(integrator.AddEpochTime(ta).ok());
    ASSERT_TRUE(integrator.AddEpochTime(tb).ok());
    std::vector<ImuInterval> closed;
    for (size_t k = 0; k < truth.size(); ++k) {
      Matrix3d M;
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
          M(i, j) = n01(rng) * (i == j ? imu.sigma_scale_factor : imu.sigma_misalignment_rad);
      const Vector3d b = imu.sigma_bias_rad_per_s * imu.period_s * Vector3d(n01(rng), n01(rng), n01(rng));
      const Vector3d w =
          imu.arw_rad_per_sqrt_s * std::sqrt(imu.period_s) * Vector3d(n01(rng), n01(rng), n01(rng));
      const Vector3d rho = truth[k] + M * truth[k] + b + w;
      ASSERT_TRUE(integrator.AddSamples(static_cast<int64_t>(k), &rho, 1, &closed).ok());
    }
    ASSERT_EQ(closed.size(), 1u);
    const Vector3d eps = so3::Log(A_true.transpose() * closed[0].A_imu);  // Â = A·Exp(ε)
    sum += eps * eps.transpose();
    E_mean += closed[0].E_imu_rad2 / runs;
  }
  const Matrix3d sample = sum / runs;
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(sample(i, i) / E_mean(i, i), 1.0, 0.1) << i;
  // Correlations agree too.
  for (int i = 0; i < 3; ++i)
    for (int j = i + 1; j < 3; ++j)
      EXPECT_NEAR(sample(i, j) / std::sqrt(sample(i, i) * sample(j, j)),
                  E_mean(i, j) / std::sqrt(E_mean(i, i) * E_mean(j, j)), 0.08);
}

TEST(GyroIntegrator, GapInsideAnIntervalRejectsItAndNamesTheSamples) {
  ImuSpec imu;
  imu.period_s = 0.01;
  GyroIntegrator integrator(imu);
  const Vector3d rho(1e-6, 0, 0);
  std::vector<Vector3d> block(100, rho);
  std::vector<ImuInterval> closed;
  ASSERT_TRUE(integrator.AddEpochTime(0.105).ok());
  ASSERT_TRUE(integrator.AddEpochTime(0.505).ok());
  ASSERT_TRUE(integrator.AddEpochTime(0.905).ok());
  ASSERT_TRUE(integrator.AddSamples(0, block.data(), 30, &closed).ok());   // k = 0..29
  ASSERT_TRUE(integrator.AddSamples(35, block.data(), 65, &closed).ok());  // k = 35..99: 30..34 missing
  ASSERT_EQ(closed.size(), 2u);
  EXPECT_FALSE(closed[0].usable);
  EXPECT_NE(closed[0].reason.find("k=30..34"), std::string::npos) << closed[0].reason;
  EXPECT_TRUE(closed[1].usable);  // 0.505 → 0.905 has every sample
  EXPECT_NEAR(so3::RotationAngle(closed[1].A_imu), 40 * 1e-6, 1e-12);
}

TEST(GyroIntegrator, EpochInsideAGapBreaksBothItsIntervals) {
  ImuSpec imu;
  imu.period_s = 0.01;
  GyroIntegrator integrator(imu);
  std::vector<Vector3d> block(100, Vector3d(0, 1e-6, 0));
  std::vector<ImuInterval> closed;
  for (double t : {0.105, 0.325, 0.705}) ASSERT_TRUE(integrator.AddEpochTime(t).ok());
  ASSERT_TRUE(integrator.AddSamples(0, block.data(), 30, &closed).ok());   // to k = 29 (0.29 s)
  ASSERT_TRUE(integrator.AddSamples(40, block.data(), 60, &closed).ok());  // 30..39 missing: 0.325 is inside
  ASSERT_EQ(closed.size(), 2u);
  EXPECT_FALSE(closed[0].usable);
  EXPECT_FALSE(closed[1].usable);
  EXPECT_NE(closed[1].reason.find("k=30..39"), std::string::npos);
}

TEST(GyroIntegrator, RefusesIndicesGoingBackAndLateEpochs) {
  ImuSpec imu;
  imu.period_s = 0.01;
  GyroIntegrator integrator(imu);
  std::vector<Vector3d> block(10, Vector3d::Zero());
  std::vector<ImuInterval> closed;
  ASSERT_TRUE(integrator.AddSamples(0, block.data(), 10, &closed).ok());
  const Status back = integrator.AddSamples(5, block.data(), 2, &closed);
  EXPECT_EQ(back.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(back.message().find("k=5"), std::string::npos);
  const Status late = integrator.AddEpochTime(0.05);  // sample k = 9 (0.09 s) is already consumed
  EXPECT_EQ(late.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(late.message().find("k=9"), std::string::npos) << late.message();
  ASSERT_TRUE(integrator.AddEpochTime(0.095).ok());
  EXPECT_EQ(integrator.AddEpochTime(0.095).code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace astrocal
