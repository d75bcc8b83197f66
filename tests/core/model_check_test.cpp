// SPEC §15: the χ² tests of the model check against tables, a hand-computed case and the linear-Gaussian
// model drawn many times with known (right and inflated) prior variances.
#include "astrocal/core/model_check.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <random>

namespace astrocal {
namespace {

TEST(ModelCheck, ChiSquareDistributionMatchesTables) {
  EXPECT_NEAR(ChiSquareCdf(1.0, 3.841459), 0.95, 1e-6);
  EXPECT_NEAR(ChiSquareSurvival(2.0, 13.81551), 0.001, 1e-8);  // exp(−x/2) for k = 2
  EXPECT_NEAR(ChiSquareSurvival(10.0, 23.20925), 0.01, 1e-6);
  EXPECT_NEAR(ChiSquareQuantileExact(3.0, 0.99), 11.34487, 1e-4);
  EXPECT_NEAR(ChiSquareQuantileExact(100.0, 0.95), 124.3421, 1e-3);
  EXPECT_NEAR(ChiSquareQuantileExact(3.0, 0.10), 0.5843744, 1e-6);
  // Far in the tail the survival keeps its digits: k = 2 is exp(−x/2) exactly.
  EXPECT_NEAR(ChiSquareSurvival(2.0, 200.0) / std::exp(-100.0), 1.0, 1e-9);
}

TEST(ModelCheck, OneDirectionByHand) {
  // x ~ N(0, 4) declared, y = x + v, v ~ N(0, 1): posterior variance 1/(1/4 + 1) = 0.8, x̂ = 0.8·y; the prior
  // left r = 0.8/4 = 0.2, so T = (x̂/2)²/(1 − 0.2) = x̂²/3.2 ~ χ²(1); ŝ = (T − 0.2)/0.8.
  const double y = 3.0, xhat = 0.8 * y;
  ModelCheckInput::PriorGroup g{"g", Eigen::VectorXd::Constant(1, xhat), Eigen::MatrixXd::Constant(1, 1, 4.0),
                                Eigen::MatrixXd::Constant(1, 1, 0.8)};
  const ModelCheckTest t = TestPriorGroup(g, ModelCheckOptions{}, 0.01);
  EXPECT_EQ(t.dof, 1.0);
  EXPECT_NEAR(t.chi2, xhat * xhat / 3.2, 1e-12);
  EXPECT_NEAR(t.p_value, std::erfc(std::sqrt(t.chi2 / 2.0)), 1e-9);
  EXPECT_NEAR(t.scale, (t.chi2 - 0.2) / 0.8, 1e-12);
  // Upper bound at 90 %: with one direction c(s)·χ²₁ = T at χ²₁(0.10) = 0.01579, c(s) = 0.8 s + 0.2.
  EXPECT_NEAR(t.scale_upper, (t.chi2 / 0.01579077 - 0.2) / 0.8, 1e-3 * t.scale_upper);
  // A direction the data do not see (posterior = prior) is not tested.
  ModelCheckInput::PriorGroup blind{"blind", Eigen::VectorXd::Zero(1), Eigen::MatrixXd::Constant(1, 1, 4.0),
                                    Eigen::MatrixXd::Constant(1, 1, 4.0)};
  EXPECT_EQ(TestPriorGroup(blind, ModelCheckOptions{}, 0.01).dof, 0.0);
}

// y = A x + v (v ~ N(0, I)), x ~ N(0, s·P) in truth and N(0, P) declared; the MAP x̂ and its posterior, as the
// batch has them. A's last column is zero: that direction is not seen (the skew misalignment's role).
struct LinearCase {
  Eigen::MatrixXd A, P, P_post, K;
  LinearCase() {
    A = Eigen::MatrixXd(8, 4);
    A << 1.0, 0.2, 0.0, 0.0, 0.3, 1.5, 0.1, 0.0, 0.0, 0.4, 0.8, 0.0, 2.0, 0.0, 0.3, 0.0, 0.1, 0.1, 0.1, 0.0,
        0.0, 1.0, 0.0, 0.0, 0.5, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0, 0.0;
    P = Eigen::Vector4d(4.0, 1.0, 9.0, 2.0).asDiagonal();
    P_post = (A.transpose() * A + Eigen::MatrixXd(P.inverse())).inverse();
    K = P_post * A.transpose();
  }
};

TEST(ModelCheck, PriorGroupIsChiSquareWhenTheModelIsRightAndScalesWhenItIsNot) {
  const LinearCase lc;
  std::mt19937_64 rng(42);
  std::normal_distribution<double> normal;
  const Eigen::MatrixXd L = lc.P.llt().matrixL();
  for (const double s : {1.0, 9.0}) {
    const int runs = 4000;
    double mean_chi2 = 0.0, mean_scale = 0.0;
    int failed = 0, covered = 0;
    for (int r = 0; r < runs; ++r) {
      Eigen::VectorXd z(4), v(8);
      for (int i = 0; i < 4; ++i) z[i] = normal(rng);
      for (int i = 0; i < 8; ++i) v[i] = normal(rng);
      const Eigen::VectorXd x = std::sqrt(s) * L * z;
      const Eigen::VectorXd y = lc.A * x + v;
      const ModelCheckInput::PriorGroup g{"g", lc.K * y, lc.P, lc.P_post};
      const ModelCheckTest t = TestPriorGroup(g, ModelCheckOptions{}, 0.01);
      ASSERT_EQ(t.dof, 3.0);  // the fourth direction is blind
      mean_chi2 += t.chi2 / runs;
      mean_scale += t.scale / runs;
      failed += t.failed ? 1 : 0;
      covered += s <= t.scale_upper ? 1 : 0;
    }
    if (s == 1.0) {
      EXPECT_NEAR(mean_chi2, 3.0, 0.1);                              // E χ²(3) = 3, σ of the mean 0.04
      EXPECT_NEAR(failed / static_cast<double>(runs), 0.01, 0.005);  // the level
    } else {
      EXPECT_GT(failed / static_cast<double>(runs), 0.3);
    }
    EXPECT_NEAR(mean_scale, s, 0.08 * s);  // the variance-component estimate is unbiased (before ≥ 0)
    EXPECT_NEAR(covered / static_cast<double>(runs), 0.90, 0.025) << s;  // the 90 % upper bound
  }
}

TEST(ModelCheck, ResidualGroupAndTheSessionsLevel) {
  const ModelCheckTest t = TestResidualGroup({"star_residuals", 23.20925, 10.0}, ModelCheckOptions{}, 0.02);
  EXPECT_NEAR(t.p_value, 0.01, 1e-6);
  EXPECT_TRUE(t.failed);
  EXPECT_NEAR(t.scale, 2.320925, 1e-9);
  EXPECT_NEAR(t.scale_upper, 23.20925 / 4.865182, 1e-4);  // χ²₁₀(0.10) = 4.865
  // Two tests: each at 0.5 %, so p = 1 % passes; the failing one is named with the header's σ.
  DeviceDescription d;
  d.imu.sigma_misalignment_rad = 3.0 / 206264.806;
  ModelCheckInput in;
  in.residuals.push_back({kGroupStarResiduals, 23.20925, 10.0});
  in.priors.push_back({kGroupGyroMisalignment, Eigen::VectorXd::Constant(1, 30.0),
                       Eigen::MatrixXd::Constant(1, 1, 1.0), Eigen::MatrixXd::Constant(1, 1, 0.01)});
  const ModelCheck c = RunModelCheck(in, ModelCheckOptions{}, d);
  ASSERT_EQ(c.tests.size(), 2u);
  EXPECT_FALSE(c.consistent);
  EXPECT_TRUE(c.tests[0].failed);   // 30σ
  EXPECT_FALSE(c.tests[1].failed);  // 1 % > 0.5 %
  EXPECT_EQ(c.tests[1].applied_scale, 1.0);
  EXPECT_EQ(c.tests[0].applied_scale, c.tests[0].scale_upper);
  EXPECT_NE(c.advice.find("gyro misalignment looks 30.3× larger than the header's σ_φG = 3″"),
            std::string::npos)
      << c.advice;
  const DeviceDescription w = WidenedDevice(d, c);
  EXPECT_NEAR(w.imu.sigma_misalignment_rad, d.imu.sigma_misalignment_rad * std::sqrt(c.tests[0].scale_upper),
              1e-15);
}

}  // namespace
}  // namespace astrocal
