// SPEC §7.4 (estimators beyond the paper's) and §13 (the total covariance): the dispatcher and what every
// estimator shares; see estimators.h. The pieces: rotation_manifold.cpp (Ceres on the rotation), factors.cpp,
// cramer_rao.cpp (the joint model), systematic_budget.cpp (§13), hand_eye.cpp (the start),
// estimator_weighted.cpp and estimator_batch.cpp.
#include "astrocal/core/estimators.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <optional>
#include <span>
#include <sstream>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "astrocal/core/estimator.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/status.h"
#include "estimators_internal.h"
#include "number_text.h"

namespace astrocal {

using internal::NumberText;

double ChiSquareQuantile(double k, double z) {
  const double a = 2.0 / (9.0 * k);
  return k * std::pow(1.0 - a + z * std::sqrt(a), 3);
}

const char* EstimatorKindName(EstimatorKind kind) {
  switch (kind) {
    case EstimatorKind::kPaper:
      return "paper";
    case EstimatorKind::kWeighted:
      return "weighted";
    case EstimatorKind::kRobust:
      return "robust";
    case EstimatorKind::kBatch:
      return "batch";
  }
  return "unknown";
}

std::optional<EstimatorKind> ParseEstimatorKind(std::string_view name) {
  for (EstimatorKind k : kEstimatorKinds)
    if (name == EstimatorKindName(k)) return k;
  return std::nullopt;
}

std::vector<std::string> EstimatorKindNames() {
  std::vector<std::string> names;
  for (EstimatorKind k : kEstimatorKinds) names.emplace_back(EstimatorKindName(k));
  return names;
}

std::string EstimatorKindChoices() {
  std::string out;
  for (size_t i = 0; i < kEstimatorKinds.size(); ++i) {
    if (i > 0) out += i + 1 == kEstimatorKinds.size() ? " or " : ", ";
    out += EstimatorKindName(kEstimatorKinds[i]);
  }
  return out;
}

Status EstimatorOptions::Validate() const {
  if (Status s = gauss_newton.Validate(); !s.ok()) return s;
  if (max_iterations < 1 || max_iterations > 10000)
    return InvalidArgument("estimator max_iterations must be in [1, 10000]");
  if (!(robust_scale > 0.0 && std::isfinite(robust_scale)))
    return InvalidArgument("robust_scale must be positive");
  if (!(outlier_chi2 > 0.0 && std::isfinite(outlier_chi2)))
    return InvalidArgument("outlier_chi2 must be positive");
  const ModelCheckOptions& mc = model_check;
  if (!(mc.level > 0.0 && mc.level < 1.0)) return InvalidArgument("model_check level must be in (0, 1)");
  if (!(mc.confidence > 0.0 && mc.confidence < 1.0))
    return InvalidArgument("model_check confidence must be in (0, 1)");
  if (!(mc.min_information_fraction > 0.0 && mc.min_information_fraction < 1.0))
    return InvalidArgument("model_check min_information_fraction must be in (0, 1)");
  if (start_C_vf_to_mf && !start_C_vf_to_mf->allFinite())
    return InvalidArgument("start rotation is not finite");
  return Status::Ok();
}

namespace internal {

void FillResiduals(std::span<const Increment> inc, BetaEstimate& out) {
  out.residuals_rad.resize(inc.size());
  Vector3d var = Vector3d::Zero();
  for (size_t n = 0; n < inc.size(); ++n) {
    out.residuals_rad[n] = IncrementResidual(inc[n].A_imu, inc[n].A_avu, out.C_vf_to_mf);
    var += out.residuals_rad[n].cwiseAbs2();
  }
  out.residual_sigma_rad = (var / static_cast<double>(std::max<size_t>(inc.size(), 1))).cwiseSqrt();
}

Status CheckSession(const SessionView& view) {
  if (view.device == nullptr) return InvalidArgument("the estimator needs the device description");
  if (view.increments.size() < 2)
    return InvalidArgument("only " + std::to_string(view.increments.size()) +
                           " usable increment(s): the estimator needs at least 2 (3 epochs)");
  for (const Increment& n : view.increments)
    if (n.from_epoch < 0 || n.to_epoch >= static_cast<int>(view.epochs.size()) || n.from_epoch >= n.to_epoch)
      return InvalidArgument("increment " + std::to_string(n.from_epoch_n) + "→" +
                             std::to_string(n.to_epoch_n) + " refers to epochs the session does not have");
  return Status::Ok();
}

double ChiSquareQuantile999(int k) {
  if (k == 3) return kChiSquare3Quantile999;
  return ChiSquareQuantile(std::max(k, 1), kNormalQuantile999);
}

std::string Fmt(double x) {
  return NumberText(x, 4);
}

}  // namespace internal

namespace {
Result<BetaEstimate> EstimateOfKind(const SessionView& view, const EstimatorOptions& options) {
  using internal::CheckSession;
  switch (options.kind) {
    case EstimatorKind::kPaper: {
      if (Status s = CheckSession(view); !s.ok()) return s;
      Result<BetaEstimate> est = EstimatePaper(view.increments, options.gauss_newton);
      if (!est.ok()) return est;
      BetaEstimate out = std::move(est).value();
      AddPaperSystematics(view, out);
      return out;
    }
    case EstimatorKind::kWeighted:
      return EstimateWeighted(view, options, false);
    case EstimatorKind::kRobust:
      return EstimateWeighted(view, options, true);
    case EstimatorKind::kBatch:
      return EstimateBatch(view, options);
  }
  return InvalidArgument("unknown estimator");
}
}  // namespace

Result<BetaEstimate> Estimate(const SessionView& view, const EstimatorOptions& options) {
  Result<BetaEstimate> est = EstimateOfKind(view, options);
  if (!est.ok()) return est;
  // The Euler angles of SPEC §1 are singular at ϑ = ±90° (ψ and γ turn about the same axis): there P_β has no
  // finite value, and a calibration with an infinite σ must not be stored.
  if (!(est->P_beta_rad2.allFinite() && est->P_beta_total_rad2.allFinite()) ||
      std::abs(std::cos(est->beta_rad[1])) < 1e-6) {
    return FailedPrecondition(
        std::string(EstimatorKindName(options.kind)) +
        ": β's pitch ϑ = " + NumberText(est->beta_rad[1] * so3::kRadToDeg, 4) +
        "° is at the ±90° singularity of the Euler angles (SPEC §1): ψ and γ, and P_β, are "
        "not defined there; mount the star unit on the IMU in another orientation");
  }
  return est;
}

}  // namespace astrocal
