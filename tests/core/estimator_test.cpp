// SPEC §7: the residual's first-order form, recovery from β₀ = 0, P_β against Monte Carlo, failures.
#include "astrocal/core/estimator.h"

#include <gtest/gtest.h>

#include <random>

#include "astrocal/core/so3.h"

namespace astrocal {
namespace {

using so3::kDegToRad;

std::vector<Increment> NoiselessIncrements(const Matrix3d& C, std::mt19937_64& rng, int count = 12) {
  std::normal_distribution<double> n01(0, 1);
  std::vector<Increment> out;
  const Vector3d axes[3] = {Vector3d(0, 0, 1), Vector3d(1, 0, 0), Vector3d(0.1, 1, 0.2)};
  for (int i = 0; i < count; ++i) {
    Increment inc;
    const Vector3d axis = (axes[i % 3] + 0.05 * Vector3d(n01(rng), n01(rng), n01(rng))).normalized();
    inc.A_avu = so3::Exp(axis * (10.0 + (i % 12) * 0.4) * kDegToRad * (i % 2 ? -1 : 1));
    inc.A_imu = C * inc.A_avu * C.transpose();
    out.push_back(inc);
  }
  return out;
}

TEST(Residual, VanishesAtTruthAndHasTheFirstOrderFormOfSpec71) {
  const Matrix3d C = so3::EulerToMatrix(Vector3d(0.3, 0.1, -0.2));
  const Matrix3d A_avu = so3::Exp(Vector3d(0.1, 0.2, -0.05));
  const Matrix3d A_imu = C * A_avu * C.transpose();
  EXPECT_LT(IncrementResidual(A_imu, A_avu, C).norm(), 1e-16);
  // f ≈ C ε_avu − ε_imu for Â_avu = A_avu Exp(ε_avu), Â_imu = A_imu Exp(ε_imu).
  const Vector3d e_avu(2e-6, -1e-6, 3e-6), e_imu(-1e-6, 4e-6, 1e-6);
  const Vector3d f = IncrementResidual(A_imu * so3::Exp(e_imu), A_avu * so3::Exp(e_avu), C);
  EXPECT_LT((f - (C * e_avu - e_imu)).norm(), 1e-10);
}

TEST(PaperEstimator, RecoversBetaFromZeroToOneNanoradianForAnglesUpToThirtyDegrees) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-30.0, 30.0);
  std::vector<Vector3d> betas = {Vector3d(30, -30, 30) * kDegToRad, Vector3d(-30, 30, -30) * kDegToRad};
  for (int i = 0; i < 6; ++i) betas.push_back(Vector3d(u(rng), u(rng), u(rng)) * kDegToRad);
  for (const Vector3d& beta : betas) {
    const auto inc = NoiselessIncrements(so3::EulerToMatrix(beta), rng);
    const auto est = EstimatePaper(inc, {});
    ASSERT_TRUE(est.ok()) << est.status().ToString();
    EXPECT_LT(BetaErrorRad(est->C_vf_to_mf, beta).cwiseAbs().maxCoeff(), 1e-9) << beta.transpose();
    EXPECT_EQ(est->summary.termination, Termination::kConverged);
    EXPECT_EQ(est->summary.cost_per_iteration.size(), static_cast<size_t>(est->summary.iterations) + 1);
    EXPECT_LT(est->summary.cost_per_iteration.back(), 1e-20);
  }
}

TEST(PaperEstimator, CovarianceMatchesMonteCarloOfWhiteResiduals) {
  // With white errors of σ per axis on every increment, §7.3 is σ²(HᵀH)⁻¹ in expectation; check the
  // spread of β̂ over repeated sessions against the mean reported P_β. §7.3 divides by N − 1 with no
  // correction for the 3 fitted angles, so with few increments it is optimistic (12 increments: by ≈ 16 %
  // on one axis); 72, as in the paper's session, make that bias small.
  std::mt19937_64 rng(21);
  std::normal_distribution<double> n01(0, 1);
  const Vector3d beta(0.4, -0.1, 0.25);
  const Matrix3d C = so3::EulerToMatrix(beta);
  const auto clean = NoiselessIncrements(C, rng, 72);
  const double sigma = 5e-6;
  const int runs = 1500;
  Matrix3d sum = Matrix3d::Zero(), P_mean = Matrix3d::Zero();
  for (int run = 0; run < runs; ++run) {
    auto inc = clean;
    for (auto& n : inc) n.A_imu = n.A_imu * so3::Exp(sigma * Vector3d(n01(rng), n01(rng), n01(rng)));
    const auto est = EstimatePaper(inc, {});
    ASSERT_TRUE(est.ok());
    const Vector3d d = BetaErrorRad(est->C_vf_to_mf, beta);
    sum += d * d.transpose();
    P_mean += est->P_beta_rad2 / runs;
  }
  const Matrix3d sample = sum / runs;
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(sample(i, i) / P_mean(i, i), 1.0, 0.1) << i;
}

TEST(PaperEstimator, NonConvergenceIsAnErrorNotAResult) {
  std::mt19937_64 rng(5);
  const auto inc = NoiselessIncrements(so3::EulerToMatrix(Vector3d(0.5, 0.4, -0.5)), rng);
  GaussNewtonOptions options;
  options.max_iterations = 2;
  options.tolerance_rad = 1e-15;
  const auto est = EstimatePaper(inc, options);
  EXPECT_EQ(est.status().code(), StatusCode::kNotConverged);
  EXPECT_NE(est.status().message().find("did not converge in 2"), std::string::npos);
}

TEST(PaperEstimator, SingleAxisIsRefusedAndTooFewIncrementsToo) {
  const Matrix3d C = so3::EulerToMatrix(Vector3d(0.1, 0.2, 0.3));
  std::vector<Increment> inc(5);
  for (auto& n : inc) {
    n.A_avu = so3::Exp(Vector3d(0, 0, 0.2));
    n.A_imu = C * n.A_avu * C.transpose();
  }
  const auto est = EstimatePaper(inc, {});
  EXPECT_FALSE(est.ok());
  EXPECT_EQ(EstimatePaper(std::span(inc).first(1), {}).status().code(), StatusCode::kInvalidArgument);
  GaussNewtonOptions bad;
  bad.step_rad = -1;
  EXPECT_EQ(EstimatePaper(inc, bad).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace astrocal
