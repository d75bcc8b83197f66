// SPEC §15: the χ² tests of the model check against tables, a hand-computed case and the linear-Gaussian
// model drawn many times with known (right and inflated) prior variances.
#include "astrocal/core/model_check.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstdio>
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

// One draw of LinearCase with true prior scale s, as the gyro misalignment group of one unit.
ModelCheckInput::PriorGroup DrawUnit(const LinearCase& lc, double s, std::mt19937_64& rng) {
  std::normal_distribution<double> normal;
  const Eigen::MatrixXd L = lc.P.llt().matrixL();
  Eigen::VectorXd z(4), v(8);
  for (int i = 0; i < 4; ++i) z[i] = normal(rng);
  for (int i = 0; i < 8; ++i) v[i] = normal(rng);
  const Eigen::VectorXd y = lc.A * (std::sqrt(s) * L * z) + v;
  return {kGroupGyroMisalignment, lc.K * y, lc.P, lc.P_post};
}

TEST(ModelCheckImuType, PooledTestIsTheTestOfTheUnitsJoinedIntoOneGroup) {
  // Independent units: their joined group has block-diagonal prior and posterior, so its eigen-directions are
  // the units' own and the test over it must equal the pool of the units' sufficient statistics.
  const LinearCase lc;
  std::mt19937_64 rng(7);
  std::vector<ModelCheckInput::PriorGroup> units;
  for (int u = 0; u < 4; ++u) units.push_back(DrawUnit(lc, 4.0, rng));
  ModelCheckInput::PriorGroup joined{kGroupGyroMisalignment, Eigen::VectorXd(16),
                                     Eigen::MatrixXd::Zero(16, 16), Eigen::MatrixXd::Zero(16, 16)};
  ModelCheckOptions o;
  ImuTypeEvidence ev;
  for (int u = 0; u < 4; ++u) {
    joined.estimate.segment(4 * u, 4) = units[u].estimate;
    joined.prior.block(4 * u, 4 * u, 4, 4) = units[u].prior;
    joined.posterior.block(4 * u, 4 * u, 4, 4) = units[u].posterior;
    if (u < 3) ev.Add({TestPriorGroup(units[u], o, 0.01)});
  }
  o.type_confidence = 0.7;
  ModelCheckOptions joined_options;
  joined_options.confidence = 0.7;
  const ModelCheckTest j = TestPriorGroup(joined, joined_options, 0.01);
  o.imu_type_evidence = ev;
  ModelCheckInput in;
  in.priors.push_back(units[3]);
  const ModelCheck c = RunModelCheck(in, o, DeviceDescription{});
  EXPECT_EQ(c.type_sessions, 3);
  ASSERT_EQ(c.type_tests.size(), 1u);
  const ModelCheckTest& t = c.type_tests[0];
  EXPECT_EQ(t.dof, 12.0);  // 3 directions seen per unit
  EXPECT_NEAR(t.chi2, j.chi2, 1e-9 * j.chi2);
  EXPECT_NEAR(t.p_value, j.p_value, 1e-9);
  EXPECT_NEAR(t.scale, j.scale, 1e-9 * j.scale);
  EXPECT_NEAR(t.scale_upper, j.scale_upper, 1e-6 * j.scale_upper);
  // The session's own test is still there, beside the pooled one.
  ASSERT_EQ(c.tests.size(), 1u);
  EXPECT_EQ(c.tests[0].dof, 3.0);
}

