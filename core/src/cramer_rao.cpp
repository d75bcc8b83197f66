// The joint linearised model of the batch estimator (SPEC §7.4), its marginal of C with the systematics of
// §13 estimated, known or random, and the Cramér–Rao bound of a session (estimators.h).
#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <map>
#include <span>
#include <utility>
#include <vector>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/increment.h"
#include "astrocal/core/session_data.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/core/status.h"
#include "estimators_internal.h"

namespace astrocal {

namespace internal {

namespace {

// Indices of the states [C, X] and, optionally, m and δα.
std::vector<int> StateIndices(const JointModel& jm, bool with_m, bool with_a) {
  std::vector<int> idx;
  for (int i = 0; i < jm.off_m; ++i) idx.push_back(i);
  if (with_m)
    for (int i = 0; i < jm.n_m; ++i) idx.push_back(jm.off_m + i);
  if (with_a)
    for (int i = 0; i < jm.n_a; ++i) idx.push_back(jm.off_a + i);
  return idx;
}

MatrixXd Select(const MatrixXd& M, const std::vector<int>& rows, const std::vector<int>& cols) {
  MatrixXd out(rows.size(), cols.size());
  for (size_t i = 0; i < rows.size(); ++i)
    for (size_t j = 0; j < cols.size(); ++j)
      out(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = M(rows[i], cols[j]);
  return out;
}

}  // namespace

Systematics ActiveSystematics(const DeviceDescription& d) {
  Systematics s;
  s.gyro_variance = GyroConstantsVariance(d.imu);
  for (int c = 0; c < kGyroConstants; ++c)
    if (s.gyro_variance[c] > 0.0) s.gyro.push_back(c);
  for (size_t i = 0; i < d.cameras.size(); ++i)
    if (d.cameras[i].P_alpha_rad2.trace() > 0.0) s.cameras.push_back(static_cast<int>(i));
  return s;
}

MatrixXd CameraPriorInformation(const Matrix3d& P_alpha) {
  const Matrix3d P = Symmetrized(P_alpha) + 1e-9 * P_alpha.trace() * Matrix3d::Identity();
  return P.inverse();
}

std::map<int, int> EpochStates(std::span<const Increment> inc) {
  std::map<int, int> states;
  for (const Increment& n : inc) {
    states.emplace(n.from_epoch, 0);
    states.emplace(n.to_epoch, 0);
  }
  int i = 0;
  for (auto& [epoch, index] : states) index = i++;
  return states;
}

JointModel BuildJointModel(const SessionView& view, const Matrix3d& C, const std::map<int, int>& states,
                           const std::vector<Matrix3d>& X, const Systematics& sys) {
  JointModel jm;
  jm.n_x = static_cast<int>(states.size());
  jm.off_m = 3 + 3 * jm.n_x;
  jm.n_m = static_cast<int>(sys.gyro.size());
  jm.off_a = jm.off_m + jm.n_m;
  jm.n_a = 3 * static_cast<int>(sys.cameras.size());
  const int n = jm.off_a + jm.n_a;
  jm.information = MatrixXd::Zero(n, n);
  jm.prior = MatrixXd::Zero(n, n);
  // A factor touches a few column blocks: add Σ Jᵢᵀ W Jⱼ block by block, not a dense n-column product.
  using Block = std::pair<int, MatrixXd>;  // first column, the factor's Jacobian columns there
  const auto add = [&](const std::vector<Block>& blocks, const MatrixXd& W) {
    for (const Block& bi : blocks) {
      const MatrixXd WJ = W * bi.second;
      for (const Block& bj : blocks)
        jm.information.block(bj.first, bi.first, bj.second.cols(), bi.second.cols()) +=
            bj.second.transpose() * WJ;
    }
  };
  for (const auto& [epoch, s] : states) {
    const EpochAttitude& e = view.epochs[static_cast<size_t>(epoch)];
    const StarFactorJacobians f = StarFactor(X[static_cast<size_t>(s)], C, e.C_vf_to_gcrs);
    for (const CameraRows& c : EpochCameraRows(*view.device, e, sys.cameras)) {
      std::vector<Block> blocks = {{0, c.S * f.d_C}, {3 + 3 * s, c.S * f.d_X}};
      if (c.alpha_slot >= 0) blocks.push_back({jm.off_a + 3 * c.alpha_slot, c.S * c.C_cf_to_vf});
      add(blocks, MatrixXd::Identity(c.S.rows(), c.S.rows()));  // the rows are whitened already
    }
  }
  for (const Increment& inc : view.increments) {
    const int a = states.at(inc.from_epoch), b = states.at(inc.to_epoch);
    const GyroFactorJacobians f = GyroFactor(X[static_cast<size_t>(a)], X[static_cast<size_t>(b)], inc.A_imu,
                                             inc.S_imu, Eigen::Matrix<double, 12, 1>::Zero());
    std::vector<Block> blocks = {{3 + 3 * a, f.d_Xa}, {3 + 3 * b, f.d_Xb}};
    if (jm.n_m > 0) {
      MatrixXd Jm(3, jm.n_m);
      for (size_t i = 0; i < sys.gyro.size(); ++i)
        Jm.col(static_cast<Eigen::Index>(i)) = -inc.S_imu.col(sys.gyro[i]);
      blocks.push_back({jm.off_m, Jm});
    }
    add(blocks, (inc.E_white_rad2 + kGyroWhiteFloorRad2 * Matrix3d::Identity()).inverse());
  }
  for (size_t i = 0; i < sys.gyro.size(); ++i)
    jm.prior(jm.off_m + static_cast<int>(i), jm.off_m + static_cast<int>(i)) =
        1.0 / sys.gyro_variance[sys.gyro[i]];
  for (size_t i = 0; i < sys.cameras.size(); ++i)
    jm.prior.block<3, 3>(jm.off_a + 3 * static_cast<int>(i), jm.off_a + 3 * static_cast<int>(i)) =
        CameraPriorInformation(view.device->cameras[static_cast<size_t>(sys.cameras[i])].P_alpha_rad2);
  return jm;
}

MarginalC MarginalOfC(const JointModel& jm, bool estimate_m, bool estimate_a, bool systematics_random) {
  MarginalC out;
  const std::vector<int> est = StateIndices(jm, estimate_m, estimate_a);
  const MatrixXd full = jm.information + jm.prior;
  const MatrixXd L_ee = Select(full, est, est);
  Eigen::LDLT<MatrixXd> ldlt(L_ee);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 0.0)) {
    out.ok = false;
    return out;
  }
  const MatrixXd inv = ldlt.solve(MatrixXd::Identity(L_ee.rows(), L_ee.cols()));
  out.estimated = inv.topLeftCorner<3, 3>();
  if (!systematics_random) return out;
  const auto part = [&](int off, int count, const MatrixXd& P_s) {
    if (count == 0) return Matrix3d(Matrix3d::Zero());
    std::vector<int> s;
    for (int i = 0; i < count; ++i) s.push_back(off + i);
    const MatrixXd G = -(inv.topRows<3>() * Select(jm.information, est, s));  // 3 × count
    return Matrix3d(G * P_s * G.transpose());
  };
  if (!estimate_m && jm.n_m > 0) {
    std::vector<int> s;
    for (int i = 0; i < jm.n_m; ++i) s.push_back(jm.off_m + i);
    out.gyro = part(jm.off_m, jm.n_m, Select(jm.prior, s, s).inverse());
  }
  if (!estimate_a && jm.n_a > 0) {
    std::vector<int> s;
    for (int i = 0; i < jm.n_a; ++i) s.push_back(jm.off_a + i);
    out.camera = part(jm.off_a, jm.n_a, Select(jm.prior, s, s).inverse());
  }
  return out;
}

}  // namespace internal

