// SPEC §3 (Q_k), §4.1 (rate model), §4.2 (asynchronous integration), §4.3 (covariance recursion).
#include "astrocal/core/gyro.h"

#include <cmath>
#include <limits>
#include <sstream>

#include "astrocal/core/so3.h"

namespace astrocal {

GyroVarianceTerms GyroVarianceTerms::From(const ImuSpec& imu) {
  GyroVarianceTerms t;
  t.sigma_phi2 = imu.sigma_misalignment_rad * imu.sigma_misalignment_rad;
  t.sigma_k2 = imu.sigma_scale_factor * imu.sigma_scale_factor;
  const double bias = imu.sigma_bias_rad_per_s * imu.period_s;
  t.white = bias * bias + imu.arw_rad_per_sqrt_s * imu.arw_rad_per_sqrt_s * imu.period_s;
  return t;
}

int GyroMatrixIndex(int row, int col) {
  if (row == col) return 6 + row;
  // φ_xy, φ_xz, φ_yx, φ_yz, φ_zx, φ_zy: two per row, in column order.
  return 2 * row + (col > row ? col - 1 : col);
}

Matrix3d GyroMatrixFromConstants(const GyroConstants& m) {
  Matrix3d M;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) M(i, j) = m[GyroMatrixIndex(i, j)];
  return M;
}

Vector3d GyroBiasFromConstants(const GyroConstants& m) {
  return m.tail<3>();
}

GyroConstants GyroConstantsFrom(const Matrix3d& M_G, const Vector3d& bias) {
  GyroConstants m;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) m[GyroMatrixIndex(i, j)] = M_G(i, j);
  m.tail<3>() = bias;
  return m;
}

GyroConstants GyroConstantsVariance(const ImuSpec& imu) {
  GyroConstants v;
  v.head<6>().setConstant(imu.sigma_misalignment_rad * imu.sigma_misalignment_rad);
  v.segment<3>(6).setConstant(imu.sigma_scale_factor * imu.sigma_scale_factor);
  v.tail<3>().setConstant(imu.sigma_bias_rad_per_s * imu.sigma_bias_rad_per_s);
  return v;
}

Vector3d GyroSampleVarianceDiagonal(const ImuSpec& imu, const Vector3d& rho) {
  const GyroVarianceTerms t = GyroVarianceTerms::From(imu);
  const Vector3d r2 = rho.cwiseProduct(rho);
  // σ_k² ρ_i² + σ_φ² (|ρ|² − ρ_i²) + white
  return (t.sigma_k2 - t.sigma_phi2) * r2 + Vector3d::Constant(t.sigma_phi2 * r2.sum() + t.white);
}

Vector3d RateModelRotationVector(const Vector3d& rho_prev, const Vector3d& rho, double s) {
  constexpr double kTwelfth = 1.0 / 12.0;
  return (0.5 * s) * (rho + rho_prev) + (0.5 * s * s) * (rho - rho_prev) +
         (s * s * s * kTwelfth) * rho_prev.cross(rho);
}

namespace {
std::string GapReason(int64_t first_missing, int64_t last_missing) {
  std::ostringstream os;
  if (first_missing == last_missing) {
    os << "IMU sample k=" << first_missing << " is missing inside the interval";
  } else {
    os << "IMU samples k=" << first_missing << ".." << last_missing << " are missing inside the interval";
  }
  return os.str();
}
}  // namespace

GyroIntegrator::GyroIntegrator(const ImuSpec& imu) : imu_(imu), q_terms_(GyroVarianceTerms::From(imu)) {}