TEST(ModelCheckImuType, UnitsOfATypeAreFlaggedWhenTheDatasheetUnderstatesAndNotWhenItIsRight) {
  // Units in order, each checked with the 10 before it pooled: its own test at 1 %, the type's at 0.1 %. A
  // datasheet σ 3× too small is found in almost every unit and widened by the pooled scale. With a right
  // datasheet a unit is flagged with probability ≤ 1.1 %, but in runs (one unusual unit is in the next 10
  // units' pools too), so the sample is large.
  const LinearCase lc;
  DeviceDescription d;
  d.imu.sigma_misalignment_rad = 3.0 / 206264.806;
  for (const double s : {1.0, 9.0}) {
    std::mt19937_64 rng(s == 1.0 ? 11 : 12);
    std::vector<ModelCheckTest> history;
    const int units = s == 1.0 ? 20000 : 2000, window = 10;
    int flagged = 0, alone_flagged = 0, checked = 0, type_failed = 0;
    double mean_applied = 0.0;
    for (int u = 0; u < units; ++u) {
      const ModelCheckInput::PriorGroup g = DrawUnit(lc, s, rng);
      ModelCheckOptions o;
      ModelCheckInput in;
      in.priors.push_back(g);
      const ModelCheck alone = RunModelCheck(in, o, d);
      alone_flagged += alone.consistent ? 0 : 1;
      if (u >= window) {
        ImuTypeEvidence ev;
        for (int q = u - window; q < u; ++q) ev.Add({history[static_cast<size_t>(q)]});
        o.imu_type_evidence = ev;
        const ModelCheck c = RunModelCheck(in, o, d);
        ++checked;
        flagged += c.consistent ? 0 : 1;
        type_failed += c.type_tests.at(0).failed ? 1 : 0;
        // The unit's own test is as it was without the type.
        EXPECT_EQ(c.tests.at(0).failed, alone.tests.at(0).failed);
        mean_applied += AppliedScale(c, kGroupGyroMisalignment);
        if (!c.consistent && s == 9.0 && u == units - 1) {
          EXPECT_NE(c.advice.find("over this session and 10 earlier one(s) of its IMU type, the gyro "
                                  "misalignment looks"),
                    std::string::npos)
              << c.advice;
        }
      }
      history.push_back(TestPriorGroup(g, o, 0.0));
    }
    const double f = flagged / static_cast<double>(checked);
    const double alone = alone_flagged / static_cast<double>(units);
    const double type = type_failed / static_cast<double>(checked);
    std::printf(
        "true variance %.0f× the datasheet's: flagged %.2f %% (alone %.2f %%, by the type's test %.2f %%), "
        "mean applied variance scale %.2f\n",
        s, 100.0 * f, 100.0 * alone, 100.0 * type, mean_applied / checked);
    if (s == 1.0) {
      EXPECT_LT(f, 0.016) << "a right datasheet: the levels, 1 % and 0.1 %, and a little more by chance";
      EXPECT_LT(type, 0.005) << "the type's test at 0.1 %";
    } else {
      EXPECT_GT(type, 0.95) << "alone: " << alone;
      EXPECT_LT(alone, 0.9) << "a unit alone cannot tell (3 directions): the pool is what finds it";
      // Widened by the pool's median scale: about the truth (33 directions), not one unit's loose bound,
      // nor 1.
      EXPECT_NEAR(mean_applied / checked, s, 0.15 * s);
    }
  }
}

TEST(ModelCheckImuType, TheTypeIsTheDeclaredGyroModel) {
  ImuSpec a;
  a.sigma_misalignment_rad = 3.0 / 206264.806;
  ImuSpec b = a;
  EXPECT_EQ(ImuTypeKey(a), ImuTypeKey(b));
  b.sigma_misalignment_rad *= 2.0;
  EXPECT_NE(ImuTypeKey(a), ImuTypeKey(b));
  // A unit type that is named is the key, whatever the datasheet (issue 28); unnamed, the datasheet.
  DeviceDescription named_a, named_b, unnamed;
  named_a.imu = a;
  named_b.imu = b;
  unnamed.imu = a;
  named_a.unit_type = named_b.unit_type = "SNS-4 rev B";
  EXPECT_EQ(ImuTypeKey(named_a), ImuTypeKey(named_b));
  EXPECT_EQ(ImuTypeKey(named_a), "unit_type SNS-4 rev B");
  EXPECT_EQ(ImuTypeKey(unnamed), ImuTypeKey(a));
  named_b.unit_type = "SNS-4 rev C";
  EXPECT_NE(ImuTypeKey(named_a), ImuTypeKey(named_b));
  // Only the gyro prior groups are pooled.
  ImuTypeEvidence ev;
  ev.Add({{kGroupGyroBias, 4.0, 2.0}, {kGroupStarResiduals, 100.0, 90.0}, {"camera_2", 3.0, 3.0}});
  ASSERT_EQ(ev.groups.size(), 1u);
  EXPECT_EQ(ev.groups[0].group, kGroupGyroBias);
  EXPECT_EQ(ev.sessions, 1);
}

}  // namespace
}  // namespace astrocal
