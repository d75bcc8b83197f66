// SPEC §7.4 (estimators beyond the paper's) and §13 (the total covariance); see estimators.h.
#include "astrocal/core/estimators.h"

#include <ceres/ceres.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <optional>
#include <sstream>

#include "astrocal/core/gyro.h"
#include "astrocal/core/so3.h"

namespace astrocal {

using Matrix34 = Eigen::Matrix<double, 3, 4>;
using Matrix43 = Eigen::Matrix<double, 4, 3>;
using Eigen::Matrix4d;
using Eigen::MatrixXd;
using Eigen::VectorXd;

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
  for (EstimatorKind k :
       {EstimatorKind::kPaper, EstimatorKind::kWeighted, EstimatorKind::kRobust, EstimatorKind::kBatch})
    if (name == EstimatorKindName(k)) return k;
  return std::nullopt;
}

Status EstimatorOptions::Validate() const {
  if (Status s = gauss_newton.Validate(); !s.ok()) return s;
  if (max_iterations < 1 || max_iterations > 10000)
    return InvalidArgument("estimator max_iterations must be in [1, 10000]");
  if (!(robust_scale > 0.0 && std::isfinite(robust_scale)))
    return InvalidArgument("robust_scale must be positive");
  if (!(outlier_chi2 > 0.0 && std::isfinite(outlier_chi2)))
    return InvalidArgument("outlier_chi2 must be positive");
  if (start_C_vf_to_mf && !start_C_vf_to_mf->allFinite())
    return InvalidArgument("start rotation is not finite");
  return Status::Ok();
}

namespace {

// p ∘ q = L(p)·q = R(q)·p for Hamilton quaternions [q0, q1, q2, q3].
Matrix4d QuatLeftMatrix(const Vector4d& p) {
  Matrix4d L;
  L << p[0], -p[1], -p[2], -p[3],  //
      p[1], p[0], -p[3], p[2],     //
      p[2], p[3], p[0], -p[1],     //
      p[3], -p[2], p[1], p[0];
  return L;
}
Matrix4d QuatRightMatrix(const Vector4d& q) {
  Matrix4d R;
  R << q[0], -q[1], -q[2], -q[3],  //
      q[1], q[0], q[3], -q[2],     //
      q[2], -q[3], q[0], q[1],     //
      q[3], q[2], -q[1], q[0];
  return R;
}

// ∂δ/∂q for q ← Exp(δ)∘q at δ = 0 (the pseudo-inverse of the manifold's PlusJacobian): 2·[0 I]·R(q)ᵀ.
Matrix34 TangentFromAmbient(const Vector4d& q) {
  return 2.0 * QuatRightMatrix(q).transpose().bottomRows<3>();
}

// The rotation manifold with the project's left error (SPEC §1: θ_clb is a left rotation in MF):
// Plus(q, δ) = Exp(δ)∘q, δ a rotation vector (the full angle, unlike ceres::QuaternionManifold's half angle).
class LeftRotationManifold final : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 4; }
  int TangentSize() const override { return 3; }
  bool Plus(const double* x, const double* delta, double* out) const override {
    Vector4d q =
        so3::QuatMultiply(so3::QuatExp(Eigen::Map<const Vector3d>(delta)), Eigen::Map<const Vector4d>(x));
    Eigen::Map<Vector4d> out_map(out);
    out_map = q.normalized();
    return true;
  }
  bool PlusJacobian(const double* x, double* jacobian) const override {
    const Matrix43 J = 0.5 * QuatRightMatrix(Eigen::Map<const Vector4d>(x)).rightCols<3>();
    Eigen::Map<Eigen::Matrix<double, 4, 3, Eigen::RowMajor>> jacobian_map(jacobian);
    jacobian_map = J;
    return true;
  }
  bool Minus(const double* y, const double* x, double* out) const override {
    const Vector4d d =
        so3::QuatMultiply(Eigen::Map<const Vector4d>(y), so3::QuatConjugate(Eigen::Map<const Vector4d>(x)));
    Eigen::Map<Vector3d> out_map(out);
    out_map = so3::Log(so3::QuatToMatrix(d.normalized()));
    return true;
  }
  bool MinusJacobian(const double* x, double* jacobian) const override {
    Eigen::Map<Eigen::Matrix<double, 3, 4, Eigen::RowMajor>> jacobian_map(jacobian);
    jacobian_map = TangentFromAmbient(Eigen::Map<const Vector4d>(x));
    return true;
  }
};