Status GyroIntegrator::AddEpochTime(double t_s) {
  if (!std::isfinite(t_s)) return InvalidArgument("epoch time is not finite");
  if (t_s <= last_epoch_time_s_) {
    std::ostringstream os;
    os.precision(12);
    os << "epoch time " << t_s << " s does not follow the previous epoch at " << last_epoch_time_s_
       << " s: epochs must come in increasing time";
    return InvalidArgument(os.str());
  }
  if (has_last_ && t_s < imu_.SampleTime(last_k_)) {
    std::ostringstream os;
    os.precision(12);
    os << "epoch at " << t_s << " s arrived after IMU sample k=" << last_k_
       << " (t=" << imu_.SampleTime(last_k_)
       << " s) that closes its interval; send each epoch before the IMU samples past its time";
    return InvalidArgument(os.str());
  }
  pending_.push_back(t_s);
  last_epoch_time_s_ = t_s;
  ++announced_;
  return Status::Ok();
}

void GyroIntegrator::ReachEpoch(double /*t_s*/, const Vector4d& q_to_epoch, const Matrix3d& E_at_epoch,
                                const GyroSensitivity& S_at_epoch, int64_t closing_sample,
                                std::vector<ImuInterval>* closed) {
  if (reached_ > 0) {
    ImuInterval iv;
    iv.from_epoch = reached_ - 1;
    iv.to_epoch = reached_;
    iv.q = q_to_epoch.normalized();
    iv.A_imu = so3::QuatToMatrix(iv.q);
    iv.E_imu_rad2 = E_at_epoch;
    iv.S_imu = S_at_epoch;
    const double arw2 = imu_.arw_rad_per_sqrt_s * imu_.arw_rad_per_sqrt_s * imu_.period_s;
    iv.E_white_rad2 = (arw2 * static_cast<double>(closing_sample - open_first_sample_)) * Matrix3d::Identity();
    iv.first_sample = open_first_sample_;
    iv.last_sample = closing_sample;
    iv.usable = open_usable_;
    iv.reason = open_reason_;
    closed->push_back(std::move(iv));
  }
  ++reached_;
  pending_.pop_front();
  open_usable_ = true;
  open_reason_.clear();
  open_first_sample_ = closing_sample - 1;  // i0 of the next interval: t_I(i0) ≤ t_En < t_I(i0+1)
  steps_since_normalize_ = 0;
}

