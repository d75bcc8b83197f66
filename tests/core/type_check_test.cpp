// SPEC §19 (issue 28, item 2): each unit against its type. The robust estimate against a direct computation
// (every h-subset tried; the consistency factors from χ²'s closed forms), its behaviour on simulated lines
// (consistent at the normal, not pulled by units mounted wrong), and the check's verdicts.
#include "astrocal/core/type_check.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "sanitizer.h"

namespace astrocal {
namespace {

constexpr double kArcsecRad = so3::kArcsecToRad;
using testing::FullOrUnderSanitizer;

// χ²'s CDF for 3 and 5 degrees of freedom in closed form, and the 3-degree quantile by bisection on it: a
// second computation beside the core's incomplete gamma.
double Chi2Cdf3(double x) {
  return std::erf(std::sqrt(x / 2)) - std::sqrt(2 * x / so3::kPi) * std::exp(-x / 2);
}
double Chi2Cdf5(double x) {
  return Chi2Cdf3(x) - std::sqrt(2 * x / so3::kPi) * std::exp(-x / 2) * x / 3;
}
double Chi2Quantile3(double p) {
  double lo = 0, hi = 100;
  for (int k = 0; k < 200; ++k) (Chi2Cdf3(0.5 * (lo + hi)) < p ? lo : hi) = 0.5 * (lo + hi);
  return 0.5 * (lo + hi);
}

// n points about a mean with covariance A·Aᵀ, and `bad` of them moved by `shift`.
std::vector<Vector3d> Points(std::mt19937_64& rng, int n, const Matrix3d& A, int bad = 0,
                             const Vector3d& shift = Vector3d::Zero()) {
  std::normal_distribution<double> z;
  std::vector<Vector3d> x;
  for (int i = 0; i < n; ++i)
    x.push_back(A * Vector3d(z(rng), z(rng), z(rng)) + (i < bad ? shift : Vector3d::Zero()));
  return x;
}

Matrix3d Shape() {
  Matrix3d A;
  A << 1.0, 0.0, 0.0, 0.4, 0.8, 0.0, -0.3, 0.2, 0.5;
  return A;
}

// The reweighted MCD from a raw h-subset, written out (SPEC §19.1) with the closed forms above.
struct Direct {
  Vector3d mean;
  Matrix3d covariance;
  int inliers = 0;
};
Direct Reweighted(const std::vector<Vector3d>& x, const std::vector<int>& raw) {
  const int n = static_cast<int>(x.size()), h = static_cast<int>(raw.size());
  Vector3d m = Vector3d::Zero();
  for (int i : raw) m += x[i];
  m /= h;
  Matrix3d S = Matrix3d::Zero();
  for (int i : raw) S += (x[i] - m) * (x[i] - m).transpose();
  S /= h;
  S *= (double(h) / n) / Chi2Cdf5(Chi2Quantile3(double(h) / n));
  const double cut = Chi2Quantile3(0.975);
  Direct d;
  d.mean.setZero();
  std::vector<int> kept;
  for (int i = 0; i < n; ++i)
    if ((x[i] - m).dot(S.inverse() * (x[i] - m)) <= cut) kept.push_back(i);
  for (int i : kept) d.mean += x[i];
  d.mean /= kept.size();
  d.covariance.setZero();
  for (int i : kept) d.covariance += (x[i] - d.mean) * (x[i] - d.mean).transpose();
  d.covariance *= 0.975 / Chi2Cdf5(cut) / kept.size() * McdSmallSampleFactor(n);  // (measured: test below)
  d.inliers = static_cast<int>(kept.size());
  return d;
}

TEST(TypeStatistics, TheSearchFindsTheSubsetEveryHSubsetTriedFindsAndReweightsItAsWrittenOut) {
  std::mt19937_64 rng(7);
  // Small sets with units mounted wrong among them, on both paths of the search (every start; drawn starts).
  for (int n : {7, 10, 13, 16, 18, 20}) {
    for (int trial = 0; trial < 3; ++trial) {
      const std::vector<Vector3d> x = Points(rng, n, Shape(), n / 5, Vector3d(6, -4, 5));
      const RobustScatter r = MinimumCovarianceDeterminant(x);
      const std::vector<int> direct = MinimumCovarianceDeterminantByEnumeration(x);
      ASSERT_EQ(static_cast<int>(direct.size()), (n + 4) / 2);
      EXPECT_EQ(r.raw_subset, direct) << "n " << n << " trial " << trial;
      EXPECT_FALSE(r.exact_fit);
      const Direct d = Reweighted(x, direct);
      EXPECT_EQ(r.inliers, d.inliers);
      EXPECT_LT((r.mean - d.mean).norm(), 1e-9);
      EXPECT_LT((r.covariance - d.covariance).norm(), 1e-8 * d.covariance.norm());
      for (int i = 0; i < n / 5; ++i) EXPECT_FALSE(r.inlier[i]) << "a unit 6σ off is left out, n " << n;
    }
  }
}

// The small-sample factor (SPEC §19.1, measured by simulation): the mean of the estimated variance of normal
// points is their variance at any n, not 0.70 of it at n = 20 (Pison et al.'s finding, which the factor
// undoes).
TEST(TypeStatistics, TheSpreadOfFewUnitsIsNotUnderestimated) {
  std::mt19937_64 rng(31);
  // (A quarter of the sets under a sanitizer, and twice the tolerance: the mean's spread is twice as large.)
  const int quarter = FullOrUnderSanitizer(1, 4);
  for (const auto& [n, reps] : {std::pair{12, 800}, std::pair{20, 600}, std::pair{60, 200}}) {
    double variance = 0;
    for (int r = 0; r < reps / quarter; ++r)
      variance += MinimumCovarianceDeterminant(Points(rng, n, Matrix3d::Identity())).covariance.trace() / 3;
    EXPECT_NEAR(variance / (reps / quarter), 1.0, FullOrUnderSanitizer(0.04, 0.08)) << "n " << n;
  }
}

TEST(TypeStatistics, ConsistentAtTheNormalAndNotPulledByUnitsMountedWrong) {
  std::mt19937_64 rng(11);
  const Matrix3d A = Shape();
  const Matrix3d truth = A * A.transpose();
  const RobustScatter clean = MinimumCovarianceDeterminant(Points(rng, 4000, A));
  EXPECT_LT(clean.mean.norm(), 0.05);
  // Within the estimate's own spread at n = 4 000 (≈ 4 % for a variance; a build whose floating point
  // differs, as the sanitizer's, finds another h-subset among near-equal ones: 7 % seen there).
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(clean.covariance(i, i) / truth(i, i), 1.0, 0.1) << i;
  EXPECT_NEAR(clean.covariance(1, 0), truth(1, 0), 0.08);
  EXPECT_GT(clean.inliers, 0.95 * 4000);
  // 200 units, 20 mounted far off: the plain mean moves by ≈ 1 (a tenth of the shift), the robust one not.
  const std::vector<Vector3d> x = Points(rng, 200, A, 20, Vector3d(10, 0, 0));
  const RobustScatter r = MinimumCovarianceDeterminant(x);
  Vector3d plain = Vector3d::Zero();
  for (const Vector3d& p : x) plain += p;
  plain /= x.size();
  EXPECT_GT(plain[0], 0.7);
  EXPECT_LT(std::abs(r.mean[0]), 0.25);
  EXPECT_NEAR(std::sqrt(r.covariance(0, 0)), 1.0, 0.2);
  for (int i = 0; i < 20; ++i) EXPECT_FALSE(r.inlier[i]) << i;
  EXPECT_GE(r.inliers, 160);  // most of the 180 good ones (2.5 % of them beyond the cut, and the tail)
  // Half the units on one point (a fixture repeated bit for bit): an exact fit, said so, not a crash.
  std::vector<Vector3d> flat(12, Vector3d(1, 2, 3));
  for (const Vector3d& p :
       {Vector3d(5, 0, 0), Vector3d(0, 7, 0), Vector3d(0, 0, 9), Vector3d(-4, 3, 1), Vector3d(2, -6, 8)})
    flat.push_back(p);
  const RobustScatter e = MinimumCovarianceDeterminant(flat);
  EXPECT_TRUE(e.exact_fit);  // h of them on a plane (here: on a line or a point): the covariance singular
  EXPECT_LT(std::abs(e.covariance.determinant()), 1e-9);
  EXPECT_TRUE(e.mean.allFinite());
}

// A line: units whose true β scatter about the type's by a mounting tolerance (15″ per angle), each
// calibrated with σ_total 3″.
struct Line {
  Vector3d type_beta_rad = Vector3d(32.0, -7.0, 12.0) * so3::kDegToRad;
  double mounting_arcsec = 15.0, session_arcsec = 3.0;
  std::mt19937_64 rng{23};
  TypeUnit Unit(const Vector3d& off_rad = Vector3d::Zero()) {
    std::normal_distribution<double> z;
    TypeUnit u;
    u.P_total_rad2 = Matrix3d::Identity() * std::pow(session_arcsec * kArcsecRad, 2);
    for (int i = 0; i < 3; ++i)
      u.beta_rad[i] =
          type_beta_rad[i] + off_rad[i] + (mounting_arcsec * z(rng) + session_arcsec * z(rng)) * kArcsecRad;
    return u;
  }
};

TEST(TypeCheck, AUnitMountedWrongIsOutsideItsTypeAndAGoodOneIsNot) {
  Line line;
  std::vector<TypeUnit> others;
  for (int i = 0; i < 200; ++i)
    others.push_back(line.Unit(i < 3 ? Vector3d(0, 0.05 * so3::kDegToRad, 0) : Vector3d::Zero()));
  const TypeUnit good = line.Unit();
  const TypeCheck g = CheckAgainstType("SNS-4 rev B", others, good.beta_rad, good.P_total_rad2);
  EXPECT_FALSE(g.outside) << g.advice;
  EXPECT_EQ(g.units, 200);
  EXPECT_LE(g.units_inlying, 197);  // the three mounted wrong are not in the estimate
  EXPECT_GT(g.units_inlying, 180);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(g.beta_mean_rad[i] / kArcsecRad, line.type_beta_rad[i] / kArcsecRad, 4.0) << i;
    EXPECT_NEAR(g.beta_spread_rad[i] / kArcsecRad, std::hypot(15.0, 3.0), 2.5) << i;
    EXPECT_NEAR(g.mounting_spread_rad[i] / kArcsecRad, 15.0, 2.5) << i;
  }
  EXPECT_NE(g.advice.find("within its type's (type “SNS-4 rev B”, 200 units)"), std::string::npos)
      << g.advice;
  const TypeUnit bad = line.Unit(Vector3d(0, 0, -0.05 * so3::kDegToRad));
  const TypeCheck b = CheckAgainstType("SNS-4 rev B", others, bad.beta_rad, bad.P_total_rad2);
  EXPECT_TRUE(b.outside) << b.advice;
  EXPECT_EQ(b.axis, 2);
  EXPECT_NEAR(b.delta_rad[2] / kArcsecRad, -180.0, 4 * 15.3);
  EXPECT_GT(b.distance_sigma, 4.03);
  EXPECT_LT(b.p_value, 1e-3);
  EXPECT_NE(b.advice.find("in γ"), std::string::npos) << b.advice;
  EXPECT_NE(b.advice.find("check the star unit's mounting"), std::string::npos) << b.advice;
  std::printf("good: %s\nbad:  %s\n", g.advice.c_str(), b.advice.c_str());
}

// The edges a line meets: a unit mounted the wrong way round (π off in γ) stored last, so that it comes
// first; a unit kept before σ_total was; half the units alike bit for bit; a unit of no named type.
TEST(TypeCheck, AUnitTheWrongWayRoundUnitsWithoutSigmaAndAnExactFitDoNotMisleadIt) {
  Line line;
  std::vector<TypeUnit> others;
  others.push_back(line.Unit(Vector3d(0, 0, so3::kPi)));  // the latest: first in the list
  for (int i = 0; i < 50; ++i) others.push_back(line.Unit());
  others[7].P_total_rad2.setConstant(std::numeric_limits<double>::quiet_NaN());
  const TypeStatistics type = EstimateType("T", others);
  EXPECT_FALSE(type.scatter.inlier[0]);
  EXPECT_GT(type.scatter.inliers, 45) << "the 50 alike are kept";
  int outside = 0;
  for (int k = 0; k < 500; ++k) {
    const TypeUnit u = line.Unit();
    const TypeCheck c = CheckAgainstType(type, u.beta_rad, u.P_total_rad2);
    outside += c.outside;
    ASSERT_TRUE(std::isfinite(c.distance_sigma));
    for (int i = 0; i < 3; ++i) EXPECT_LT(std::abs(c.delta_rad[i]), 200 * kArcsecRad);
  }
  EXPECT_LE(outside, 5);
  const TypeCheck round = CheckAgainstType(type, others[0].beta_rad, others[0].P_total_rad2);
  EXPECT_TRUE(round.outside);
  EXPECT_EQ(round.axis, 2);
  EXPECT_NEAR(std::abs(round.delta_rad[2]), so3::kPi, 0.01);
  const TypeCheck good = CheckAgainstType(type, line.type_beta_rad, others[1].P_total_rad2);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(good.beta_mean_rad[i], line.type_beta_rad[i], 10 * kArcsecRad) << i;
    EXPECT_LE(std::abs(good.beta_mean_rad[i]), so3::kPi);
  }
  // Twelve units alike bit for bit and five others: an exact fit, yet a unit is judged with its own σ.
  std::vector<TypeUnit> alike(12, line.Unit());
  for (int i = 0; i < 5; ++i) alike.push_back(line.Unit());
  const TypeUnit u = line.Unit();
  const TypeCheck fit = CheckAgainstType("T", alike, u.beta_rad, u.P_total_rad2);
  EXPECT_TRUE(std::isfinite(fit.distance_sigma)) << fit.advice;
  // No named type: not judged, whatever the others.
  const TypeCheck unnamed = CheckAgainstType("", others, u.beta_rad, u.P_total_rad2);
  EXPECT_EQ(unnamed.units, 0);
  EXPECT_FALSE(unnamed.outside);
  EXPECT_NE(unnamed.advice.find("names no unit_type"), std::string::npos) << unnamed.advice;
}

