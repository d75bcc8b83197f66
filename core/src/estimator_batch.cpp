// SPEC §7.4: the batch estimator, one factor graph over every epoch (C_VF^MF, the epochs' attitudes X_n, the
// gyro constants and the cameras' stage-one errors), robust to faulty epochs, with the total covariance of
// §13 for the constants not co-estimated (estimators.h); then the model check of §15 (model_check.h): the
// groups that fail are widened and the graph solved again.
#include <ceres/loss_function.h>
#include <ceres/problem.h>
#include <ceres/solver.h>
#include <ceres/types.h>

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/model_check.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/core/status.h"
#include "estimators_internal.h"

namespace astrocal {

namespace {

using internal::MatrixXd;
using internal::Systematics;
using internal::VectorXd;

// What the model check (SPEC §15) reads off the solved graph: its residual blocks by group and where the
// co-estimated constants sit among the columns [C, X_n…, m, δα].
struct GraphLayout {
  std::vector<ceres::ResidualBlockId> stars, gyro, priors;
  std::vector<double*> order;
  int off_m = 0, off_a = 0;
};

ModelCheckInput CheckInputOf(ceres::Problem& problem, const GraphLayout& g, const Systematics& est,
                             const Systematics& all, const VectorXd& m, const VectorXd& alpha,
                             const DeviceDescription& d, bool* ok);

Result<BetaEstimate> SolveGraph(const SessionView& view, const EstimatorOptions& options,
                                ModelCheckInput* check_input) {
  using internal::ActiveSystematics;
  using internal::BuildJointModel;
  using internal::CameraPriorInformation;
  using internal::CameraRows;
  using internal::CheckSession;
  using internal::ChiSquareQuantile999;
  using internal::EpochCameraRows;
  using internal::EpochStates;
  using internal::FillResiduals;
  using internal::FillSummary;
  using internal::GyroCost;
  using internal::JointModel;
  using internal::kGyroWhiteFloorRad2;
  using internal::LeadingTangentCovariance;
  using internal::LeftRotationManifold;
  using internal::MarginalC;
  using internal::MarginalOfC;
  using internal::PriorCost;
  using internal::RowCount;
  using internal::SolverFailure;
  using internal::SolverOptions;
  using internal::StarCost;
  using internal::StartRotation;
  using internal::WhiteningFromCovariance;
  const char* name = EstimatorKindName(EstimatorKind::kBatch);
  if (Status s = options.Validate(); !s.ok()) return s;
  if (Status s = CheckSession(view); !s.ok()) return s;
  Result<Matrix3d> start = StartRotation(view, options);
  if (!start.ok()) return start.status();
  const Matrix3d C0 = start.value();
  const DeviceDescription& d = *view.device;
  const Systematics all = ActiveSystematics(d);
  Systematics est = all;
  if (!options.batch_gyro_constants) est.gyro.clear();
  if (!options.batch_camera_errors) est.cameras.clear();

  const std::map<int, int> states = EpochStates(view.increments);
  std::vector<Vector4d> qX(states.size());
  for (const auto& [epoch, s] : states)
    qX[static_cast<size_t>(s)] =
        so3::MatrixToQuat(view.epochs[static_cast<size_t>(epoch)].C_vf_to_gcrs * C0.transpose());
  Vector4d qC = so3::MatrixToQuat(C0);
  VectorXd m = VectorXd::Zero(static_cast<Eigen::Index>(est.gyro.size()));
  VectorXd alpha = VectorXd::Zero(3 * static_cast<Eigen::Index>(est.cameras.size()));

  ceres::Problem::Options po;
  po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(po);
  LeftRotationManifold manifold;
  struct StarBlock {
    int epoch;
    ceres::ResidualBlockId id;
    double threshold;  // χ²_k(0.999) of its k rows
  };
  std::vector<StarBlock> star_blocks;
  GraphLayout layout;
  for (const auto& [epoch, s] : states) {
    const EpochAttitude& e = view.epochs[static_cast<size_t>(epoch)];
    std::vector<double*> blocks = {qX[static_cast<size_t>(s)].data(), qC.data()};
    if (!est.cameras.empty()) blocks.push_back(alpha.data());
    std::vector<CameraRows> rows = EpochCameraRows(d, e, est.cameras);
    const double threshold = ChiSquareQuantile999(RowCount(rows));
    ceres::LossFunction* loss = options.batch_robust ? new ceres::HuberLoss(std::sqrt(threshold)) : nullptr;
    const ceres::ResidualBlockId id = problem.AddResidualBlock(
        new StarCost(e.C_vf_to_gcrs, std::move(rows), static_cast<int>(est.cameras.size())), loss, blocks);
    star_blocks.push_back({epoch, id, threshold});
  }
  for (const Increment& inc : view.increments) {
    MatrixXd S(3, est.gyro.size());
    for (size_t i = 0; i < est.gyro.size(); ++i)
      S.col(static_cast<Eigen::Index>(i)) = inc.S_imu.col(est.gyro[i]);
    const Matrix3d Lt = WhiteningFromCovariance(inc.E_white_rad2, kGyroWhiteFloorRad2);
    std::vector<double*> blocks = {qX[static_cast<size_t>(states.at(inc.from_epoch))].data(),
                                   qX[static_cast<size_t>(states.at(inc.to_epoch))].data()};
    if (!est.gyro.empty()) blocks.push_back(m.data());
    layout.gyro.push_back(
        problem.AddResidualBlock(new GyroCost(inc.A_imu, Lt, S, est.gyro), nullptr, blocks));
  }
  if (!est.gyro.empty()) {
    MatrixXd L = MatrixXd::Zero(m.size(), m.size());
    for (size_t i = 0; i < est.gyro.size(); ++i)
      L(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(i)) =
          1.0 / std::sqrt(all.gyro_variance[est.gyro[i]]);
    layout.priors.push_back(problem.AddResidualBlock(new PriorCost(L), nullptr, m.data()));
  }
  if (!est.cameras.empty()) {
    MatrixXd L = MatrixXd::Zero(alpha.size(), alpha.size());
    for (size_t i = 0; i < est.cameras.size(); ++i) {
      const MatrixXd info =
          CameraPriorInformation(d.cameras[static_cast<size_t>(est.cameras[i])].P_alpha_rad2);
      Eigen::LLT<MatrixXd> llt(info);
      L.block<3, 3>(3 * static_cast<Eigen::Index>(i), 3 * static_cast<Eigen::Index>(i)) = llt.matrixU();
    }
    layout.priors.push_back(problem.AddResidualBlock(new PriorCost(L), nullptr, alpha.data()));
  }
  problem.SetManifold(qC.data(), &manifold);
  for (Vector4d& q : qX) problem.SetManifold(q.data(), &manifold);

  ceres::Solver::Summary summary;
  ceres::Solve(SolverOptions(options.max_iterations, true), &problem, &summary);
  double solver_time_s = summary.total_time_in_seconds;  // Ceres' own clock, summed over the solves
  if (summary.termination_type != ceres::CONVERGENCE) return SolverFailure(name, summary);

  BetaEstimate out;
  out.estimator = name;
  // Faulty epochs: star residuals beyond χ²_k(0.999) at the (Huber) solution. Their stars are then left
  // out and the graph solved again: the Huber loss bounds a fault's pull, leaving it out removes it (their
  // attitudes stay in the graph, carried by the gyro between their neighbours).
  std::vector<int> faulty_epochs;
  int misfit_epochs = 0;
  if (options.batch_robust) {
    for (const StarBlock& b : star_blocks) {
      double cost = 0.0;
      problem.EvaluateResidualBlock(b.id, false, &cost, nullptr, nullptr);  // ½|r|², without the loss
      if (2.0 * cost > b.threshold) faulty_epochs.push_back(b.epoch);
    }
    // Faults are a minority: when most epochs disagree with the gyro, the error model does not fit the
    // session (refraction left in, a wrong σ): nothing is left out, the Huber solution stands, and the
    // summary says so.
    if (2 * faulty_epochs.size() >= star_blocks.size()) {
      misfit_epochs = static_cast<int>(faulty_epochs.size());
      faulty_epochs.clear();
    }
    if (!faulty_epochs.empty()) {
      for (const StarBlock& b : star_blocks)
        if (std::find(faulty_epochs.begin(), faulty_epochs.end(), b.epoch) != faulty_epochs.end())
          problem.RemoveResidualBlock(b.id);
      ceres::Solve(SolverOptions(options.max_iterations, true), &problem, &summary);
      solver_time_s += summary.total_time_in_seconds;
      if (summary.termination_type != ceres::CONVERGENCE) return SolverFailure(name, summary);
    }
  }
  for (size_t n = 0; n < view.increments.size(); ++n) {
    const Increment& inc = view.increments[n];
    for (int f : faulty_epochs)
      if (inc.from_epoch == f || inc.to_epoch == f) {
        out.outliers.push_back(static_cast<int>(n));
        break;
      }
  }
  out.C_vf_to_mf = so3::QuatToMatrix(qC.normalized());
  out.beta_rad = so3::MatrixToEuler(out.C_vf_to_mf);
  FillSummary(summary, out.summary);
  out.summary.solver_time_s = solver_time_s;
  out.summary.epochs = static_cast<int>(states.size());
  out.summary.gyro_constants_estimated = static_cast<int>(m.size());
  out.summary.cameras_estimated = static_cast<int>(est.cameras.size());
  out.summary.misfit_epochs = misfit_epochs;
  FillResiduals(view.increments, out);
  if (!est.gyro.empty()) {
    out.gyro_constants = VectorXd::Zero(kGyroConstants);
    for (size_t i = 0; i < est.gyro.size(); ++i)
      out.gyro_constants[est.gyro[i]] = m[static_cast<Eigen::Index>(i)];
  }
  if (!est.cameras.empty()) {
    out.camera_errors_rad.assign(d.cameras.size(), Vector3d::Zero());
    for (size_t i = 0; i < est.cameras.size(); ++i)
      out.camera_errors_rad[static_cast<size_t>(est.cameras[i])] =
          alpha.segment<3>(3 * static_cast<Eigen::Index>(i));
  }

  std::vector<double*> order = {qC.data()};
  for (Vector4d& q : qX) order.push_back(q.data());
  if (!est.gyro.empty()) order.push_back(m.data());
  if (!est.cameras.empty()) order.push_back(alpha.data());
  const std::optional<Matrix3d> P_theta_or = LeadingTangentCovariance(problem, order);
  if (check_input != nullptr && P_theta_or) {
    for (const StarBlock& b : star_blocks)
      if (std::find(faulty_epochs.begin(), faulty_epochs.end(), b.epoch) == faulty_epochs.end())
        layout.stars.push_back(b.id);
    layout.order = order;
    layout.off_m = 3 + 3 * static_cast<int>(qX.size());
    layout.off_a = layout.off_m + static_cast<int>(m.size());
    bool ok = false;
    *check_input = CheckInputOf(problem, layout, est, all, m, alpha, d, &ok);
    if (!ok) *check_input = ModelCheckInput{};
  }
  if (!P_theta_or)
    return Status(StatusCode::kFailedPrecondition,
                  std::string(name) +
                      ": the covariance of C_VF^MF cannot be computed (the session does not determine it)");
  const Matrix3d P_theta = *P_theta_or;
  out.P_beta_rad2 = ThetaToBetaCovariance(out.beta_rad, P_theta);
  // Constants not co-estimated stay in the systematic budget: their effect through the linearised model.
  Matrix3d total_theta = P_theta;
  if (est.gyro.size() != all.gyro.size() || est.cameras.size() != all.cameras.size()) {
    std::vector<Matrix3d> X(qX.size());
    for (size_t i = 0; i < qX.size(); ++i) X[i] = so3::QuatToMatrix(qX[i].normalized());
    const JointModel jm = BuildJointModel(view, out.C_vf_to_mf, states, X, all);
    const MarginalC mc = MarginalOfC(jm, options.batch_gyro_constants, options.batch_camera_errors, true);
    out.P_beta_gyro_rad2 = ThetaToBetaCovariance(out.beta_rad, mc.gyro);
    out.P_beta_camera_rad2 = ThetaToBetaCovariance(out.beta_rad, mc.camera);
    total_theta += mc.gyro + mc.camera;
  }
  out.P_beta_total_rad2 = ThetaToBetaCovariance(out.beta_rad, total_theta);
  // In words and counts, never a time (the solver's time is summary.solver_time_s).
  out.summary.message = std::string(name) + ": " + out.summary.message + " (" +
                        std::to_string(out.summary.epochs) + " epochs, " +
                        std::to_string(out.summary.gyro_constants_estimated) + " gyro constants and " +
                        std::to_string(out.summary.cameras_estimated) + " cameras co-estimated)";
  if (misfit_epochs > 0)
    out.summary.message +=
        "; " + std::to_string(misfit_epochs) + " of " + std::to_string(star_blocks.size()) +
        " epochs' stars disagree with the gyro beyond χ²(0.999): the error model does not fit "
        "this session (refraction, σ of the stars?); none was left out";
  return out;
}

ModelCheckInput CheckInputOf(ceres::Problem& problem, const GraphLayout& g, const Systematics& est,
                             const Systematics& all, const VectorXd& m, const VectorXd& alpha,
                             const DeviceDescription& d, bool* ok) {
  *ok = false;
  ModelCheckInput in;
  std::vector<ceres::ResidualBlockId> blocks = g.stars;
  blocks.insert(blocks.end(), g.gyro.begin(), g.gyro.end());
  blocks.insert(blocks.end(), g.priors.begin(), g.priors.end());
  const auto rows_of = [&](const std::vector<ceres::ResidualBlockId>& ids) {
    int n = 0;
    for (ceres::ResidualBlockId id : ids) n += problem.GetCostFunctionForResidualBlock(id)->num_residuals();
    return n;
  };
  const int star_rows = rows_of(g.stars), gyro_rows = rows_of(g.gyro), prior_rows = rows_of(g.priors);
  ceres::Problem::EvaluateOptions eo;
  eo.parameter_blocks = g.order;
  eo.residual_blocks = blocks;
  eo.apply_loss_function = false;  // the plain whitened residuals of the model
  eo.num_threads = 1;
  std::vector<double> r;
  ceres::CRSMatrix crs;
  double cost = 0.0;
  if (!problem.Evaluate(eo, &cost, &r, nullptr, &crs)) return in;
  std::vector<Eigen::Triplet<double>> entries;
  for (int row = 0; row < crs.num_rows; ++row)
    for (int k = crs.rows[static_cast<size_t>(row)]; k < crs.rows[static_cast<size_t>(row) + 1]; ++k)
      entries.emplace_back(row, crs.cols[static_cast<size_t>(k)], crs.values[static_cast<size_t>(k)]);
  Eigen::SparseMatrix<double, Eigen::RowMajor> J(crs.num_rows, crs.num_cols);
  J.setFromTriplets(entries.begin(), entries.end());
  const Eigen::SparseMatrix<double> H = Eigen::SparseMatrix<double>(J.transpose()) * J;
  const Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(H);
  if (ldlt.info() != Eigen::Success) return in;
  // tr(H⁻¹ J_gᵀJ_g) of a block of rows, in chunks of columns; the stars' is what is left of tr(H⁻¹H) = n.
  const auto leverage = [&](int first, int count) {
    double tr = 0.0;
    for (int c = 0; c < count; c += 64) {
      const int w = std::min(64, count - c);
      const MatrixXd B = MatrixXd(Eigen::SparseMatrix<double>(J.middleRows(first + c, w)).transpose());
      tr += B.cwiseProduct(ldlt.solve(B)).sum();
    }
    return tr;
  };
  const double lev_gyro = leverage(star_rows, gyro_rows),
               lev_prior = leverage(star_rows + gyro_rows, prior_rows);
  const double lev_star = static_cast<double>(crs.num_cols) - lev_gyro - lev_prior;
  const auto chi2 = [&](int first, int count) {
    double s = 0.0;
    for (int i = first; i < first + count; ++i) s += r[static_cast<size_t>(i)] * r[static_cast<size_t>(i)];
    return s;
  };
  in.residuals.push_back({kGroupStarResiduals, chi2(0, star_rows), star_rows - lev_star});
  in.residuals.push_back({kGroupGyroResiduals, chi2(star_rows, gyro_rows), gyro_rows - lev_gyro});
  // The posterior columns of the constants: H⁻¹ at the columns from off_m on.
  // Nothing co-estimated: no columns to solve for (Eigen's solve of an empty right-hand side offsets a null
  // pointer, which UBSan rightly reports).
  const int n_const = static_cast<int>(m.size() + alpha.size());
  MatrixXd cov(0, 0);
  if (n_const > 0) {
    MatrixXd unit = MatrixXd::Zero(crs.num_cols, n_const);
    for (int i = 0; i < n_const; ++i) unit(g.off_m + i, i) = 1.0;
    cov = ldlt.solve(unit).middleRows(g.off_m, n_const);  // n_const × n_const
  }
  if (!cov.allFinite()) return in;
  const std::pair<const char*, std::pair<int, int>> gyro_groups[] = {
      {kGroupGyroMisalignment, {0, 6}}, {kGroupGyroScaleFactor, {6, 9}}, {kGroupGyroBias, {9, 12}}};
  for (const auto& [name, range] : gyro_groups) {
    std::vector<int> idx;
    for (size_t i = 0; i < est.gyro.size(); ++i)
      if (est.gyro[i] >= range.first && est.gyro[i] < range.second) idx.push_back(static_cast<int>(i));
    if (idx.empty()) continue;
    const auto k = static_cast<Eigen::Index>(idx.size());
    ModelCheckInput::PriorGroup pg{name, VectorXd(k), MatrixXd::Zero(k, k), MatrixXd(k, k)};
    for (Eigen::Index a = 0; a < k; ++a) {
      pg.estimate[a] = m[idx[static_cast<size_t>(a)]];
      pg.prior(a, a) = all.gyro_variance[est.gyro[static_cast<size_t>(idx[static_cast<size_t>(a)])]];
      for (Eigen::Index b = 0; b < k; ++b)
        pg.posterior(a, b) = cov(idx[static_cast<size_t>(a)], idx[static_cast<size_t>(b)]);
    }
    in.priors.push_back(std::move(pg));
  }
  for (size_t i = 0; i < est.cameras.size(); ++i) {
    const auto o = static_cast<Eigen::Index>(m.size() + 3 * i);
    const CameraSpec& c = d.cameras[static_cast<size_t>(est.cameras[i])];
    in.priors.push_back({CameraGroupName(c.id), alpha.segment<3>(3 * static_cast<Eigen::Index>(i)),
                         internal::CameraPriorInformation(c.P_alpha_rad2).inverse(), cov.block(o, o, 3, 3)});
  }
  *ok = true;
  return in;
}

// The session under the widened model (SPEC §15): the device's priors, and the noise of the stars and the
// gyro increments by their groups' applied scales (only what the batch reads: W_i, g_i, P_avu, E_white).
struct WidenedSession {
  DeviceDescription device;
  std::vector<EpochAttitude> epochs;
  std::vector<Increment> increments;
  SessionView view() const { return {&device, epochs, increments}; }
};

WidenedSession Widen(const SessionView& view, const ModelCheck& check) {
  WidenedSession w{WidenedDevice(*view.device, check),
                   std::vector<EpochAttitude>(view.epochs.begin(), view.epochs.end()),
                   std::vector<Increment>(view.increments.begin(), view.increments.end())};
  if (const double s = AppliedScale(check, kGroupStarResiduals); s != 1.0) {
    for (EpochAttitude& e : w.epochs) {
      for (Matrix3d& W : e.W_camera) W /= s;
      for (Vector3d& gi : e.g_camera) gi /= s;
      e.P_avu_rad2 += (s - 1.0) * e.P_avu_white_rad2;
      e.P_avu_white_rad2 *= s;
    }
  }
  if (const double s = AppliedScale(check, kGroupGyroResiduals); s != 1.0) {
    for (Increment& inc : w.increments) {
      inc.E_imu_rad2 += (s - 1.0) * inc.E_white_rad2;
      inc.E_white_rad2 *= s;
    }
  }
  return w;
}

std::string SigmaText(const Matrix3d& P_beta_rad2) {
  const Vector3d s = SigmaOf(P_beta_rad2) * so3::kRadToArcsec;
  return internal::Fmt(s[0]) + ", " + internal::Fmt(s[1]) + ", " + internal::Fmt(s[2]) + "″";
}

}  // namespace

Result<BetaEstimate> EstimateBatch(const SessionView& view, const EstimatorOptions& options) {
  const ModelCheckOptions& mo = options.model_check;
  ModelCheckInput input;
  Result<BetaEstimate> first = SolveGraph(view, options, mo.enabled ? &input : nullptr);
  if (!first.ok() || !mo.enabled) return first;
  BetaEstimate out = std::move(first).value();
  const DeviceDescription& d = *view.device;
  ModelCheck check = RunModelCheck(input, mo, d);
  check.imu_type = ImuTypeKey(d);  // the key under which this session's evidence is pooled (SPEC §15)
  check.declared_C_vf_to_mf = out.C_vf_to_mf;
  check.declared_P_beta_total_rad2 = out.P_beta_total_rad2;
  if (input.priors.empty() && input.residuals.empty())
    check.advice = "the model check could not be computed (the linearised solve is singular)";
  if (check.consistent || !mo.widen) {
    out.model_check = std::move(check);
    return out;
  }
  // Systematics first: a prior that is too narrow also shows in the residuals (the data it cannot absorb),
  // so when a prior group failed, the residual groups are tested again on the solve with it widened.
  bool prior_failed = false;
  for (const ModelCheckTest& t : check.tests) prior_failed |= t.failed && !IsResidualGroup(t.group);
  for (const ModelCheckTest& t : check.type_tests) prior_failed |= t.failed;
  std::string failure;
  if (prior_failed) {
    ModelCheck priors_only = check;
    for (ModelCheckTest& t : priors_only.tests)
      if (IsResidualGroup(t.group)) t.failed = false;
    FinalizeModelCheck(priors_only, mo, d);
    const WidenedSession w = Widen(view, priors_only);
    ModelCheckInput again;
    Result<BetaEstimate> second = SolveGraph(w.view(), options, &again);
    if (second.ok()) {
      const ModelCheck c2 = RunModelCheck(again, mo, d);
      bool residual_failed = false;
      for (ModelCheckTest& t : check.tests)
        if (IsResidualGroup(t.group))
          for (const ModelCheckTest& t2 : c2.tests)
            if (t2.group == t.group) {
              t = t2;
              residual_failed |= t.failed;
            }
      FinalizeModelCheck(check, mo, d);
      if (!residual_failed) {
        out = std::move(second).value();
        check.widened = true;
      }
    } else {
      failure = second.status().message();
    }
  }
  if (!check.widened && failure.empty()) {
    const WidenedSession w = Widen(view, check);
    Result<BetaEstimate> widened = SolveGraph(w.view(), options, nullptr);
    if (widened.ok()) {
      out = std::move(widened).value();
      check.widened = true;
    } else {
      failure = widened.status().message();
    }
  }
  if (check.widened)
    check.advice += "; σ_β,total (ψ, ϑ, γ) " + SigmaText(check.declared_P_beta_total_rad2) +
                    " under the header's model, " + SigmaText(out.P_beta_total_rad2) + " widened";
  else
    check.advice += "; the widened solve failed (" + failure + "): β and σ_β are those of the header's model";
  out.model_check = std::move(check);
  return out;
}

}  // namespace astrocal