Status GyroIntegrator::AddSamples(int64_t first_k, const Vector3d* rho, size_t count,
                                  std::vector<ImuInterval>* closed) {
  if (count == 0) return Status::Ok();
  if (has_last_ && first_k <= last_k_) {
    std::ostringstream os;
    os << "IMU sample index k=" << first_k << " does not follow the last sample k=" << last_k_
       << ": indices must increase";
    return InvalidArgument(os.str());
  }
  const double T = imu_.period_s;
  const double inv_T = 1.0 / T;
  constexpr double kInf = std::numeric_limits<double>::infinity();

  // Samples within one call are consecutive, so only its first sample can follow a gap.
  const bool gap = has_last_ && first_k != last_k_ + 1;
  if (gap || !has_last_) {
    // Nothing is known between t_I(last) and the start of sample first_k: every epoch in there, and the
    // interval open across it, cannot be integrated.
    const double t_start = imu_.SampleTime(first_k) - T;
    const std::string reason =
        has_last_ ? GapReason(last_k_ + 1, first_k - 1)
                  : "the epoch lies before the first IMU sample k=" + std::to_string(first_k);
    if (reached_ > 0 && has_last_) {
      open_usable_ = false;
      open_reason_ = reason;
    }
    while (!pending_.empty() && pending_.front() < t_start) {
      ReachEpoch(pending_.front(), q_run_, Matrix3d::Zero(), GyroSensitivity::Zero(), first_k, closed);
      open_usable_ = false;
      open_reason_ = reason;
    }
  }

  // The hot loop keeps its state in scalar locals (Eigen's 3- and 4-vectors cost shuffles here: this loop
  // runs once per sample, 200 times a second per unit); the rate model's ρ_(k−1) is ρ_k after a gap or at
  // the start.
  Vector3d rho_prev = (has_last_ && !gap) ? last_rho_ : rho[0];
  double q0 = q_run_[0], q1 = q_run_[1], q2 = q_run_[2], q3 = q_run_[3];  // last epoch → t_I(k−1)
  double g00 = G_run_(0, 0), g01 = G_run_(0, 1), g02 = G_run_(0, 2), g11 = G_run_(1, 1), g12 = G_run_(1, 2),
         g22 = G_run_(2, 2);  // Σ B_k Q_k B_kᵀ in the frame of the last epoch (symmetric)
  double next_epoch = pending_.empty() ? kInf : pending_.front();
  bool open = reached_ > 0;
  const double d = q_terms_.sigma_k2 - q_terms_.sigma_phi2;
  const double sigma_phi2 = q_terms_.sigma_phi2, white = q_terms_.white;
  constexpr double kTwelfth = 1.0 / 12.0;
  double px = rho_prev.x(), py = rho_prev.y(), pz = rho_prev.z();
  int steps = steps_since_normalize_;
  // Σ B_k[:, i]·ρ_kj and Σ B_k[:, i] (see sens_run_): 36 multiply-adds a sample for the §13 sensitivity.
  alignas(16) double sn[36];
  for (int j = 0; j < 36; ++j) sn[j] = sens_run_[j];
  for (size_t i = 0; i < count; ++i) {
    const int64_t k = first_k + static_cast<int64_t>(i);
    const double rx = rho[i].x(), ry = rho[i].y(), rz = rho[i].z();
    const double t_end = imu_.SampleTime(k);
    if (!open) {
      if (!(next_epoch < t_end)) {  // before the first epoch: nothing to integrate
        px = rx, py = ry, pz = rz;
        continue;
      }
      open = true;
    }
    // §4.1: φ_k(T) = ρ_k + (ρ_(k−1) × ρ_k)/12, and the step's rotation r = exp(φ) as so3::QuatExp makes it.
    const double fx = rx + kTwelfth * (py * rz - pz * ry);
    const double fy = ry + kTwelfth * (pz * rx - px * rz);
    const double fz = rz + kTwelfth * (px * ry - py * rx);
    double c0, sh;
    so3::HalfAngleCoefficients(fx * fx + fy * fy + fz * fz, c0, sh);
    const double r0 = c0, r1 = sh * fx, r2 = sh * fy, r3 = sh * fz;
    // q_next = q ∘ r (Hamilton).
    const Vector4d q_step = so3::QuatMultiply(Vector4d(q0, q1, q2, q3), Vector4d(r0, r1, r2, r3));
    double n0 = q_step[0], n1 = q_step[1], n2 = q_step[2], n3 = q_step[3];
    // §3 Q_k = c·I + d·diag(ρ²); G += c·I + B·diag(d·ρ²)·Bᵀ with B the matrix of q_next.
    const double wx = d * rx * rx, wy = d * ry * ry, wz = d * rz * rz;
    const double c = sigma_phi2 * (rx * rx + ry * ry + rz * rz) + white;
    const auto accumulate = [&](double a0, double a1, double a2, double a3) {
      const Matrix3d B = so3::QuatToMatrix(Vector4d(a0, a1, a2, a3));
      const double b00 = B(0, 0), b01 = B(0, 1), b02 = B(0, 2), b10 = B(1, 0), b11 = B(1, 1), b12 = B(1, 2),
                   b20 = B(2, 0), b21 = B(2, 1), b22 = B(2, 2);
      g00 += c + b00 * b00 * wx + b01 * b01 * wy + b02 * b02 * wz;
      g11 += c + b10 * b10 * wx + b11 * b11 * wy + b12 * b12 * wz;
      g22 += c + b20 * b20 * wx + b21 * b21 * wy + b22 * b22 * wz;
      g01 += b00 * b10 * wx + b01 * b11 * wy + b02 * b12 * wz;
      g02 += b00 * b20 * wx + b01 * b21 * wy + b02 * b22 * wz;
      g12 += b10 * b20 * wx + b11 * b21 * wy + b12 * b22 * wz;
      const double col[3][3] = {{b00, b10, b20}, {b01, b11, b21}, {b02, b12, b22}};
      const double rr[3] = {rx, ry, rz};
      for (int ci = 0; ci < 3; ++ci) {
        for (int j = 0; j < 3; ++j) {
          double* out = sn + (ci * 3 + j) * 3;
          out[0] += col[ci][0] * rr[j];
          out[1] += col[ci][1] * rr[j];
          out[2] += col[ci][2] * rr[j];
        }
        double* out = sn + 27 + ci * 3;
        out[0] += col[ci][0];
        out[1] += col[ci][1];
        out[2] += col[ci][2];
      }
    };
    accumulate(n0, n1, n2, n3);

    if (next_epoch < t_end) [[unlikely]] {
      const double t_start = t_end - T;
      const Vector3d rho_prev_v(px, py, pz), rho_k(rx, ry, rz);
      const Vector4d r_full(r0, r1, r2, r3);
      while (next_epoch < t_end) {
        const double tau_b = next_epoch - t_start;
        const Vector4d r_b = so3::QuatExp(RateModelRotationVector(rho_prev_v, rho_k, tau_b * inv_T));
        // §4.2: q(t_En) = q(t_I(K−1)) ∘ r_K(τ_b); §4.3: E_K = B_Kᵀ G_K B_K.
        const Vector4d q_epoch = so3::QuatMultiply(Vector4d(q0, q1, q2, q3), r_b);
        const Matrix3d B = so3::QuatToMatrix(Vector4d(n0, n1, n2, n3));
        Matrix3d G;
        G << g00, g01, g02, g01, g11, g12, g02, g12, g22;
        const Matrix3d E = B.transpose() * G * B;
        // §13: S_K = B_Kᵀ Σ B_k ∂δρ_k/∂m.
        GyroSensitivity S_epoch_frame;
        for (int ci = 0; ci < 3; ++ci) {
          for (int j = 0; j < 3; ++j)
            S_epoch_frame.col(GyroMatrixIndex(ci, j)) = Eigen::Map<const Vector3d>(sn + (ci * 3 + j) * 3);
          S_epoch_frame.col(9 + ci) = T * Eigen::Map<const Vector3d>(sn + 27 + ci * 3);
        }
        ReachEpoch(next_epoch, q_epoch, 0.5 * (E + E.transpose()), B.transpose() * S_epoch_frame, k, closed);
        // The next interval: q(t_I(i0+1)) = r(τ_a)* ∘ r(T), and E_(i0+1) = Q_K.
        const Vector4d q_start = so3::QuatConjugate(r_b);
        q0 = q_start[0], q1 = q_start[1], q2 = q_start[2], q3 = q_start[3];
        const Vector4d q_next = so3::QuatMultiply(q_start, r_full);
        n0 = q_next[0], n1 = q_next[1], n2 = q_next[2], n3 = q_next[3];
        g00 = g01 = g02 = g11 = g12 = g22 = 0.0;
        for (double& v : sn) v = 0.0;
        accumulate(n0, n1, n2, n3);
        next_epoch = pending_.empty() ? kInf : pending_.front();
      }
    }
    q0 = n0, q1 = n1, q2 = n2, q3 = n3;
    if (++steps >= 64) {
      const double inv = 1.0 / std::sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3);
      q0 *= inv, q1 *= inv, q2 *= inv, q3 *= inv;
      steps = 0;
    }
    px = rx, py = ry, pz = rz;
  }
  steps_since_normalize_ = steps;
  const Vector4d q(q0, q1, q2, q3);
  Matrix3d G;
  G << g00, g01, g02, g01, g11, g12, g02, g12, g22;
  q_run_ = q;
  G_run_ = G;
  for (int j = 0; j < 36; ++j) sens_run_[j] = sn[j];
  has_last_ = true;
  last_k_ = first_k + static_cast<int64_t>(count) - 1;
  last_rho_ = rho[count - 1];
  return Status::Ok();
}

}  // namespace astrocal