// The distance is the one SPEC §19.2 writes out: C = max(S − P̄, 0) + P_unit + S/m, from the robust S.
TEST(TypeCheck, TheDistanceIsTheWrittenOutComputation) {
  Line line;
  std::vector<TypeUnit> others;
  for (int i = 0; i < 12; ++i) others.push_back(line.Unit());
  others[4].beta_rad[0] += 100 * kArcsecRad;  // one far off, left out of S and of P̄
  others[7].P_total_rad2 *= 4.0;
  TypeUnit unit = line.Unit(Vector3d(20, -10, 5) * kArcsecRad);
  unit.P_total_rad2(0, 1) = unit.P_total_rad2(1, 0) = 2 * kArcsecRad * kArcsecRad;
  const TypeCheck c = CheckAgainstType("T", others, unit.beta_rad, unit.P_total_rad2, {.min_units = 10});
  std::vector<Vector3d> x;
  for (const TypeUnit& u : others) x.push_back(u.beta_rad - others[0].beta_rad);
  const Direct d = Reweighted(x, MinimumCovarianceDeterminantByEnumeration(x));
  const RobustScatter r = MinimumCovarianceDeterminant(x);
  Matrix3d P_mean = Matrix3d::Zero();
  int m = 0;
  for (int i = 0; i < 12; ++i)
    if (r.inlier[i]) P_mean += others[i].P_total_rad2, ++m;
  EXPECT_FALSE(r.inlier[4]);
  EXPECT_EQ(m, d.inliers);
  P_mean /= m;
  const Eigen::SelfAdjointEigenSolver<Matrix3d> eig(d.covariance - P_mean);
  const Matrix3d mounting =
      eig.eigenvectors() * eig.eigenvalues().cwiseMax(0).asDiagonal() * eig.eigenvectors().transpose();
  const Matrix3d C = mounting + unit.P_total_rad2 + d.covariance / m;
  const Vector3d delta = (unit.beta_rad - others[0].beta_rad) - d.mean;
  const double d2 = delta.dot(C.inverse() * delta);
  EXPECT_NEAR(c.distance_sigma, std::sqrt(d2), 1e-9 * std::sqrt(d2));
  // Hotelling's predictive T² with ν = e(n)(m − 1)/f², f the estimated part's share of C: P(F(3, ν − 2) ≥ …),
  // the F's upper tail integrated by Simpson's rule as the Beta(3/2, (ν − 2)/2) density's, from t₀ to 1.
  const double share = (mounting + d.covariance / m).trace() / C.trace();
  const double nu = McdDegreesOfFreedomShare(12) * (m - 1.0) / (share * share);  // ν = e(n)(m − 1)/f²
  const double a = 1.5, bb = (nu - 2.0) / 2.0, f = d2 * (nu - 2.0) / (3.0 * nu);
  const double t0 = 3.0 * f / (3.0 * f + nu - 2.0);
  const double log_beta = std::lgamma(a) + std::lgamma(bb) - std::lgamma(a + bb);
  const auto density = [&](double t) {
    return t <= 0 || t >= 1 ? 0.0 : std::exp((a - 1) * std::log(t) + (bb - 1) * std::log1p(-t) - log_beta);
  };
  const int steps = 20000;
  double tail = density(t0) + density(1.0);
  for (int k = 1; k < steps; ++k) tail += (k % 2 ? 4 : 2) * density(t0 + (1.0 - t0) * k / steps);
  tail *= (1.0 - t0) / (3.0 * steps);
  EXPECT_NEAR(c.p_value, tail, 1e-6 * tail + 1e-12) << "ν " << nu;
  EXPECT_GT(c.p_value, 1 - Chi2Cdf3(d2));  // the estimate's own uncertainty widens the tail
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(c.delta_rad[i], delta[i],
                1e-12);  // (offsets here from the first unit, the check's the medoid)
    EXPECT_NEAR(c.sigma_rad[i], std::sqrt(C(i, i)), 1e-9 * std::sqrt(C(i, i)));
    EXPECT_NEAR(c.beta_mean_rad[i], others[0].beta_rad[i] + d.mean[i], 1e-12);
  }
  EXPECT_EQ(c.units, 12);
  EXPECT_EQ(c.units_inlying, d.inliers);
}