Vector4d QuatOf(const double* q) {
  return Eigen::Map<const Vector4d>(q).normalized();
}

// Upper factor Lᵀ of W = L Lᵀ, so that |Lᵀ r|² = rᵀ W r.
Matrix3d WhiteningFromInformation(const Matrix3d& W) {
  Eigen::LLT<Matrix3d> llt(0.5 * (W + W.transpose()));
  return llt.matrixU();
}
Matrix3d WhiteningFromCovariance(const Matrix3d& P, double floor_rad2) {
  const Matrix3d Pf = 0.5 * (P + P.transpose()) + floor_rad2 * Matrix3d::Identity();
  return WhiteningFromInformation(Pf.inverse());
}

template <int Rows, int Cols>
void StoreRowMajor(const Eigen::Matrix<double, Rows, Cols>& m, double* out) {
  Eigen::Map<Eigen::Matrix<double, Rows, Cols, Eigen::RowMajor>>(out, m.rows(), m.cols()) = m;
}
void StoreRowMajorX(const MatrixXd& m, double* out) {
  Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(out, m.rows(),
                                                                                     m.cols()) = m;
}

// Weighted/robust: one increment, r = Lᵀ f_n(C).
class IncrementCost final : public ceres::SizedCostFunction<3, 4> {
 public:
  IncrementCost(const Matrix3d& A_imu, const Matrix3d& A_avu, const Matrix3d& whitening)
      : A_imu_(A_imu), A_avu_(A_avu), Lt_(whitening) {}
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    const Vector4d q = QuatOf(p[0]);
    const Matrix3d C = so3::QuatToMatrix(q);
    Eigen::Map<Vector3d> residuals_map(residuals);
    residuals_map = Lt_ * IncrementResidual(A_imu_, A_avu_, C);
    if (jacobians && jacobians[0]) {
      const Matrix34 J = Lt_ * IncrementResidualJacobian(A_imu_, A_avu_, C) * TangentFromAmbient(q);
      StoreRowMajor(J, jacobians[0]);
    }
    return true;
  }

 private:
  Matrix3d A_imu_, A_avu_, Lt_;
};

// One camera's stars at one epoch, whitened: r_i = S_i (φ + C_i δα_i) − o_i with S_iᵀS_i = W_i and
// S_iᵀ o_i = g_i (star_attitude.h). A camera with one star gives 2 rows, with more 3.
struct CameraRows {
  MatrixXd S;  // k × 3
  VectorXd o;  // k
  Matrix3d C_cf_to_vf = Matrix3d::Identity();
  int alpha_slot = -1;  // index of the camera among the co-estimated ones, −1 if none
};

std::vector<CameraRows> EpochCameraRows(const DeviceDescription& d, const EpochAttitude& e,
                                        const std::vector<int>& estimated_cameras) {
  std::vector<CameraRows> rows;
  for (size_t i = 0; i < e.W_camera.size(); ++i) {
    const Matrix3d W = 0.5 * (e.W_camera[i] + e.W_camera[i].transpose());
    if (W.trace() <= 0.0) continue;
    Eigen::SelfAdjointEigenSolver<Matrix3d> eig(W);
    const double top = eig.eigenvalues().maxCoeff();
    CameraRows c;
    int k = 0;
    for (int a = 0; a < 3; ++a) k += eig.eigenvalues()[a] > 1e-9 * top ? 1 : 0;
    c.S.resize(k, 3);
    c.o.resize(k);
    int row = 0;
    for (int a = 0; a < 3; ++a) {
      const double lambda = eig.eigenvalues()[a];
      if (!(lambda > 1e-9 * top)) continue;
      const Vector3d u = eig.eigenvectors().col(a);
      c.S.row(row) = std::sqrt(lambda) * u.transpose();
      c.o[row] = u.dot(e.g_camera[i]) / std::sqrt(lambda);
      ++row;
    }
    c.C_cf_to_vf = so3::EulerToMatrix(d.cameras[i].alpha_rad);
    for (size_t s = 0; s < estimated_cameras.size(); ++s)
      if (estimated_cameras[s] == static_cast<int>(i)) c.alpha_slot = static_cast<int>(s);
    rows.push_back(std::move(c));
  }
  return rows;
}

