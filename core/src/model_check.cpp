// SPEC §15: the model check of the batch estimator, its χ² tests and variance scales (model_check.h).
#include "astrocal/core/model_check.h"

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "astrocal/core/session_data.h"
#include "astrocal/core/so3.h"

namespace astrocal {

namespace {

// Lentz's continued fraction of the upper incomplete gamma for x ≥ a + 1 (Numerical Recipes §6.2):
// Q(a, x) = exp(log_prefix) · h, the h returned.
double GammaContinuedFraction(double a, double x) {
  constexpr double kTiny = 1e-300, kEps = 1e-15;
  double b = x + 1.0 - a, c = 1.0 / kTiny, d = 1.0 / b, h = d;
  for (int i = 1; i < 100000; ++i) {
    const double an = -i * (i - a);
    b += 2.0;
    d = an * d + b;
    if (std::abs(d) < kTiny) d = kTiny;
    c = b + an / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < kEps) break;
  }
  return h;
}

// ln Γ(a) without std::lgamma, which sets the global `signgam`: two solves at once (the solve pool) raced on
// it (ThreadSanitizer, the tsan preset). lgamma_r gives the sign to the caller instead.
double LogGamma(double a) {
  int sign = 0;
  return lgamma_r(a, &sign);
}

// The regularised lower incomplete gamma P(a, x): its series below a + 1, the continued fraction for
// Q = 1 − P above.
double LowerGammaRegularized(double a, double x) {
  if (!(x > 0.0)) return 0.0;
  if (!std::isfinite(x)) return 1.0;
  const double log_prefix = -x + a * std::log(x) - LogGamma(a);
  constexpr double kEps = 1e-15;
  if (x < a + 1.0) {
    double ap = a, del = 1.0 / a, sum = del;
    for (int n = 0; n < 100000 && std::abs(del) > std::abs(sum) * kEps; ++n) {
      ap += 1.0;
      del *= x / ap;
      sum += del;
    }
    return std::min(1.0, sum * std::exp(log_prefix));
  }
  return std::max(0.0, 1.0 - std::exp(log_prefix) * GammaContinuedFraction(a, x));
}

double UpperGammaRegularized(double a, double x) {
  if (!(x > 0.0)) return 1.0;
  if (x < a + 1.0) return 1.0 - LowerGammaRegularized(a, x);
  // The tail directly, so that small p-values keep their digits.
  const double log_prefix = -x + a * std::log(x) - LogGamma(a);
  return std::min(1.0, std::exp(log_prefix) * GammaContinuedFraction(a, x));
}

std::string Number(double x, int precision) {
  std::ostringstream os;
  os.precision(precision);
  os << x;
  return os.str();
}

// "3.2×": a σ factor, one decimal.
std::string Factor(double variance_scale) {
  std::ostringstream os;
  os.setf(std::ios::fixed);
  os.precision(1);
  os << std::sqrt(std::max(variance_scale, 0.0)) << "×";
  return os.str();
}

std::string GroupInWords(const ModelCheckTest& t, const DeviceDescription& d, std::string* check) {
  const std::string f = Factor(t.scale);
  const ImuSpec& imu = d.imu;
  *check = "check the IMU's datasheet";
  if (t.group == kGroupGyroMisalignment)
    return "the gyro misalignment looks " + f +
           " larger than the header's σ_φG = " + Number(imu.sigma_misalignment_rad * so3::kRadToArcsec, 3) +
           "″";
  if (t.group == kGroupGyroScaleFactor)
    return "the gyro scale factors look " + f +
           " larger than the header's σ_kG = " + Number(imu.sigma_scale_factor, 3);
  if (t.group == kGroupGyroBias)
    return "the gyro biases look " + f + " larger than the header's σ_bG = " +
           Number(imu.sigma_bias_rad_per_s * so3::kRadToDeg * 3600.0, 3) + "°/h";
  if (t.group == kGroupGyroResiduals)
    return "the gyro increments scatter " + f + " more than the header's angle random walk σ_wG = " +
           Number(imu.arw_rad_per_sqrt_s * so3::kRadToDeg * 60.0, 3) + "°/√h allows";
  if (t.group == kGroupStarResiduals) {
    *check = "check the cameras' star σ and the refraction settings";
    return "the stars scatter " + f + " more than their σ in the session";
  }
  *check = "check the star unit's stage-one calibration";
  for (const CameraSpec& c : d.cameras)
    if (CameraGroupName(c.id) == t.group)
      return "camera " + std::to_string(c.id) + "'s stage-one errors look " + f +
             " larger than the header's σ_α = " +
             Number(std::sqrt(std::max(c.P_alpha_rad2.trace(), 0.0) / 3.0) * so3::kRadToArcsec, 3) + "″";
  return t.group + " looks " + f + " larger than declared";
}

}  // namespace