// Units mounted as their type's are outside at about the false-alarm level, the type's statistics estimated
// from 200 or from 20 units (SPEC §19.2's T² with the MCD's measured degrees of freedom; χ²₃ would call 0.22
// % and 17 % of them outside); with too few units nothing is judged.
TEST(TypeCheck, GoodUnitsAreOutsideAboutAsOftenAsTheFalseAlarmLevelAndTooFewAreNotJudged) {
  Line line;
  // 40 lines of 200 units, 500 more units each; 400 lines of 20 units, 50 more each (a line's estimate from
  // 20 units varies more: its false alarms come from a few lines whose spread came out small).
  // (A quarter of the lines under a sanitizer: 5 000 units each, 5 expected outside.)
  for (const auto& [units, lines] :
       {std::pair{200, FullOrUnderSanitizer(40, 10)}, std::pair{20, FullOrUnderSanitizer(400, 100)}}) {
    int outside = 0, tries = 0;
    for (int line_no = 0; line_no < lines; ++line_no) {
      std::vector<TypeUnit> others;
      for (int i = 0; i < units; ++i) others.push_back(line.Unit());
      const TypeStatistics type = EstimateType("T", others);
      for (int k = 0; k < FullOrUnderSanitizer(20000, 5000) / lines; ++k, ++tries) {
        const TypeUnit u = line.Unit();
        outside += CheckAgainstType(type, u.beta_rad, u.P_total_rad2).outside;
      }
    }
    std::printf("good units outside their type of %d units: %d of %d\n", units, outside, tries);
    // The level is 0.1 %: 20 expected, a Poisson spread of ±4.5 and the lines' own (each line's estimate).
    EXPECT_LE(outside, FullOrUnderSanitizer(45, 15)) << units << " units";
    EXPECT_GE(outside, FullOrUnderSanitizer(5, 0)) << units << " units";  // and not so cautious that none is
  }
  // Nine others: not judged, whatever the distance.
  std::vector<TypeUnit> few;
  for (int i = 0; i < 9; ++i) few.push_back(line.Unit());
  const TypeUnit far = line.Unit(Vector3d(1, 0, 0) * so3::kDegToRad);
  const TypeCheck c = CheckAgainstType("T", few, far.beta_rad, far.P_total_rad2);
  EXPECT_FALSE(c.outside);
  EXPECT_TRUE(std::isnan(c.distance_sigma));
  EXPECT_EQ(c.units, 9);
  EXPECT_NE(c.advice.find("not judged: 9 other units of type “T” are stored; the check starts at 10"),
            std::string::npos)
      << c.advice;
  const TypeCheck none = CheckAgainstType("T", {}, far.beta_rad, far.P_total_rad2);
  EXPECT_EQ(none.units, 0);
  EXPECT_TRUE(std::isnan(none.beta_mean_rad[0]));
  EXPECT_NE(none.advice.find("no other unit"), std::string::npos);
}

}  // namespace
}  // namespace astrocal