int RowCount(const std::vector<CameraRows>& rows) {
  int n = 0;
  for (const CameraRows& c : rows) n += static_cast<int>(c.S.rows());
  return n;
}

// Batch: the stars of one epoch, camera by camera. Blocks: X_n (4), C (4) and, when co-estimated, the
// cameras' stage-one errors (3 per estimated camera).
class StarCost final : public ceres::CostFunction {
 public:
  StarCost(const Matrix3d& C_vf_to_gcrs, std::vector<CameraRows> rows, int estimated_cameras)
      : C_star_(C_vf_to_gcrs), rows_(std::move(rows)), n_alpha_(3 * estimated_cameras) {
    set_num_residuals(RowCount(rows_));
    mutable_parameter_block_sizes()->push_back(4);
    mutable_parameter_block_sizes()->push_back(4);
    if (n_alpha_ > 0) mutable_parameter_block_sizes()->push_back(n_alpha_);
  }
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    const Vector4d qx = QuatOf(p[0]), qc = QuatOf(p[1]);
    const StarFactorJacobians f = StarFactor(so3::QuatToMatrix(qx), so3::QuatToMatrix(qc), C_star_);
    const int n = num_residuals();
    Eigen::Map<VectorXd> r(residuals, n);
    MatrixXd JX(n, 3), JC(n, 3), JA = MatrixXd::Zero(n, std::max(n_alpha_, 1));
    int row = 0;
    for (const CameraRows& c : rows_) {
      const int k = static_cast<int>(c.S.rows());
      Vector3d u = f.r;
      if (c.alpha_slot >= 0) {
        const Vector3d dalpha = Eigen::Map<const Vector3d>(p[2] + 3 * c.alpha_slot);
        u += c.C_cf_to_vf * dalpha;
        JA.block(row, 3 * c.alpha_slot, k, 3) = c.S * c.C_cf_to_vf;
      }
      r.segment(row, k) = c.S * u - c.o;
      JX.middleRows(row, k) = c.S * f.d_X;
      JC.middleRows(row, k) = c.S * f.d_C;
      row += k;
    }
    if (jacobians) {
      if (jacobians[0]) StoreRowMajorX(JX * TangentFromAmbient(qx), jacobians[0]);
      if (jacobians[1]) StoreRowMajorX(JC * TangentFromAmbient(qc), jacobians[1]);
      if (n_alpha_ > 0 && jacobians[2]) StoreRowMajorX(JA, jacobians[2]);
    }
    return true;
  }

 private:
  Matrix3d C_star_;
  std::vector<CameraRows> rows_;
  int n_alpha_ = 0;
};

// Batch: the gyro increment between two epochs. Blocks: X_a (4), X_b (4) and, when co-estimated, the
// active gyro constants.
class GyroCost final : public ceres::CostFunction {
 public:
  GyroCost(const Matrix3d& A_imu, const Matrix3d& whitening, const MatrixXd& S_active,
           std::vector<int> active)
      : A_imu_(A_imu), Lt_(whitening), S_active_(S_active), active_(std::move(active)) {
    set_num_residuals(3);
    mutable_parameter_block_sizes()->push_back(4);
    mutable_parameter_block_sizes()->push_back(4);
    if (!active_.empty()) mutable_parameter_block_sizes()->push_back(static_cast<int>(active_.size()));
  }
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    const Vector4d qa = QuatOf(p[0]), qb = QuatOf(p[1]);
    Eigen::Matrix<double, 12, 1> m = Eigen::Matrix<double, 12, 1>::Zero();
    Eigen::Matrix<double, 3, 12> S = Eigen::Matrix<double, 3, 12>::Zero();
    for (size_t i = 0; i < active_.size(); ++i) {
      m[active_[i]] = p[2][i];
      S.col(active_[i]) = S_active_.col(static_cast<Eigen::Index>(i));
    }
    const GyroFactorJacobians f = GyroFactor(so3::QuatToMatrix(qa), so3::QuatToMatrix(qb), A_imu_, S, m);
    Eigen::Map<Vector3d> residuals_map(residuals);
    residuals_map = Lt_ * f.r;
    if (jacobians) {
      if (jacobians[0]) StoreRowMajor(Matrix34(Lt_ * f.d_Xa * TangentFromAmbient(qa)), jacobians[0]);
      if (jacobians[1]) StoreRowMajor(Matrix34(Lt_ * f.d_Xb * TangentFromAmbient(qb)), jacobians[1]);
      if (!active_.empty() && jacobians[2]) StoreRowMajorX(MatrixXd(-Lt_ * S_active_), jacobians[2]);
    }
    return true;
  }

 private:
  Matrix3d A_imu_, Lt_;
  MatrixXd S_active_;
  std::vector<int> active_;
};