std::string CameraGroupName(int camera_id) {
  return "camera_" + std::to_string(camera_id);
}

double ChiSquareCdf(double k, double x) {
  return LowerGammaRegularized(0.5 * k, 0.5 * x);
}

double ChiSquareSurvival(double k, double x) {
  return UpperGammaRegularized(0.5 * k, 0.5 * x);
}

namespace {
// The regularised incomplete beta I_x(a, b) by its continued fraction (modified Lentz), on the side of x
// where it converges fast (x < (a + 1)/(a + b + 2), else 1 − I_{1−x}(b, a)).
double BetaContinuedFraction(double a, double b, double x) {
  constexpr double kTiny = 1e-300;
  double c = 1.0, d = 1.0 - (a + b) * x / (a + 1.0);
  d = 1.0 / (std::abs(d) < kTiny ? kTiny : d);
  double h = d;
  for (int m = 1; m <= 10000; ++m) {
    for (int half = 0; half < 2; ++half) {
      const double num = half == 0 ? m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m))
                                   : -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
      d = 1.0 + num * d;
      d = 1.0 / (std::abs(d) < kTiny ? kTiny : d);
      c = 1.0 + num / c;
      if (std::abs(c) < kTiny) c = kTiny;
      h *= d * c;
      if (half == 1 && std::abs(d * c - 1.0) < 1e-15) return h;
    }
  }
  return h;
}
double IncompleteBetaRegularized(double a, double b, double x) {
  if (!(x > 0.0)) return 0.0;
  if (!(x < 1.0)) return 1.0;
  const double front =
      std::exp(std::lgamma(a + b) - std::lgamma(a) - std::lgamma(b) + a * std::log(x) + b * std::log1p(-x));
  if (x < (a + 1.0) / (a + b + 2.0)) return front * BetaContinuedFraction(a, b, x) / a;
  return 1.0 - front * BetaContinuedFraction(b, a, 1.0 - x) / b;
}
}  // namespace

double FisherSurvival(double d1, double d2, double x) {
  if (!(x > 0.0)) return 1.0;
  return IncompleteBetaRegularized(0.5 * d2, 0.5 * d1, d2 / (d2 + d1 * x));
}

