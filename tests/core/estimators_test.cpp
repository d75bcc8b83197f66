// SPEC §7.4 and §13: analytic Jacobians against numerical ones, the hand-eye start for any β, the
// estimators from it, and the §13 systematic budget against re-solving with perturbed inputs.
#include "astrocal/core/estimators.h"

#include <gtest/gtest.h>

#include <optional>
#include <random>

#include "astrocal/core/calibration.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/so3.h"
#include "synthetic_session.h"

namespace astrocal {
namespace {

using so3::kArcsecToRad;
using so3::kDegToRad;

Matrix3d RandomRotation(std::mt19937_64& rng, double scale_rad) {
  std::normal_distribution<double> n(0.0, scale_rad);
  return so3::Exp(Vector3d(n(rng), n(rng), n(rng)));
}

// Central differences of f(Exp([δ×])·X) at δ = 0, column by column.
template <typename F>
Matrix3d NumericalLeftJacobian(const F& f, const Matrix3d& X) {
  constexpr double h = 1e-6;
  Matrix3d J;
  for (int c = 0; c < 3; ++c) {
    const Vector3d d = h * Vector3d::Unit(c);
    J.col(c) = (f(so3::Exp(d) * X) - f(so3::Exp(-d) * X)) / (2 * h);
  }
  return J;
}

TEST(Jacobians, IncrementResidualAnalyticMatchesNumericalAwayFromTheSolution) {
  std::mt19937_64 rng(3);
  for (int trial = 0; trial < 20; ++trial) {
    const Matrix3d C = RandomRotation(rng, 1.0);
    const Matrix3d A_avu = RandomRotation(rng, 0.3);
    // A_imu near C A_avu Cᵀ but not equal: the Jacobian must hold away from the solution too.
    const Matrix3d A_imu = RandomRotation(rng, 0.01) * C * A_avu * C.transpose();
    const Matrix3d analytic = IncrementResidualJacobian(A_imu, A_avu, C);
    const Matrix3d numerical =
        NumericalLeftJacobian([&](const Matrix3d& Cp) { return IncrementResidual(A_imu, A_avu, Cp); }, C);
    EXPECT_LT((analytic - numerical).norm(), 1e-8) << trial;
    // At the solution it is H_n = A_imuᵀ − I of SPEC §6.
    const Matrix3d A_exact = C * A_avu * C.transpose();
    EXPECT_LT(
        (IncrementResidualJacobian(A_exact, A_avu, C) - (A_exact.transpose() - Matrix3d::Identity())).norm(),
        1e-12);
  }
}

TEST(Jacobians, BatchFactorsAnalyticMatchNumerical) {
  std::mt19937_64 rng(5);
  for (int trial = 0; trial < 20; ++trial) {
    const Matrix3d C = RandomRotation(rng, 1.0), X = RandomRotation(rng, 2.0);
    // Star attitude 20″–2° away from X·C.
    const Matrix3d C_star = X * C * RandomRotation(rng, trial < 10 ? 1e-4 : 0.03);
    const StarFactorJacobians f = StarFactor(X, C, C_star);
    EXPECT_LT((f.r - so3::Log((X * C).transpose() * C_star)).norm(), 1e-15);
    EXPECT_LT(
        (f.d_X - NumericalLeftJacobian([&](const Matrix3d& Xp) { return StarFactor(Xp, C, C_star).r; }, X))
            .norm(),
        1e-8);
    EXPECT_LT(
        (f.d_C - NumericalLeftJacobian([&](const Matrix3d& Cp) { return StarFactor(X, Cp, C_star).r; }, C))
            .norm(),
        1e-8);

    const Matrix3d X_a = RandomRotation(rng, 2.0);
    const Matrix3d A = RandomRotation(rng, 0.3);
    const Matrix3d X_b = X_a * A * RandomRotation(rng, trial < 10 ? 1e-5 : 0.02);
    Eigen::Matrix<double, 3, 12> S = Eigen::Matrix<double, 3, 12>::Random();
    Eigen::Matrix<double, 12, 1> m = 1e-6 * Eigen::Matrix<double, 12, 1>::Random();
    const GyroFactorJacobians g = GyroFactor(X_a, X_b, A, S, m);
    EXPECT_LT((g.r - (so3::Log(X_b.transpose() * X_a * A) - S * m)).norm(), 1e-15);
    EXPECT_LT((g.d_Xa -
               NumericalLeftJacobian([&](const Matrix3d& Xp) { return GyroFactor(Xp, X_b, A, S, m).r; }, X_a))
                  .norm(),
              1e-8);
    EXPECT_LT((g.d_Xb -
               NumericalLeftJacobian([&](const Matrix3d& Xp) { return GyroFactor(X_a, Xp, A, S, m).r; }, X_b))
                  .norm(),
              1e-8);
  }
}

TEST(So3, LeftJacobianInverseMatchesTheLogOfAProduct) {
  std::mt19937_64 rng(8);
  for (double scale : {1e-7, 1e-3, 0.5, 2.0}) {
    const Vector3d phi = so3::Log(RandomRotation(rng, scale));
    const Matrix3d numerical =
        NumericalLeftJacobian([&](const Matrix3d& R) { return so3::Log(R); }, so3::Exp(phi));
    EXPECT_LT((so3::LeftJacobianInverse(phi) - numerical).norm(), 1e-7) << scale;
  }
}

IncrementalCalibration Replay(const format::SessionFile& f) {
  auto cal = IncrementalCalibration::Create(f.device);
  EXPECT_TRUE(cal.ok()) << cal.status().message();
  EXPECT_TRUE(ReplaySession(f.epochs, f.imu, *cal).ok());
  return std::move(cal).value();
}

TEST(HandEye, AnyBetaConvergesNotOnlySmallOnes) {
  for (const Vector3d& beta_deg : {Vector3d(150, -60, 100), Vector3d(-170, 80, -175), Vector3d(90, 0, -90)}) {
    testing::SyntheticOptions o;
    o.beta_rad = beta_deg * kDegToRad;
    const auto session = testing::SyntheticStation(o).Generate();
    const IncrementalCalibration cal = Replay(session.file);
    const Result<Matrix3d> start = HandEyeRotation(cal.increments());
    ASSERT_TRUE(start.ok()) << start.status().message();
    EXPECT_LT(so3::AngleBetween(*start, session.C_vf_to_mf), 1e-9) << beta_deg.transpose();
    const SessionView view{&cal.device(), cal.epochs(), cal.increments()};
    for (EstimatorKind kind : {EstimatorKind::kWeighted, EstimatorKind::kRobust, EstimatorKind::kBatch}) {
      EstimatorOptions eo;
      eo.kind = kind;
      // A start 20° off the hand-eye solution: the manifold parameterisation has no Euler singularity.
      eo.start_C_vf_to_mf = so3::Exp(Vector3d(0.2, -0.25, 0.1)) * session.C_vf_to_mf;
      const Result<BetaEstimate> est = Estimate(view, eo);
      ASSERT_TRUE(est.ok()) << EstimatorKindName(kind) << ": " << est.status().message();
      EXPECT_LT(so3::AngleBetween(est->C_vf_to_mf, session.C_vf_to_mf), 1e-9)
          << EstimatorKindName(kind) << " " << beta_deg.transpose();
    }
  }
  // One axis only: the hand-eye equations do not fix C.
  testing::SyntheticOptions single;
  single.turns = {{50.0, 20.0, Vector3d::UnitZ(), 0.3}, {200.0, 20.0, Vector3d::UnitZ(), -0.3}};
  single.earth_rate_rad_per_s = 0.0;
  const IncrementalCalibration cal = Replay(testing::SyntheticStation(single).Generate().file);
  EXPECT_EQ(HandEyeRotation(cal.increments()).status().code(), StatusCode::kFailedPrecondition);
}

// §13 checked the way SPEC suggests: re-solve with each camera angle and each gyro constant perturbed by its
// σ, and compare Σ Δβ Δβᵀ with the analytic G P Gᵀ of the budget (noiseless data: the response is linear).
TEST(SystematicBudget, MatchesReSolvingWithPerturbedCameraAnglesAndGyroConstants) {
  testing::SyntheticOptions o;
  const auto session = testing::SyntheticStation(o).Generate();
  format::SessionFile file = session.file;
  const double sigma_alpha = 2.0 * kArcsecToRad;
  for (size_t i = 1; i < file.device.cameras.size(); ++i)
    file.device.cameras[i].P_alpha_rad2 = sigma_alpha * sigma_alpha * Matrix3d::Identity();
  const IncrementalCalibration base = Replay(file);
  EstimatorOptions paper;
  paper.kind = EstimatorKind::kPaper;
  const SessionView view{&base.device(), base.epochs(), base.increments()};
  const Result<BetaEstimate> est0 = Estimate(view, paper);
  ASSERT_TRUE(est0.ok());

  const auto beta_of = [&](const format::SessionFile& f) {
    const IncrementalCalibration cal = Replay(f);
    const SessionView v{&cal.device(), cal.epochs(), cal.increments()};
    const Result<BetaEstimate> e = Estimate(v, paper);
    EXPECT_TRUE(e.ok());
    return e.ok() ? e->beta_rad : Vector3d::Zero();
  };
  // Cameras: the header's α of camera i turned by σ about each axis of CF_i (SPEC §5.4's δα).
  Matrix3d sampled = Matrix3d::Zero();
  for (size_t i = 1; i < file.device.cameras.size(); ++i) {
    for (int axis = 0; axis < 3; ++axis) {
      format::SessionFile f = file;
      const Matrix3d C = so3::EulerToMatrix(f.device.cameras[i].alpha_rad);
      f.device.cameras[i].alpha_rad = so3::MatrixToEuler(C * so3::Exp(sigma_alpha * Vector3d::Unit(axis)));
      const Vector3d d = beta_of(f) - est0->beta_rad;
      sampled += d * d.transpose();
    }
  }
  EXPECT_LT((sampled - est0->P_beta_camera_rad2).norm(), 0.02 * est0->P_beta_camera_rad2.norm())
      << "\n"
      << sampled / (kArcsecToRad * kArcsecToRad) << "\n"
      << est0->P_beta_camera_rad2 / (kArcsecToRad * kArcsecToRad);
  // Gyro: each of the 12 constants at its σ applied to every sample (ρ + M ρ + b T).
  const GyroConstants variance = GyroConstantsVariance(file.device.imu);
  Matrix3d sampled_gyro = Matrix3d::Zero();
  for (int c = 0; c < kGyroConstants; ++c) {
    GyroConstants m = GyroConstants::Zero();
    m[c] = std::sqrt(variance[c]);
    const Matrix3d M = GyroMatrixFromConstants(m);
    const Vector3d b = GyroBiasFromConstants(m) * file.device.imu.period_s;
    format::SessionFile f = file;
    for (ImuBlock& block : f.imu)
      for (Vector3d& rho : block.rho_rad) rho += M * rho + b;
    const Vector3d d = beta_of(f) - est0->beta_rad;
    sampled_gyro += d * d.transpose();
  }
  EXPECT_LT((sampled_gyro - est0->P_beta_gyro_rad2).norm(), 0.03 * est0->P_beta_gyro_rad2.norm())
      << "\n"
      << sampled_gyro / (kArcsecToRad * kArcsecToRad) << "\n"
      << est0->P_beta_gyro_rad2 / (kArcsecToRad * kArcsecToRad);
  EXPECT_GT(est0->P_beta_gyro_rad2.trace(), 0.0);
  EXPECT_GT(est0->P_beta_camera_rad2.trace(), 0.0);
}

TEST(Estimators, PitchAtNinetyDegreesIsRefusedNotStoredWithInfiniteSigma) {
  testing::SyntheticOptions o;
  o.beta_rad = Vector3d(10, 90, 20) * kDegToRad;
  const auto session = testing::SyntheticStation(o).Generate();
  const IncrementalCalibration cal = Replay(session.file);
  const SessionView view{&cal.device(), cal.epochs(), cal.increments()};
  for (EstimatorKind kind : {EstimatorKind::kWeighted, EstimatorKind::kBatch}) {
    EstimatorOptions eo;
    eo.kind = kind;
    const Result<BetaEstimate> est = Estimate(view, eo);
    EXPECT_EQ(est.status().code(), StatusCode::kFailedPrecondition) << EstimatorKindName(kind);
    EXPECT_NE(est.status().message().find("singularity"), std::string::npos) << est.status().message();
  }
  // A pitch of 80° is fine.
  o.beta_rad = Vector3d(10, 80, 20) * kDegToRad;
  const IncrementalCalibration ok = Replay(testing::SyntheticStation(o).Generate().file);
  const Result<BetaEstimate> est =
      Estimate(SessionView{&ok.device(), ok.epochs(), ok.increments()}, EstimatorOptions{});
  ASSERT_TRUE(est.ok()) << est.status().message();
  EXPECT_TRUE(est->P_beta_total_rad2.allFinite());
}

TEST(Estimators, TheBatchGivesTheSameBitsEveryTimeWhateverTheHeap) {
  // A stored calibration must be reproducible from its packets: a crash campaign found P_β differing in the
  // 16th digit between a streamed session and its replay (ceres::Covariance orders columns by address).
  testing::SyntheticOptions o;
  o.star_sigma_rad = 2 * kArcsecToRad;
  o.gyro_white_rad = 1e-7;
  const auto session = testing::SyntheticStation(o).Generate();
  std::optional<BetaEstimate> first;
  std::vector<std::vector<double>> clutter;
  for (int run = 0; run < 6; ++run) {
    clutter.emplace_back(static_cast<size_t>(37 * run + 5), 1.0);  // the heap differs run to run
    auto cal = IncrementalCalibration::Create(session.file.device);
    ASSERT_TRUE(cal.ok());
    ASSERT_TRUE(ReplaySession(session.file.epochs, session.file.imu, *cal).ok());
    auto result = cal->Solve();
    ASSERT_TRUE(result.ok()) << result.status().message();
    ASSERT_EQ(result->estimate.estimator, "batch");
    if (!first) {
      first = result->estimate;
      continue;
    }
    for (int i = 0; i < 3; ++i) {
      EXPECT_EQ(result->estimate.beta_rad[i], first->beta_rad[i]) << run;
      for (int k = 0; k < 3; ++k) {
        EXPECT_EQ(result->estimate.P_beta_rad2(i, k), first->P_beta_rad2(i, k)) << run;
        EXPECT_EQ(result->estimate.P_beta_total_rad2(i, k), first->P_beta_total_rad2(i, k)) << run;
      }
    }
  }
}

TEST(Estimators, NamesRoundTripAndBadOptionsAreRefused) {
  for (EstimatorKind k :
       {EstimatorKind::kPaper, EstimatorKind::kWeighted, EstimatorKind::kRobust, EstimatorKind::kBatch})
    EXPECT_EQ(ParseEstimatorKind(EstimatorKindName(k)), k);
  EXPECT_FALSE(ParseEstimatorKind("magic").has_value());
  EstimatorOptions o;
  o.robust_scale = -1;
  EXPECT_EQ(o.Validate().code(), StatusCode::kInvalidArgument);
  const SessionView empty{};
  EXPECT_EQ(Estimate(empty, EstimatorOptions{}).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace astrocal