// A Gaussian prior N(0, P) on a vector block: r = L x with LᵀL = P⁻¹.
class PriorCost final : public ceres::CostFunction {
 public:
  explicit PriorCost(MatrixXd whitening) : L_(std::move(whitening)) {
    set_num_residuals(static_cast<int>(L_.rows()));
    mutable_parameter_block_sizes()->push_back(static_cast<int>(L_.cols()));
  }
  bool Evaluate(double const* const* p, double* residuals, double** jacobians) const override {
    Eigen::Map<VectorXd>(residuals, L_.rows()) = L_ * Eigen::Map<const VectorXd>(p[0], L_.cols());
    if (jacobians && jacobians[0]) StoreRowMajorX(L_, jacobians[0]);
    return true;
  }

 private:
  MatrixXd L_;
};

std::string Fmt(double x) {
  std::ostringstream os;
  os.precision(4);
  os << x;
  return os.str();
}

// The states the batch model can hold beside C and the epochs' attitudes.
struct Systematics {
  std::vector<int> gyro;        // indices of m with a positive prior σ
  std::vector<int> cameras;     // camera indices with a non-zero P_α
  GyroConstants gyro_variance;  // diag P_M
};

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
  const Matrix3d P = 0.5 * (P_alpha + P_alpha.transpose()) + 1e-9 * P_alpha.trace() * Matrix3d::Identity();
  return P.inverse();
}

// Epochs used by increments, in order, and the index of each epoch's state.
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

// χ²_k at 0.999 (z = 3.0902).
double ChiSquareQuantile999(int k) {
  return ChiSquareQuantile(std::max(k, 1), 3.0902);
}

constexpr double kGyroWhiteFloorRad2 = 1e-20;  // (1e-10 rad)²: keeps a noiseless gyro's weight finite

// The joint linearised model of the batch estimator, dense: states [δC (3), δX_n (3 each), m (active gyro
// constants), δα (3 per active camera)]; information = Σ Jᵀ Σ⁻¹ J over the star and gyro factors, plus
// the priors of m and δα (kept apart so that "known" systematics can drop them).
struct JointModel {
  MatrixXd information;  // without priors
  MatrixXd prior;        // priors of m and δα (same size)
  int n_x = 0, off_m = 0, n_m = 0, off_a = 0, n_a = 0;
  int size() const { return static_cast<int>(information.rows()); }
};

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

// Marginal covariance of δC when the states `est` are estimated (their information and priors), and the
// systematic part from the states `sys_idx` that are not estimated but random with their priors:
// δx̂ = −Λ_ee⁻¹ Λ_es s, Cov = Λ_ee⁻¹ + Λ_ee⁻¹ Λ_es P_s Λ_seᵀ Λ_ee⁻¹ (C block).
struct MarginalC {
  Matrix3d estimated = Matrix3d::Zero();
  Matrix3d gyro = Matrix3d::Zero();
  Matrix3d camera = Matrix3d::Zero();
  bool ok = true;
};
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

// The start of the Ceres estimators: the one given, or the hand-eye solution (§7.4).
Result<Matrix3d> StartRotation(const SessionView& view, const EstimatorOptions& options) {
  if (options.start_C_vf_to_mf) return so3::Orthonormalize(*options.start_C_vf_to_mf);
  return HandEyeRotation(view.increments);
}

void FillSummary(const ceres::Solver::Summary& s, EstimatorSummary& out) {
  out.iterations = static_cast<int>(s.iterations.size()) - 1;
  out.cost_per_iteration.clear();
  for (const ceres::IterationSummary& it : s.iterations) out.cost_per_iteration.push_back(2.0 * it.cost);
  out.last_step_rad = s.iterations.empty() ? 0.0 : s.iterations.back().step_norm;
  out.termination =
      s.termination_type == ceres::CONVERGENCE ? Termination::kConverged : Termination::kNoConvergence;
  out.message = s.message;
}