double ChiSquareQuantileExact(double k, double p) {
  if (!(p > 0.0)) return 0.0;
  double lo = 0.0, hi = std::max(1.0, 2.0 * k);
  while (ChiSquareCdf(k, hi) < p && hi < 1e12) hi *= 2.0;
  for (int i = 0; i < 200 && hi - lo > 1e-10 * hi; ++i) {
    const double mid = 0.5 * (lo + hi);
    (ChiSquareCdf(k, mid) < p ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

namespace {

// A prior group's test from its sufficient statistics: T, k directions, Σr, Σr² (model_check.h). The mean of
// Σ c_i(s) χ²₁ is sA + B and its variance 2(s²Σ(1−r)² + 2sΣr(1−r) + Σr²), A = Σ(1−r) = k − Σr, B = Σr.
ModelCheckTest PriorTestFromSums(const std::string& group, double chi2, double k, double sum_r, double sum_r2,
                                 double confidence, double level) {
  ModelCheckTest t;
  t.group = group;
  if (!(k > 0.0)) return t;
  t.chi2 = chi2;
  t.dof = k;
  t.sum_r = sum_r;
  t.sum_r2 = sum_r2;
  const double seen = k - sum_r, seen2 = k - 2.0 * sum_r + sum_r2, cross = sum_r - sum_r2;
  t.p_value = ChiSquareSurvival(k, chi2);
  t.scale = std::max(0.0, (chi2 - sum_r) / seen);
  // Upper bound: P(Σ c_i(s) χ²₁ ≤ T) = 1 − confidence, Σ c_i χ²₁ ≈ g·χ²(h) (Satterthwaite).
  const auto cdf_at = [&](double s) {
    const double m1 = s * seen + sum_r, m2 = s * s * seen2 + 2.0 * s * cross + sum_r2;
    return ChiSquareCdf(m1 * m1 / m2, chi2 / (m2 / m1));
  };
  const double target = 1.0 - confidence;
  double lo = std::log(1e-6), hi = std::log(1e12);
  for (int i = 0; i < 200 && hi - lo > 1e-9; ++i) {
    const double mid = 0.5 * (lo + hi);
    (cdf_at(std::exp(mid)) > target ? lo : hi) = mid;
  }
  t.scale_upper = std::exp(0.5 * (lo + hi));
  t.failed = t.p_value < level;
  return t;
}

}  // namespace

ModelCheckTest TestPriorGroup(const ModelCheckInput::PriorGroup& g, const ModelCheckOptions& options,
                              double level) {
  ModelCheckTest t;
  t.group = g.group;
  const Eigen::Index n = g.estimate.size();
  if (n == 0 || g.prior.rows() != n || g.posterior.rows() != n) return t;
  const Eigen::MatrixXd P = 0.5 * (g.prior + g.prior.transpose());
  Eigen::LLT<Eigen::MatrixXd> llt(P);
  if (llt.info() != Eigen::Success) return t;
  const Eigen::MatrixXd Linv = llt.matrixL().solve(Eigen::MatrixXd::Identity(n, n));
  const Eigen::MatrixXd M0 = Linv * g.posterior * Linv.transpose();
  const Eigen::MatrixXd M = 0.5 * (M0 + M0.transpose());
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(M);
  const Eigen::VectorXd w = eig.eigenvectors().transpose() * (Linv * g.estimate);
  std::vector<double> r;  // the prior left, per direction seen
  std::vector<double> u;  // w_i² / (1 − r_i)
  for (Eigen::Index i = 0; i < n; ++i) {
    const double ri = std::clamp(eig.eigenvalues()[i], 0.0, 1.0);
    if (1.0 - ri < options.min_information_fraction) continue;
    r.push_back(ri);
    u.push_back(w[i] * w[i] / (1.0 - ri));
  }
  double chi2 = 0.0, sum_r = 0.0, sum_r2 = 0.0;
  for (size_t i = 0; i < r.size(); ++i) {
    chi2 += u[i];
    sum_r += r[i];
    sum_r2 += r[i] * r[i];
  }
  return PriorTestFromSums(g.group, chi2, static_cast<double>(r.size()), sum_r, sum_r2, options.confidence,
                           level);
}

bool IsImuTypeGroup(const std::string& group) {
  return group == kGroupGyroMisalignment || group == kGroupGyroScaleFactor || group == kGroupGyroBias;
}

std::string ImuTypeKey(const ImuSpec& imu) {
  std::ostringstream os;
  os.precision(6);
  os << "imu sigma_misalignment_rad=" << imu.sigma_misalignment_rad
     << " sigma_scale_factor=" << imu.sigma_scale_factor
     << " sigma_bias_rad_per_s=" << imu.sigma_bias_rad_per_s
     << " arw_rad_per_sqrt_s=" << imu.arw_rad_per_sqrt_s << " period_s=" << imu.period_s;
  return os.str();
}

std::string ImuTypeKey(const DeviceDescription& device) {
  return device.unit_type.empty() ? ImuTypeKey(device.imu) : "unit_type " + device.unit_type;
}

void ImuTypeEvidence::Add(const std::vector<ModelCheckTest>& tests) {
  bool any = false;
  for (const ModelCheckTest& t : tests) {
    if (!IsImuTypeGroup(t.group) || !(t.dof > 0.0)) continue;
    auto it = std::find_if(groups.begin(), groups.end(),
                           [&](const ModelCheckTest& g) { return g.group == t.group; });
    if (it == groups.end()) {
      groups.push_back(ModelCheckTest{});
      it = std::prev(groups.end());
      it->group = t.group;
      it->p_value = 1.0;
    }
    it->chi2 += t.chi2;
    it->dof += t.dof;
    it->sum_r += t.sum_r;
    it->sum_r2 += t.sum_r2;
    any = true;
  }
  sessions += any ? 1 : 0;  // a session without a usable gyro group adds nothing
}

ModelCheckTest TestResidualGroup(const ModelCheckInput::ResidualGroup& g, const ModelCheckOptions& options,
                                 double level) {
  ModelCheckTest t;
  t.group = g.group;
  if (!(g.dof > 0.0)) return t;
  t.chi2 = g.chi2;
  t.dof = g.dof;
  t.p_value = ChiSquareSurvival(g.dof, g.chi2);
  t.scale = g.chi2 / g.dof;
  t.scale_upper = g.chi2 / ChiSquareQuantileExact(g.dof, 1.0 - options.confidence);
  t.failed = t.p_value < level;
  return t;
}

ModelCheck RunModelCheck(const ModelCheckInput& input, const ModelCheckOptions& options,
                         const DeviceDescription& device) {
  ModelCheck out;
  out.level = options.level;
  for (const auto& g : input.priors) out.tests.push_back(TestPriorGroup(g, options, 0.0));
  for (const auto& g : input.residuals) out.tests.push_back(TestResidualGroup(g, options, 0.0));
  // The IMU type: each gyro prior group pooled with the earlier sessions' (this session's own part may be
  // empty: the type's evidence still holds for its unit).
  if (const auto& ev = options.imu_type_evidence; ev && ev->sessions > 0) {
    out.imu_type = ev->imu_type;
    out.type_sessions = ev->sessions;
    for (const ModelCheckTest& e : ev->groups) {
      ModelCheckTest own;
      for (const ModelCheckTest& t : out.tests)
        if (t.group == e.group) own = t;
      out.type_tests.push_back(PriorTestFromSums(e.group, e.chi2 + own.chi2, e.dof + own.dof,
                                                 e.sum_r + own.sum_r, e.sum_r2 + own.sum_r2,
                                                 options.type_confidence, 0.0));
    }
  }
  // Each list at its level, Bonferroni within it: the session's tests as without a type, the type's apart.
  for (auto [list, level] :
       {std::pair{&out.tests, options.level}, std::pair{&out.type_tests, options.type_level}}) {
    int count = 0;
    for (const ModelCheckTest& t : *list) count += t.dof > 0.0 ? 1 : 0;
    for (ModelCheckTest& t : *list) t.failed = t.dof > 0.0 && t.p_value < level / std::max(count, 1);
  }
  FinalizeModelCheck(out, options, device);
  return out;
}

bool IsResidualGroup(const std::string& group) {
  return group == kGroupStarResiduals || group == kGroupGyroResiduals;
}

void FinalizeModelCheck(ModelCheck& out, const ModelCheckOptions& options, const DeviceDescription& device) {
  int count = 0, type_count = 0;
  for (const ModelCheckTest& t : out.tests) count += t.dof > 0.0 ? 1 : 0;
  for (const ModelCheckTest& t : out.type_tests) type_count += t.dof > 0.0 ? 1 : 0;
  out.consistent = true;
  std::string failed, checks;
  const auto say = [&](const ModelCheckTest& t, const std::string& prefix, double confidence) {
    std::string check;
    failed += (failed.empty() ? "" : "; ") + prefix + GroupInWords(t, device, &check) +
              " (p = " + Number(t.p_value, 2) + ", " + (confidence < 0.75 ? "" : "up to ") +
              Factor(t.scale_upper) + " at " + Number(100.0 * confidence, 3) + " %)";
    if (checks.find(check) == std::string::npos) checks += (checks.empty() ? "" : "; ") + check;
  };
  for (ModelCheckTest& t : out.tests) {
    t.applied_scale = 1.0;
    if (!t.failed) continue;
    out.consistent = false;
    t.applied_scale = std::max(1.0, t.scale_upper);
    say(t, "", options.confidence);
  }
  const std::string pooled =
      "over this session and " + std::to_string(out.type_sessions) + " earlier one(s) of its IMU type, ";
  for (ModelCheckTest& t : out.type_tests) {
    t.applied_scale = 1.0;
    if (!t.failed) continue;
    out.consistent = false;
    t.applied_scale = std::max(1.0, t.scale_upper);
    say(t, pooled, options.type_confidence);
  }
  // A failed pooled group holds the evidence of many units, this one's among them: its scale replaces the
  // unit's own looser bound (SPEC §15), and the unit's own test reports the scale applied.
  for (const ModelCheckTest& p : out.type_tests)
    for (ModelCheckTest& t : out.tests)
      if (p.failed && t.failed && t.group == p.group) t.applied_scale = p.applied_scale;
  std::string tests =
      std::to_string(count) + " test(s) at " + Number(100.0 * options.level, 3) + " % together";
  if (type_count > 0)
    tests += " and " + std::to_string(type_count) + " of its IMU type at " +
             Number(100.0 * options.type_level, 3) + " %";
  if (out.consistent) {
    out.advice =
        "the header's error model agrees with the data: the co-estimated gyro constants and camera "
        "errors and the residuals pass " +
        tests +
        (out.type_tests.empty() ? std::string()
                                : " (the gyro constants pooled with " + std::to_string(out.type_sessions) +
                                      " earlier session(s) of its IMU type)");
  } else {
    out.advice = failed + (options.widen ? "; σ_β widened accordingly" : "; σ_β is NOT widened") + "; " +
                 checks + " (" + tests + ")";
  }
}

double AppliedScale(const ModelCheck& check, const std::string& group) {
  for (const ModelCheckTest& t : check.type_tests)
    if (t.group == group && t.failed) return t.applied_scale;
  for (const ModelCheckTest& t : check.tests)
    if (t.group == group) return t.applied_scale;
  return 1.0;
}

DeviceDescription WidenedDevice(const DeviceDescription& device, const ModelCheck& check) {
  DeviceDescription d = device;
  d.imu.sigma_misalignment_rad *= std::sqrt(AppliedScale(check, kGroupGyroMisalignment));
  d.imu.sigma_scale_factor *= std::sqrt(AppliedScale(check, kGroupGyroScaleFactor));
  d.imu.sigma_bias_rad_per_s *= std::sqrt(AppliedScale(check, kGroupGyroBias));
  d.imu.arw_rad_per_sqrt_s *= std::sqrt(AppliedScale(check, kGroupGyroResiduals));
  for (CameraSpec& c : d.cameras) c.P_alpha_rad2 *= AppliedScale(check, CameraGroupName(c.id));
  return d;
}

}  // namespace astrocal