Result<CramerRaoBound> ComputeCramerRao(const SessionView& view, const Matrix3d& C) {
  using internal::ActiveSystematics;
  using internal::BuildJointModel;
  using internal::CheckSession;
  using internal::EpochStates;
  using internal::JointModel;
  using internal::MarginalC;
  using internal::MarginalOfC;
  using internal::Systematics;
  if (Status s = CheckSession(view); !s.ok()) return s;
  const std::map<int, int> states = EpochStates(view.increments);
  std::vector<Matrix3d> X(states.size());
  for (const auto& [epoch, s] : states)
    X[static_cast<size_t>(s)] = view.epochs[static_cast<size_t>(epoch)].C_vf_to_gcrs * C.transpose();
  const Systematics sys = ActiveSystematics(*view.device);
  const JointModel jm = BuildJointModel(view, C, states, X, sys);
  const MarginalC unknown = MarginalOfC(jm, true, true, false);
  const MarginalC known = MarginalOfC(jm, false, false, false);
  if (!unknown.ok || !known.ok)
    return FailedPrecondition("the joint information of the session is singular: β is not determined");
  const Vector3d beta = so3::MatrixToEuler(C);
  CramerRaoBound out;
  out.P_beta_unknown_rad2 = ThetaToBetaCovariance(beta, unknown.estimated);
  out.P_beta_known_rad2 = ThetaToBetaCovariance(beta, known.estimated);
  return out;
}

}  // namespace astrocal
