// SPEC §19 [beyond]: each unit against its type.
#include "astrocal/core/type_check.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <iterator>
#include <limits>
#include <numeric>
#include <random>
#include <utility>

#include "astrocal/core/model_check.h"
#include "astrocal/core/so3.h"
#include "words.h"

namespace astrocal {

namespace {

using words::kAngleNames;
using words::Printf;

constexpr int kDim = 3;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kBestStarts = 10;        // FAST-MCD: the starts carried on to convergence
constexpr int kMaxCSteps = 100;        // a C-step never raises the determinant; a guard, not a tolerance
constexpr double kReweightP = 0.975;   // SPEC §19.1: the points kept by the reweighting step
constexpr double kNoEstimateNu = 1e6;  // degrees of freedom beyond which d² is taken as χ²₃

// The mean and the (1/m, maximum-likelihood) covariance of the points `subset` names, and its determinant.
struct Fit {
  Vector3d mean = Vector3d::Zero();
  Matrix3d covariance = Matrix3d::Zero();
  double determinant = 0.0;
};
Fit FitOf(const std::vector<Vector3d>& x, const std::vector<int>& subset) {
  Fit f;
  for (int i : subset) f.mean += x[i];
  f.mean /= static_cast<double>(subset.size());
  for (int i : subset) f.covariance += (x[i] - f.mean) * (x[i] - f.mean).transpose();
  f.covariance /= static_cast<double>(subset.size());
  f.determinant = f.covariance.determinant();
  return f;
}

// A covariance too flat to invert: its determinant below 1e-12 of the cube of its mean variance, or none.
bool Singular(const Fit& f) {
  const double scale = f.covariance.trace() / kDim;
  return !(scale > 0.0) || !(f.determinant > 1e-12 * scale * scale * scale);
}

// The squared Mahalanobis distances of every point from a fit (which must not be Singular).
std::vector<double> Distances2(const std::vector<Vector3d>& x, const Vector3d& mean,
                               const Matrix3d& covariance) {
  const Eigen::LLT<Matrix3d> llt(covariance);
  std::vector<double> d2(x.size());
  for (size_t i = 0; i < x.size(); ++i) d2[i] = (x[i] - mean).dot(llt.solve(x[i] - mean));
  return d2;
}

// The h points nearest a fit, ties by index (so that the same points give the same subset).
std::vector<int> Nearest(const std::vector<Vector3d>& x, const Fit& f, int h) {
  const std::vector<double> d2 = Distances2(x, f.mean, f.covariance);
  std::vector<int> order(x.size());
  std::iota(order.begin(), order.end(), 0);
  std::partial_sort(order.begin(), order.begin() + h, order.end(),
                    [&](int a, int b) { return d2[a] < d2[b] || (d2[a] == d2[b] && a < b); });
  order.resize(h);
  std::sort(order.begin(), order.end());
  return order;
}

// C-steps from an h-subset until its determinant stops falling (or the fit is singular: an exact fit).
std::pair<std::vector<int>, Fit> Converge(const std::vector<Vector3d>& x, std::vector<int> subset, int h,
                                          int steps) {
  Fit f = FitOf(x, subset);
  for (int k = 0; k < steps && !Singular(f); ++k) {
    std::vector<int> next = Nearest(x, f, h);
    if (next == subset) break;
    const Fit g = FitOf(x, next);
    if (!(g.determinant < f.determinant)) break;
    subset = std::move(next);
    f = g;
  }
  return {std::move(subset), f};
}

// A (p + 1)-point start made an h-subset: points added (in the order `fill` gives) while its fit is singular.
std::vector<int> FromStart(const std::vector<Vector3d>& x, std::vector<int> start, int h,
                           const std::vector<int>& fill) {
  Fit f = FitOf(x, start);
  for (size_t k = 0; Singular(f) && k < fill.size() && static_cast<int>(start.size()) < h; ++k) {
    if (std::find(start.begin(), start.end(), fill[k]) != start.end()) continue;
    start.push_back(fill[k]);
    f = FitOf(x, start);
  }
  if (Singular(f)) {  // the start's points (and those added) on a plane: the h first of the fill order
    std::vector<int> first(fill.begin(), fill.begin() + h);
    std::sort(first.begin(), first.end());
    return first;
  }
  return Nearest(x, f, h);
}

// Index draws that do not depend on the standard library's distributions (implementation-defined).
int Draw(std::mt19937_64& rng, int n) {
  return static_cast<int>(rng() % static_cast<uint64_t>(n));
}

}  // namespace

double McdSmallSampleFactor(int n) {
  // n, the mean variance: bench/mcd_small_sample.cpp's output (2026-12-21), its ± under 0.004.
  static constexpr std::pair<int, double> kMeasured[] = {
      {10, 0.6846},  {11, 0.6679},  {12, 0.6833},  {13, 0.6656},  {14, 0.6819},  {15, 0.6645},  {16, 0.6859},
      {17, 0.6731},  {18, 0.6948},  {19, 0.6818},  {20, 0.7008},  {21, 0.6901},  {22, 0.7094},  {23, 0.7019},
      {24, 0.7204},  {25, 0.7080},  {26, 0.7317},  {27, 0.7220},  {28, 0.7385},  {29, 0.7338},  {30, 0.7442},
      {32, 0.7577},  {34, 0.7604},  {36, 0.7727},  {38, 0.7784},  {40, 0.7798},  {45, 0.7882},  {50, 0.8149},
      {60, 0.8317},  {70, 0.8488},  {80, 0.8672},  {100, 0.8848}, {125, 0.9021}, {150, 0.9223}, {200, 0.9383},
      {250, 0.9479}, {300, 0.9524}, {400, 0.9659}, {500, 0.9704}, {700, 0.9802}, {1000, 0.9832}};
  if (n < kMeasured[0].first) return 1.0 / kMeasured[0].second;
  for (size_t k = 1; k < std::size(kMeasured); ++k)
    if (n <= kMeasured[k].first) {
      const auto [n0, v0] = kMeasured[k - 1];
      const auto [n1, v1] = kMeasured[k];
      return 1.0 / (v0 + (v1 - v0) * (n - n0) / static_cast<double>(n1 - n0));
    }
  return 1.0 / (1.0 - 2.93 * std::pow(static_cast<double>(n), -0.73));  // fitted to n = 500, 700, 1 000
}

double McdDegreesOfFreedomShare(int n) {
  // n, the share: bench/mcd_small_sample.cpp --dof (2026-12-21): the share that makes the 0.1 % level exact
  // (at the 1 % level it is 5–10 % lower below n = 40, the same above), each ± ≈ 5 %.
  static constexpr std::pair<int, double> kMeasured[] = {{10, 0.730}, {12, 0.682},  {15, 0.632}, {20, 0.523},
                                                         {25, 0.451}, {30, 0.449},  {40, 0.390}, {50, 0.362},
                                                         {75, 0.357}, {100, 0.331}, {200, 0.405}};
  if (n <= kMeasured[0].first) return kMeasured[0].second;
  for (size_t k = 1; k < std::size(kMeasured); ++k)
    if (n <= kMeasured[k].first) {
      const auto [n0, v0] = kMeasured[k - 1];
      const auto [n1, v1] = kMeasured[k];
      return v0 + (v1 - v0) * (n - n0) / static_cast<double>(n1 - n0);
    }
  return 0.37;  // beyond n = 200: the mean of n = 75, 100, 200
}

RobustScatter MinimumCovarianceDeterminant(const std::vector<Vector3d>& x, bool small_sample_factor) {
  RobustScatter out;
  const int n = static_cast<int>(x.size());
  out.inlier.assign(n, true);
  out.inliers = n;
  if (n == 0) {
    out.mean.setConstant(kNaN);
    out.covariance.setConstant(kNaN);
    return out;
  }
  std::vector<int> all(n);
  std::iota(all.begin(), all.end(), 0);
  if (n < 5) {  // too few to leave any out: the plain estimate (1/(n − 1)), nothing flagged
    const Fit f = FitOf(x, all);
    out.mean = f.mean;
    out.covariance = n > 1 ? Matrix3d(f.covariance * n / (n - 1.0)) : Matrix3d::Zero();
    out.exact_fit = n < 4;  // fewer than 4 points always lie on a plane
    return out;
  }
  const int h = (n + kDim + 1) / 2;
  // The starts: every 4 points, or kMcdStarts drawn; each made an h-subset and taken two C-steps on.
  std::mt19937_64 rng(19);
  std::vector<int> fill = all;  // the order points join a singular start in
  std::shuffle(fill.begin(), fill.end(), rng);
  std::vector<std::pair<double, std::vector<int>>> best;  // the kBestStarts smallest determinants
  const auto consider = [&](std::vector<int> start) {
    auto [subset, f] = Converge(x, FromStart(x, std::move(start), h, fill), h, 2);
    for (const auto& b : best)
      if (b.second == subset) return;
    best.emplace_back(f.determinant, std::move(subset));
    std::sort(best.begin(), best.end());
    if (static_cast<int>(best.size()) > kBestStarts) best.pop_back();
  };
  if (n <= kMcdAllStartsUpTo) {
    for (int a = 0; a < n; ++a)
      for (int b = a + 1; b < n; ++b)
        for (int c = b + 1; c < n; ++c)
          for (int d = c + 1; d < n; ++d) consider({a, b, c, d});
  } else {
    for (int s = 0; s < kMcdStarts; ++s) {
      std::vector<int> start;
      while (static_cast<int>(start.size()) < kDim + 1) {
        const int i = Draw(rng, n);
        if (std::find(start.begin(), start.end(), i) == start.end()) start.push_back(i);
      }
      consider(std::move(start));
    }
  }
  std::vector<int> raw;
  Fit raw_fit;
  raw_fit.determinant = std::numeric_limits<double>::infinity();
  for (auto& [determinant, subset] : best) {
    auto [s, f] = Converge(x, subset, h, kMaxCSteps);
    if (f.determinant < raw_fit.determinant || raw.empty()) {
      raw = std::move(s);
      raw_fit = f;
    }
  }
  out.raw_determinant = raw_fit.determinant;
  out.raw_subset = raw;
  if (Singular(raw_fit)) {  // an exact fit: the h points and their (singular) covariance
    out.exact_fit = true;
    out.mean = raw_fit.mean;
    out.covariance = raw_fit.covariance;
    out.inlier.assign(n, false);
    for (int i : raw) out.inlier[i] = true;
    out.inliers = h;
    return out;
  }
  // Consistency at the normal (Croux & Haesbroeck): E of the h nearest of n normal points' covariance is
  // Σ · P(χ²₅ ≤ q)/(h/n), q the h/n quantile of χ²₃.
  const double share = static_cast<double>(h) / n;
  const double raw_factor = share / ChiSquareCdf(kDim + 2, ChiSquareQuantileExact(kDim, share));
  const Matrix3d raw_covariance = raw_factor * raw_fit.covariance;
  // The reweighting step: the points within the 97.5 % quantile of χ²₃ of the raw fit, their mean and
  // covariance, made consistent the same way.
  const double cut = ChiSquareQuantileExact(kDim, kReweightP);
  const std::vector<double> d2 = Distances2(x, raw_fit.mean, raw_covariance);
  std::vector<int> kept;
  for (int i = 0; i < n; ++i) {
    out.inlier[i] = d2[i] <= cut;
    if (out.inlier[i]) kept.push_back(i);
  }
  out.inliers = static_cast<int>(kept.size());
  const Fit reweighted = FitOf(x, kept);
  if (Singular(reweighted)) {  // the kept points on a plane (h − 1 of them there and few beside): the raw fit
    out.exact_fit = true;
    out.mean = raw_fit.mean;
    out.covariance = raw_covariance;
    return out;
  }
  out.mean = reweighted.mean;
  out.covariance = (kReweightP / ChiSquareCdf(kDim + 2, cut)) * reweighted.covariance *
                   (small_sample_factor ? McdSmallSampleFactor(n) : 1.0);
  return out;
}

std::vector<int> MinimumCovarianceDeterminantByEnumeration(const std::vector<Vector3d>& x) {
  const int n = static_cast<int>(x.size());
  const int h = (n + kDim + 1) / 2;
  std::vector<int> best;
  double best_determinant = std::numeric_limits<double>::infinity();
  if (n < 5 || n > 20) return best;
  std::vector<bool> pick(n, false);
  std::fill(pick.begin(), pick.begin() + h, true);
  do {  // every h-subset: prev_permutation walks every arrangement of h trues among n
    std::vector<int> subset;
    for (int i = 0; i < n; ++i)
      if (pick[i]) subset.push_back(i);
    const double determinant = FitOf(x, subset).determinant;
    if (determinant < best_determinant) {
      best_determinant = determinant;
      best = subset;
    }
  } while (std::prev_permutation(pick.begin(), pick.end()));
  return best;
}

namespace {

// An angle's difference in (−π, π].
Vector3d Wrapped(Vector3d d) {
  for (int i = 0; i < kDim; ++i) d[i] = std::remainder(d[i], 2.0 * so3::kPi);
  return d;
}

// The nearest positive semi-definite matrix (the symmetric part, its negative eigenvalues set to 0).
Matrix3d NonNegative(const Matrix3d& m) {
  const Eigen::SelfAdjointEigenSolver<Matrix3d> eig(Symmetrized(m));
  return eig.eigenvectors() * eig.eigenvalues().cwiseMax(0.0).asDiagonal() * eig.eigenvectors().transpose();
}

}  // namespace

TypeStatistics EstimateType(const std::string& unit_type, const std::vector<TypeUnit>& others) {
  TypeStatistics t;
  t.unit_type = unit_type;
  std::vector<const TypeUnit*> usable;
  for (const TypeUnit& u : others)
    if (u.beta_rad.allFinite()) usable.push_back(&u);
  t.units = static_cast<int>(usable.size());
  if (usable.empty()) {
    t.scatter = MinimumCovarianceDeterminant({});
    return t;
  }
  // SPEC §19.1: the others' β as offsets from the medoid's (the unit nearest the others in the sum of its
  // wrapped angle differences): small for the type's units, and a unit mounted the wrong way round (π off in
  // an angle) is far from it on one side of ±π, not the reference that splits the type in two.
  double best = std::numeric_limits<double>::infinity();
  for (const TypeUnit* a : usable) {
    double sum = 0.0;
    for (const TypeUnit* b : usable) sum += Wrapped(b->beta_rad - a->beta_rad).cwiseAbs().sum();
    if (sum < best) best = sum, t.reference_rad = a->beta_rad;
  }
  std::vector<Vector3d> offsets;
  for (const TypeUnit* u : usable) offsets.push_back(Wrapped(u->beta_rad - t.reference_rad));
  t.scatter = MinimumCovarianceDeterminant(offsets);
  // §19.2: the sessions' own part of the spread, the mean σ_β,total of the units in the estimate.
  int with_P = 0;
  for (size_t i = 0; i < usable.size(); ++i)
    if (t.scatter.inlier[i] && usable[i]->P_total_rad2.allFinite()) {
      t.P_sessions_rad2 += usable[i]->P_total_rad2;
      ++with_P;
    }
  if (with_P > 0) t.P_sessions_rad2 /= with_P;
  t.mounting_rad2 = NonNegative(t.scatter.covariance - t.P_sessions_rad2);
  return t;
}

Vector3d TypeMeanRad(const TypeStatistics& t) {
  return Wrapped(t.reference_rad + t.scatter.mean);  // in (−π, π] as β is given (SPEC §1)
}

Vector3d OffsetFromTypeMeanRad(const TypeStatistics& t, const Vector3d& beta_rad) {
  return Wrapped(Wrapped(beta_rad - t.reference_rad) - t.scatter.mean);
}

TypeCheck CheckAgainstType(const std::string& unit_type, const std::vector<TypeUnit>& others,
                           const Vector3d& beta_rad, const Matrix3d& P_total_rad2,
                           const TypeCheckOptions& options) {
  return CheckAgainstType(EstimateType(unit_type, others), beta_rad, P_total_rad2, options);
}

TypeCheck CheckAgainstType(const TypeStatistics& type_statistics, const Vector3d& beta_rad,
                           const Matrix3d& P_total_rad2, const TypeCheckOptions& options) {
  const TypeStatistics& t = type_statistics;
  TypeCheck c;
  c.unit_type = t.unit_type;
  c.units = t.units;
  c.min_units = options.min_units;
  c.distance_sigma = kNaN;
  c.p_value = kNaN;
  const std::string type = "type “" + t.unit_type + "”";
  if (t.unit_type.empty() || t.units == 0) {
    c.beta_mean_rad.setConstant(kNaN);
    c.beta_spread_rad.setConstant(kNaN);
    c.mounting_spread_rad.setConstant(kNaN);
    c.delta_rad.setConstant(kNaN);
    c.sigma_rad.setConstant(kNaN);
    c.advice = t.unit_type.empty()
                   ? "not judged: the session's header names no unit_type (a unit is compared with the other "
                     "units of its named type)"
                   : "not judged: no other unit of " + type + " is stored yet; the check starts at " +
                         std::to_string(options.min_units);
    c.units = 0;
    return c;
  }
  const RobustScatter& scatter = t.scatter;
  c.units_inlying = scatter.inliers;
  c.beta_mean_rad = TypeMeanRad(t);
  c.beta_spread_rad = SigmaOf(scatter.covariance);
  c.mounting_spread_rad = SigmaOf(t.mounting_rad2);
  c.delta_rad = OffsetFromTypeMeanRad(t, beta_rad);
  const Matrix3d C = t.mounting_rad2 + P_total_rad2 + scatter.covariance / std::max(scatter.inliers, 1);
  c.sigma_rad = SigmaOf(C);
  const Vector3d delta_arcsec = c.delta_rad * so3::kRadToArcsec;
  const std::string of_units = Printf(", %d units", c.units);
  if (c.units < options.min_units) {
    c.advice = "not judged: " + std::to_string(c.units) + " other unit" + (c.units == 1 ? " of " : "s of ") +
               type + (c.units == 1 ? " is" : " are") + " stored; the check starts at " +
               std::to_string(options.min_units) +
               Printf(" (β − the type's mean: %+.1f″, %+.1f″, %+.1f″ in ψ, ϑ, γ)", delta_arcsec[0],
                      delta_arcsec[1], delta_arcsec[2]);
    return c;
  }
  const Eigen::LLT<Matrix3d> llt(Symmetrized(C));
  if (llt.info() != Eigen::Success || !C.allFinite() || !c.delta_rad.allFinite()) {
    c.advice = "not judged: this calibration has no σ_total to compare its β with its type's";
    return c;
  }
  const double d2 = std::max(c.delta_rad.dot(llt.solve(c.delta_rad)), 0.0);
  c.distance_sigma = std::sqrt(d2);
  // §19.2: part of C is estimated from the units (Σ̂_m and S/m), as well as ν = e(n)(m − 1) normal points
  // would estimate it (e: the MCD's share, measured); scaled by that part's share f of C (Satterthwaite),
  // ν/f², d² is Hotelling's predictive T²: (ν − 2)/(3ν) d² ~ F(3, ν − 2).
  const double estimated = (t.mounting_rad2 + scatter.covariance / std::max(scatter.inliers, 1)).trace();
  const double share = C.trace() > 0.0 ? std::clamp(estimated / C.trace(), 0.0, 1.0) : 0.0;
  const double nu = share > 0.0
                        ? McdDegreesOfFreedomShare(t.units) * (scatter.inliers - 1.0) / (share * share)
                        : kNoEstimateNu;
  if (!(nu > kDim - 1.0)) {  // F(3, ν − 2) needs ν > 2: so few units that nothing can be said
    c.distance_sigma = kNaN;
    c.advice = "not judged: the spread of the " + std::to_string(c.units) + " other units of " + type +
               " is too uncertain to judge against";
    return c;
  }
  c.p_value = nu < kNoEstimateNu ? FisherSurvival(kDim, nu - kDim + 1.0, d2 * (nu - kDim + 1.0) / (kDim * nu))
                                 : ChiSquareSurvival(kDim, d2);
  c.outside = c.p_value < options.false_alarm;
  c.axis = 0;
  for (int i = 1; i < kDim; ++i)
    if (std::abs(c.delta_rad[i]) / c.sigma_rad[i] > std::abs(c.delta_rad[c.axis]) / c.sigma_rad[c.axis])
      c.axis = i;
  const std::string furthest =
      Printf("%+.1f″ in ", delta_arcsec[c.axis]) + kAngleNames[c.axis] +
      Printf(" against the type's spread of %.1f″", c.beta_spread_rad[c.axis] * so3::kRadToArcsec);
  c.advice = c.outside ? Printf("β is %.1fσ from its type's (", c.distance_sigma) + type + of_units +
                             "): " + furthest + " (p = " + Printf("%.2g", c.p_value) +
                             "); check the star unit's mounting before this calibration is used"
                       : "β is within its type's (" + type + of_units +
                             Printf("): %.1fσ from the type's mean (p = %.2g", c.distance_sigma, c.p_value) +
                             (t.units < 50 ? ", the type's spread estimated from few units" : "") + "), " +
                             furthest;
  return c;
}

std::vector<TypeChart> MakeTypeCharts(const TypeStatistics& type, const std::vector<TypeUnit>& units,
                                      int baseline, const TypeCheckOptions& options) {
  std::vector<TypeChart> charts;
  if (units.size() < 2) return charts;  // no chart of one unit
  // §20.1: a unit of the baseline the check of §19.2 puts outside the type the baseline's units make (a unit
  // mounted wrong among the first, which each angle's chart alone may hold within limits it widens) is left
  // out of it. The baseline's robust estimate leaves such a unit out of itself, so it is judged as a new unit
  // would be; one estimate serves every unit of the baseline.
  const int b =
      baseline <= 0 || baseline > static_cast<int>(units.size()) ? static_cast<int>(units.size()) : baseline;
  std::vector<int> leave_out;
  if (b >= options.min_units) {
    const std::vector<TypeUnit> first(units.begin(), units.begin() + b);
    const TypeStatistics base = EstimateType(type.unit_type.empty() ? "baseline" : type.unit_type, first);
    for (int i = 0; i < b; ++i)
      if (CheckAgainstType(base, first[static_cast<size_t>(i)].beta_rad,
                           first[static_cast<size_t>(i)].P_total_rad2, options)
              .outside)
        leave_out.push_back(i);
  }
  constexpr const char* kSeries[3] = {"beta_psi_arcsec", "beta_theta_arcsec", "beta_gamma_arcsec"};
  for (int axis = 0; axis < 3; ++axis) {
    std::vector<double> values;
    values.reserve(units.size());
    for (const TypeUnit& u : units)
      values.push_back(OffsetFromTypeMeanRad(type, u.beta_rad)[axis] * so3::kRadToArcsec);
    charts.push_back({kSeries[axis], MakeIndividualsChart(values, baseline, leave_out)});
  }
  // (calibrations stored before σ_total was kept have none: then no σ chart)
  if (std::all_of(units.begin(), units.end(), [](const TypeUnit& u) { return u.P_total_rad2.allFinite(); })) {
    std::vector<double> values;
    values.reserve(units.size());
    for (const TypeUnit& u : units)
      values.push_back(std::sqrt(std::max(u.P_total_rad2.trace(), 0.0)) * so3::kRadToArcsec);
    charts.push_back({"sigma_total_arcsec", MakeIndividualsChart(values, baseline, leave_out)});
  }
  return charts;
}

}  // namespace astrocal
