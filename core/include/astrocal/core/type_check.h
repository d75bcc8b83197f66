// Each unit against its type (SPEC §19 [beyond], issue 28): a unit's β against the β of the other units of
// its type, by a robust estimate of the type's distribution, so that a star unit mounted wrong (β far from
// every other unit's while its own σ is small and its model check passes) is seen at its finish.
#pragma once

#include <string>
#include <vector>

#include "astrocal/core/control_chart.h"
#include "astrocal/core/covariance.h"

namespace astrocal {

// SPEC §19.1: the reweighted minimum covariance determinant estimate of points in 3-D (Rousseeuw's MCD, found
// by the C-steps of FAST-MCD from every 4-point start when there are at most kMcdAllStartsUpTo points, else
// from kMcdStarts drawn with a fixed seed, so that the same points give the same answer), consistent at the
// normal.
struct RobustScatter {
  Vector3d mean = Vector3d::Zero();
  Matrix3d covariance = Matrix3d::Zero();
  std::vector<bool> inlier;  // per point: in the reweighted estimate
  int inliers = 0;
  // Half the points or more lie on a plane (or closer), or fewer than 4 points: the covariance is singular.
  bool exact_fit = false;
  std::vector<int> raw_subset;   // the h points whose covariance has the smallest determinant found
  double raw_determinant = 0.0;  // of their (1/h) covariance: what the search minimised
};
constexpr int kMcdAllStartsUpTo = 16;  // C(16, 4) = 1 820 starts
constexpr int kMcdStarts = 500;
// Needs at least 5 points (h = ⌊(n + 4)/2⌋ must leave some out); fewer: the plain mean and covariance.
// small_sample_factor: the covariance times McdSmallSampleFactor(n) (false only to measure that factor).
RobustScatter MinimumCovarianceDeterminant(const std::vector<Vector3d>& points,
                                           bool small_sample_factor = true);
// SPEC §19.1: 1 over the mean variance the reweighted MCD (consistency factors applied) gives n normal points
// of unit variance, measured by simulation (bench/mcd_small_sample.cpp) and interpolated in n.
double McdSmallSampleFactor(int n);
// SPEC §19.2: the share e(n) of its m − 1 degrees of freedom the reweighted MCD's covariance of n normal
// points has: d² of a new point against it has the tail of Hotelling's T² with ν = e(n)(m − 1), measured by
// simulation.
double McdDegreesOfFreedomShare(int n);

// The h points of `points` that minimise the determinant of their covariance, h = ⌊(n + 4)/2⌋, by trying
// every h-subset: the direct computation the search above must agree with (tests only; n ≤ 20).
std::vector<int> MinimumCovarianceDeterminantByEnumeration(const std::vector<Vector3d>& points);

// One other unit of the type: its latest calibration's β and σ_β,total.
struct TypeUnit {
  Vector3d beta_rad = Vector3d::Zero();
  Matrix3d P_total_rad2 = Matrix3d::Zero();
};

struct TypeCheckOptions {
  double false_alarm = 1e-3;  // line.type_false_alarm: P(outside) for a unit mounted as its type's are
  int min_units = 10;         // line.type_min_units: fewer other units, not judged
};

struct TypeCheck {
  std::string unit_type;  // the type's name, the header's unit_type ("": none named, not judged)
  int units = 0;          // other units of the type compared with
  int units_inlying = 0;  // of those, in the robust estimate
  Vector3d beta_mean_rad = Vector3d::Zero();        // the type's robust mean β
  Vector3d beta_spread_rad = Vector3d::Zero();      // √ of the robust covariance's diagonal
  Vector3d mounting_spread_rad = Vector3d::Zero();  // of it, what is not the sessions' own σ_total
  Vector3d delta_rad = Vector3d::Zero();            // this β − the type's mean, ψ, ϑ, γ
  Vector3d sigma_rad = Vector3d::Zero();            // per angle, of that difference
  double distance_sigma = 0.0;                      // √(Δᵀ C⁻¹ Δ); NaN: not judged
  double p_value = 1.0;  // P(T² ≥ distance²) for a unit mounted as its type's are (§19.2); NaN: not judged
  bool outside = false;  // p_value below the false-alarm level
  int axis = -1;         // the angle furthest out against its σ (0 ψ, 1 ϑ, 2 γ)
  int min_units = 0;     // the options' (fewer: not judged)
  std::string advice;    // in words, for the line
};

// SPEC §19.1–§19.2: the type's distribution from the other units (made once, checked against many times).
struct TypeStatistics {
  std::string unit_type;
  int units = 0;                                // with a finite β
  Vector3d reference_rad = Vector3d::Zero();    // the first unit's β: the points are offsets from it
  RobustScatter scatter;                        // of the offsets
  Matrix3d P_sessions_rad2 = Matrix3d::Zero();  // the mean σ_β,total of the units in the estimate
  Matrix3d mounting_rad2 = Matrix3d::Zero();    // max(S − P_sessions, 0): the units' own scatter
};
TypeStatistics EstimateType(const std::string& unit_type, const std::vector<TypeUnit>& others);
// The type's robust mean β (each angle in (−π, π]), and a β less it (each angle's difference wrapped).
Vector3d TypeMeanRad(const TypeStatistics& type);
Vector3d OffsetFromTypeMeanRad(const TypeStatistics& type, const Vector3d& beta_rad);
TypeCheck CheckAgainstType(const TypeStatistics& type, const Vector3d& beta_rad, const Matrix3d& P_total_rad2,
                           const TypeCheckOptions& options = {});
// SPEC §19.2: the unit's β against the robust distribution of the others', with its own P_β,total.
TypeCheck CheckAgainstType(const std::string& unit_type, const std::vector<TypeUnit>& others,
                           const Vector3d& beta_rad, const Matrix3d& P_total_rad2,
                           const TypeCheckOptions& options = {});

// SPEC §20.1: the control charts of a type's units in stored order: each β angle's offset from the type's
// robust mean, in arcseconds ("beta_psi_arcsec", "beta_theta_arcsec", "beta_gamma_arcsec"), and, when every
// unit has one, √(tr P_β,total) ("sigma_total_arcsec"); limits from the first `baseline` units, less those
// the check of §19.2 (with `options`) puts outside the type the baseline's units make.
struct TypeChart {
  std::string series;
  IndividualsChart chart;
};
std::vector<TypeChart> MakeTypeCharts(const TypeStatistics& type, const std::vector<TypeUnit>& units,
                                      int baseline, const TypeCheckOptions& options = {});

}  // namespace astrocal