// Dense QR for the one-block problems; the batch graph (a chain of epochs tied to a few global blocks) is
// sparse: normal equations by sparse Cholesky (SuiteSparse, as Debian's Ceres is built).
ceres::Solver::Options SolverOptions(int max_iterations, bool sparse = false) {
  ceres::Solver::Options o;
  o.linear_solver_type = sparse ? ceres::SPARSE_NORMAL_CHOLESKY : ceres::DENSE_QR;
  o.max_num_iterations = max_iterations;
  o.function_tolerance = 1e-14;
  o.gradient_tolerance = 1e-14;
  o.parameter_tolerance = 1e-13;
  o.logging_type = ceres::SILENT;
  o.minimizer_progress_to_stdout = false;
  o.num_threads = 1;
  return o;
}

Status SolverFailure(const char* estimator, const ceres::Solver::Summary& s) {
  std::string msg = std::string("the ") + estimator + " estimator did not converge in " +
                    std::to_string(s.iterations.size() - 1) + " iterations (" + s.message +
                    "): no β is given";
  return Status(StatusCode::kNotConverged, msg);
}

}  // namespace

Matrix3d IncrementResidualJacobian(const Matrix3d& A_imu, const Matrix3d& A_avu, const Matrix3d& C) {
  const Matrix3d F = A_imu.transpose() * C * A_avu * C.transpose();
  const double tr = F.trace();
  const Matrix3d I = Matrix3d::Identity();
  return 0.5 * ((tr * I - F) * A_imu.transpose() - (tr * I - F.transpose()));
}

Matrix3d ThetaToBetaCovariance(const Vector3d& beta, const Matrix3d& P_theta) {
  const Matrix3d Jinv = so3::EulerJacobian(beta).inverse();
  const Matrix3d P = Jinv * P_theta * Jinv.transpose();
  return 0.5 * (P + P.transpose());
}

StarFactorJacobians StarFactor(const Matrix3d& X, const Matrix3d& C, const Matrix3d& C_star) {
  StarFactorJacobians f;
  const Matrix3d Y = X * C;
  f.r = so3::Log(Y.transpose() * C_star);
  // (XC)' = Exp(δx + X δc)·XC, so φ ≈ φ0 − J_l⁻¹(φ0)·Yᵀ(δx + X δc) and YᵀX = Cᵀ.
  const Matrix3d Ji = so3::LeftJacobianInverse(f.r);
  f.d_X = -Ji * Y.transpose();
  f.d_C = -Ji * C.transpose();
  return f;
}

GyroFactorJacobians GyroFactor(const Matrix3d& X_a, const Matrix3d& X_b, const Matrix3d& A_imu,
                               const Eigen::Matrix<double, 3, 12>& S, const Eigen::Matrix<double, 12, 1>& m) {
  GyroFactorJacobians f;
  const Vector3d r0 = so3::Log(X_b.transpose() * X_a * A_imu);
  f.r = r0 - S * m;
  // X_bᵀ Exp(−δb) Exp(δa) X_a Â = Exp(X_bᵀ(δa − δb))·X_bᵀ X_a Â.
  const Matrix3d JiXbt = so3::LeftJacobianInverse(r0) * X_b.transpose();
  f.d_Xa = JiXbt;
  f.d_Xb = -JiXbt;
  return f;
}

Result<Matrix3d> HandEyeRotation(std::span<const Increment> inc) {
  if (inc.size() < 2) return InvalidArgument("the hand-eye start needs at least 2 increments");
  MatrixXd M(4 * inc.size(), 4);
  for (size_t n = 0; n < inc.size(); ++n) {
    const Vector4d q_imu = so3::MatrixToQuat(inc[n].A_imu);
    const Vector4d q_avu = so3::MatrixToQuat(inc[n].A_avu);
    const double sigma = std::max(std::hypot(inc[n].sigma_imu_rad, inc[n].sigma_avu_rad), 1e-12);
    M.middleRows<4>(4 * static_cast<Eigen::Index>(n)) =
        (QuatLeftMatrix(q_imu) - QuatRightMatrix(q_avu)) / sigma;
  }
  Eigen::JacobiSVD<MatrixXd> svd(M, Eigen::ComputeFullV);
  const Vector4d s = svd.singularValues();
  // One axis only leaves a two-dimensional null space: the two smallest singular values are then alike
  // (both rounding or both noise), while two axes separate them.
  if (!(s[2] > 1e-12 * s[0]) || !(s[2] > 3.0 * s[3]))
    return FailedPrecondition(
        "the increments turn about one axis only: the hand-eye equations do not fix C_VF^MF");
  return so3::QuatToMatrix(Vector4d(svd.matrixV().col(3)).normalized());
}

