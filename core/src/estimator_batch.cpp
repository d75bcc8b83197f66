// SPEC §7.4: the batch estimator, one factor graph over every epoch (C_VF^MF, the epochs' attitudes X_n, the
// gyro constants and the cameras' stage-one errors), robust to faulty epochs, with the total covariance of
// §13 for the constants not co-estimated (estimators.h).
#include <ceres/loss_function.h>
#include <ceres/problem.h>
#include <ceres/solver.h>
#include <ceres/types.h>

#include <Eigen/Cholesky>
#include <Eigen/Dense>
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
#include "astrocal/core/session_data.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/core/status.h"
#include "estimators_internal.h"

namespace astrocal {

Result<BetaEstimate> EstimateBatch(const SessionView& view, const EstimatorOptions& options) {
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
  using internal::MatrixXd;
  using internal::PriorCost;
  using internal::RowCount;
  using internal::SolverFailure;
  using internal::SolverOptions;
  using internal::StarCost;
  using internal::StartRotation;
  using internal::Systematics;
  using internal::VectorXd;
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
    problem.AddResidualBlock(new GyroCost(inc.A_imu, Lt, S, est.gyro), nullptr, blocks);
  }
  if (!est.gyro.empty()) {
    MatrixXd L = MatrixXd::Zero(m.size(), m.size());
    for (size_t i = 0; i < est.gyro.size(); ++i)
      L(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(i)) =
          1.0 / std::sqrt(all.gyro_variance[est.gyro[i]]);
    problem.AddResidualBlock(new PriorCost(L), nullptr, m.data());
  }
  if (!est.cameras.empty()) {
    MatrixXd L = MatrixXd::Zero(alpha.size(), alpha.size());
    for (size_t i = 0; i < est.cameras.size(); ++i) {
      const MatrixXd info =
          CameraPriorInformation(d.cameras[static_cast<size_t>(est.cameras[i])].P_alpha_rad2);
      Eigen::LLT<MatrixXd> llt(info);
      L.block<3, 3>(3 * static_cast<Eigen::Index>(i), 3 * static_cast<Eigen::Index>(i)) = llt.matrixU();
    }
    problem.AddResidualBlock(new PriorCost(L), nullptr, alpha.data());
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

}  // namespace astrocal