CovarianceBudget IncrementEstimatorBudget(const SessionView& view, const Matrix3d& C,
                                          std::span<const Matrix3d> weights) {
  CovarianceBudget out;
  const auto inc = view.increments;
  const size_t N = inc.size();
  std::vector<Matrix3d> B(N);  // H_nᵀ W_n
  Matrix3d A = Matrix3d::Zero();
  for (size_t n = 0; n < N; ++n) {
    const Matrix3d H = IncrementResidualJacobian(inc[n].A_imu, inc[n].A_avu, C);
    B[n] = weights.empty() ? Matrix3d(H.transpose()) : Matrix3d(H.transpose() * weights[n]);
    A += B[n] * H;
  }
  const Matrix3d Ainv = A.inverse();
  // White: R_nn = C P_εavu,white Cᵀ + E_white; neighbours sharing epoch b: R_n,n+1 = −C P_white,b A_avu,n+1
  // Cᵀ.
  Matrix3d V = Matrix3d::Zero();
  for (size_t n = 0; n < N; ++n) {
    const EpochAttitude& a = view.epochs[static_cast<size_t>(inc[n].from_epoch)];
    const EpochAttitude& b = view.epochs[static_cast<size_t>(inc[n].to_epoch)];
    const Matrix3d P_eps = StarIncrementCovariance(inc[n].A_avu, a.P_avu_white_rad2, b.P_avu_white_rad2);
    V += B[n] * (C * P_eps * C.transpose() + inc[n].E_white_rad2) * B[n].transpose();
    if (n + 1 < N && inc[n + 1].from_epoch == inc[n].to_epoch) {
      const Matrix3d R = -C * b.P_avu_white_rad2 * inc[n + 1].A_avu * C.transpose();
      const Matrix3d cross = B[n] * R * B[n + 1].transpose();
      V += cross + cross.transpose();
    }
  }
  out.white = Ainv * V * Ainv.transpose();
  // Cameras: ∂f_n/∂δα_i = C (D_b,i − A_avu,nᵀ D_a,i).
  const DeviceDescription& d = *view.device;
  for (size_t i = 0; i < d.cameras.size(); ++i) {
    if (d.cameras[i].P_alpha_rad2.trace() <= 0.0) continue;
    Matrix3d g = Matrix3d::Zero();
    for (size_t n = 0; n < N; ++n) {
      const EpochAttitude& a = view.epochs[static_cast<size_t>(inc[n].from_epoch)];
      const EpochAttitude& b = view.epochs[static_cast<size_t>(inc[n].to_epoch)];
      if (a.D_camera.size() <= i || b.D_camera.size() <= i) continue;
      g += B[n] * C * (b.D_camera[i] - inc[n].A_avu.transpose() * a.D_camera[i]);
    }
    const Matrix3d G = Ainv * g;
    out.camera += G * d.cameras[i].P_alpha_rad2 * G.transpose();
  }
  // Gyro constants: ∂f_n/∂m = −S_n.
  Eigen::Matrix<double, 3, 12> g = Eigen::Matrix<double, 3, 12>::Zero();
  for (size_t n = 0; n < N; ++n) g -= B[n] * inc[n].S_imu;
  const Eigen::Matrix<double, 3, 12> G = Ainv * g;
  out.gyro = G * GyroConstantsVariance(d.imu).asDiagonal() * G.transpose();
  const auto sym = [](Matrix3d& P) { P = 0.5 * (P + P.transpose()); };
  sym(out.white);
  sym(out.camera);
  sym(out.gyro);
  return out;
}

void AddPaperSystematics(const SessionView& view, BetaEstimate& est) {
  const CovarianceBudget budget = IncrementEstimatorBudget(view, est.C_vf_to_mf, {});
  est.P_beta_camera_rad2 = ThetaToBetaCovariance(est.beta_rad, budget.camera);
  est.P_beta_gyro_rad2 = ThetaToBetaCovariance(est.beta_rad, budget.gyro);
  est.P_beta_total_rad2 = est.P_beta_rad2 + est.P_beta_camera_rad2 + est.P_beta_gyro_rad2;
}

Result<BetaEstimate> EstimateWeighted(const SessionView& view, const EstimatorOptions& options, bool robust) {
  if (Status s = options.Validate(); !s.ok()) return s;
  if (Status s = CheckSession(view); !s.ok()) return s;
  const auto t_start = std::chrono::steady_clock::now();
  Result<Matrix3d> start = StartRotation(view, options);
  if (!start.ok()) return start.status();
  const Matrix3d C0 = start.value();
  const size_t N = view.increments.size();
  std::vector<Matrix3d> W(N), Lt(N);
  Vector4d q = so3::MatrixToQuat(C0);
  ceres::Solver::Summary summary;
  const char* name = robust ? "robust" : "weighted";
  // W_n depends on C: solve, re-weight at the solution, solve again. The robust estimator does both with a
  // Cauchy loss, then flags the increments beyond χ²₃(0.999) and solves once more without them.
  std::vector<bool> keep(N, true);
  std::vector<int> flagged;
  const int passes = robust ? 3 : 2;
  for (int pass = 0; pass < passes; ++pass) {
    const Matrix3d C = so3::QuatToMatrix(q.normalized());
    for (size_t n = 0; n < N; ++n) {
      const Increment& inc = view.increments[n];
      const Matrix3d R = C * inc.P_eps_avu_rad2 * C.transpose() + inc.E_imu_rad2 +
                         kGyroWhiteFloorRad2 * Matrix3d::Identity();
      W[n] = R.inverse();
      W[n] = 0.5 * (W[n] + W[n].transpose());
      Lt[n] = WhiteningFromInformation(W[n]);
    }
    if (robust && pass == 2) {
      for (size_t n = 0; n < N; ++n) {
        const Increment& inc = view.increments[n];
        if ((Lt[n] * IncrementResidual(inc.A_imu, inc.A_avu, C)).squaredNorm() > options.outlier_chi2) {
          keep[n] = false;
          flagged.push_back(static_cast<int>(n));
        }
      }
      if (static_cast<int>(N) - static_cast<int>(flagged.size()) < 2)
        return FailedPrecondition(std::string(name) + ": " + std::to_string(flagged.size()) + " of " +
                                  std::to_string(N) + " increments are outlying: too few are left to give β");
    }
    ceres::Problem::Options po;
    po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    ceres::Problem problem(po);
    LeftRotationManifold manifold;
    for (size_t n = 0; n < N; ++n) {
      if (!keep[n]) continue;
      const Increment& inc = view.increments[n];
      problem.AddResidualBlock(new IncrementCost(inc.A_imu, inc.A_avu, Lt[n]),
                               robust && pass < 2 ? new ceres::CauchyLoss(options.robust_scale) : nullptr,
                               q.data());
    }
    problem.SetManifold(q.data(), &manifold);
    ceres::Solve(SolverOptions(options.max_iterations), &problem, &summary);
    if (summary.termination_type != ceres::CONVERGENCE) return SolverFailure(name, summary);
  }
  BetaEstimate out;
  out.estimator = name;
  out.C_vf_to_mf = so3::QuatToMatrix(q.normalized());
  out.beta_rad = so3::MatrixToEuler(out.C_vf_to_mf);
  out.outliers = flagged;
  FillSummary(summary, out.summary);
  FillResiduals(view.increments, out);
  // The increments left out have no weight in the normal equations or the budget.
  std::vector<Matrix3d> W_eff = W;
  Matrix3d A = Matrix3d::Zero();
  for (size_t n = 0; n < N; ++n) {
    if (!keep[n]) W_eff[n].setZero();
    const Matrix3d H =
        IncrementResidualJacobian(view.increments[n].A_imu, view.increments[n].A_avu, out.C_vf_to_mf);
    A += H.transpose() * W_eff[n] * H;
  }
  out.P_beta_rad2 = ThetaToBetaCovariance(out.beta_rad, A.inverse());
  const CovarianceBudget budget = IncrementEstimatorBudget(view, out.C_vf_to_mf, W_eff);
  out.P_beta_camera_rad2 = ThetaToBetaCovariance(out.beta_rad, budget.camera);
  out.P_beta_gyro_rad2 = ThetaToBetaCovariance(out.beta_rad, budget.gyro);
  out.P_beta_total_rad2 = ThetaToBetaCovariance(out.beta_rad, budget.Total());
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_start).count();
  out.summary.message = std::string(name) + ": " + out.summary.message + " (" + Fmt(ms) + " ms)";
  return out;
}

namespace {
// The covariance of the first parameter block's tangent (3 columns) from the Jacobian at the solution, loss
// functions applied as in the solve: a sparse LDLT of JᵀJ with the columns in the given order. Deterministic:
// the same session gives the same bits in every process (ceres::Covariance orders its columns by the blocks'
// memory addresses, so its last bits change with the heap: a crash campaign found stored P_β differing in the
// 16th digit between the streamed and the replayed session).
std::optional<Matrix3d> LeadingTangentCovariance(ceres::Problem& problem, const std::vector<double*>& order) {
  ceres::Problem::EvaluateOptions eo;
  eo.parameter_blocks = order;
  eo.apply_loss_function = true;
  eo.num_threads = 1;
  ceres::CRSMatrix crs;
  double cost = 0.0;
  if (!problem.Evaluate(eo, &cost, nullptr, nullptr, &crs) || crs.num_cols < 3) return std::nullopt;
  std::vector<Eigen::Triplet<double>> entries;
  entries.reserve(crs.values.size());
  for (int r = 0; r < crs.num_rows; ++r)
    for (int k = crs.rows[static_cast<size_t>(r)]; k < crs.rows[static_cast<size_t>(r) + 1]; ++k)
      entries.emplace_back(r, crs.cols[static_cast<size_t>(k)], crs.values[static_cast<size_t>(k)]);
  Eigen::SparseMatrix<double> J(crs.num_rows, crs.num_cols);
  J.setFromTriplets(entries.begin(), entries.end());
  const Eigen::SparseMatrix<double> H = J.transpose() * J;
  const Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> ldlt(H);
  if (ldlt.info() != Eigen::Success) return std::nullopt;
  // Rank: a pivot many orders below the largest means a direction the session does not determine (the test
  // of ceres::Covariance's sparse QR, |R_ii| ≥ 1e-14 |R|max, on D = diag(R)²).
  const VectorXd D = ldlt.vectorD();
  if (!(D.minCoeff() > 1e-28 * D.maxCoeff())) return std::nullopt;
  MatrixXd unit = MatrixXd::Zero(crs.num_cols, 3);
  unit.topRows<3>().setIdentity();
  const MatrixXd X = ldlt.solve(unit);
  const Matrix3d P = X.topRows<3>();
  if (!P.allFinite()) return std::nullopt;
  return Matrix3d(0.5 * (P + P.transpose()));
}
}  // namespace

Result<BetaEstimate> EstimateBatch(const SessionView& view, const EstimatorOptions& options) {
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
  if (summary.termination_type != ceres::CONVERGENCE) return SolverFailure("batch", summary);

  BetaEstimate out;
  out.estimator = "batch";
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
      if (summary.termination_type != ceres::CONVERGENCE) return SolverFailure("batch", summary);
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
                  "batch: the covariance of C_VF^MF cannot be computed (the session does not determine it)");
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
  out.summary.message = "batch: " + out.summary.message + " (" + Fmt(summary.total_time_in_seconds * 1e3) +
                        " ms, " + std::to_string(states.size()) + " epochs, " + std::to_string(m.size()) +
                        " gyro constants and " + std::to_string(est.cameras.size()) +
                        " cameras co-estimated)";
  if (misfit_epochs > 0)
    out.summary.message +=
        "; " + std::to_string(misfit_epochs) + " of " + std::to_string(star_blocks.size()) +
        " epochs' stars disagree with the gyro beyond χ²(0.999): the error model does not fit "
        "this session (refraction, σ of the stars?); none was left out";
  return out;
}

namespace {
Result<BetaEstimate> EstimateOfKind(const SessionView& view, const EstimatorOptions& options) {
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
        ": β's pitch ϑ = " + Fmt(est->beta_rad[1] * so3::kRadToDeg) +
        "° is at the ±90° singularity of the Euler angles (SPEC §1): ψ and γ, and P_β, are "
        "not defined there; mount the star unit on the IMU in another orientation");
  }
  return est;
}

Result<CramerRaoBound> ComputeCramerRao(const SessionView& view, const Matrix3d& C) {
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
