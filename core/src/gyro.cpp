// SPEC §3 (Q_k), §4.1 (rate model), §4.2 (asynchronous integration), §4.3 (covariance recursion).
#include "astrocal/core/gyro.h"

#include <cmath>
#include <limits>
#include <sstream>

#include "astrocal/core/so3.h"

namespace astrocal {

Vector3d GyroSampleVarianceDiagonal(const ImuSpec& imu, const Vector3d& rho) {
  const double sk2 = imu.sigma_scale_factor * imu.sigma_scale_factor;
  const double sp2 = imu.sigma_misalignment_rad * imu.sigma_misalignment_rad;
  const double bias = imu.sigma_bias_rad_per_s * imu.period_s;
  const double white = bias * bias + imu.arw_rad_per_sqrt_s * imu.arw_rad_per_sqrt_s * imu.period_s;
  const Vector3d r2 = rho.cwiseProduct(rho);
  const double sum = r2.sum();
  // σ_k² ρ_i² + σ_φ² (|ρ|² − ρ_i²)
  return (sk2 - sp2) * r2 + Vector3d::Constant(sp2 * sum + white);
}

Vector3d RateModelRotationVector(const Vector3d& rho_prev, const Vector3d& rho, double s) {
  constexpr double kTwelfth = 1.0 / 12.0;
  return (0.5 * s) * (rho + rho_prev) + (0.5 * s * s) * (rho - rho_prev) + (s * s * s * kTwelfth) * rho_prev.cross(rho);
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

GyroIntegrator::GyroIntegrator(const ImuSpec& imu) : imu_(imu) {
  sigma_phi2_ = imu.sigma_misalignment_rad * imu.sigma_misalignment_rad;
  sigma_k2_ = imu.sigma_scale_factor * imu.sigma_scale_factor;
  const double bias = imu.sigma_bias_rad_per_s * imu.period_s;
  white_var_ = bias * bias + imu.arw_rad_per_sqrt_s * imu.arw_rad_per_sqrt_s * imu.period_s;
}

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
    os << "epoch at " << t_s << " s arrived after IMU sample k=" << last_k_ << " (t=" << imu_.SampleTime(last_k_)
       << " s) that closes its interval; send each epoch before the IMU samples past its time";
    return InvalidArgument(os.str());
  }
  pending_.push_back(t_s);
  last_epoch_time_s_ = t_s;
  ++announced_;
  return Status::Ok();
}

void GyroIntegrator::ReachEpoch(double /*t_s*/, const Vector4d& q_to_epoch, const Matrix3d& E_at_epoch,
                                int64_t closing_sample, std::vector<ImuInterval>* closed) {
  if (reached_ > 0) {
    ImuInterval iv;
    iv.from_epoch = reached_ - 1;
    iv.to_epoch = reached_;
    iv.q = q_to_epoch.normalized();
    iv.A_imu = so3::QuatToMatrix(iv.q);
    iv.E_imu_rad2 = E_at_epoch;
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

namespace {

// G += c·I + B·diag(w)·Bᵀ, both triangles (§4.3 in the epoch frame; see gyro.h).
inline void AccumulateSampleCovariance(const Matrix3d& B, const Vector3d& w, double c, Matrix3d& G) {
  for (int r = 0; r < 3; ++r) {
    for (int col = r; col < 3; ++col) {
      const double v = B(r, 0) * B(col, 0) * w[0] + B(r, 1) * B(col, 1) * w[1] + B(r, 2) * B(col, 2) * w[2];
      G(r, col) += v;
      if (col != r) G(col, r) += v;
    }
  }
  G(0, 0) += c;
  G(1, 1) += c;
  G(2, 2) += c;
}

}  // namespace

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
    const std::string reason = has_last_ ? GapReason(last_k_ + 1, first_k - 1)
                                         : "the epoch lies before the first IMU sample k=" + std::to_string(first_k);
    if (reached_ > 0 && has_last_) {
      open_usable_ = false;
      open_reason_ = reason;
    }
    while (!pending_.empty() && pending_.front() < t_start) {
      ReachEpoch(pending_.front(), q_run_, Matrix3d::Zero(), first_k, closed);
      open_usable_ = false;
      open_reason_ = reason;
    }
  }

  // The hot loop keeps its state in locals; the rate model's ρ_(k−1) is ρ_k after a gap or at the start.
  Vector3d rho_prev = (has_last_ && !gap) ? last_rho_ : rho[0];
  Vector4d q = q_run_;  // rotation from the last epoch to t_I(k−1)
  Matrix3d G = G_run_;  // Σ B_k Q_k B_kᵀ in the frame of the last epoch
  double next_epoch = pending_.empty() ? kInf : pending_.front();
  bool open = reached_ > 0;
  const double d = sigma_k2_ - sigma_phi2_;
  constexpr double kTwelfth = 1.0 / 12.0;
  for (size_t i = 0; i < count; ++i) {
    const int64_t k = first_k + static_cast<int64_t>(i);
    const Vector3d& rho_k = rho[i];
    const double t_end = imu_.SampleTime(k);
    if (!open) {
      if (!(next_epoch < t_end)) {  // before the first epoch: nothing to integrate
        rho_prev = rho_k;
        continue;
      }
      open = true;
    }
    // §4.1: φ_k(T) = ρ_k + (ρ_(k−1) × ρ_k)/12, and the step's rotation.
    const Vector4d r_full = so3::QuatExp(rho_k + kTwelfth * rho_prev.cross(rho_k));
    Vector4d q_next = so3::QuatMultiply(q, r_full);
    Matrix3d B = so3::QuatToMatrix(q_next);
    const Vector3d rho2 = rho_k.cwiseProduct(rho_k);
    const double c = sigma_phi2_ * rho2.sum() + white_var_;
    const Vector3d w = d * rho2;
    AccumulateSampleCovariance(B, w, c, G);

    if (next_epoch < t_end) [[unlikely]] {
      const double t_start = t_end - T;
      while (next_epoch < t_end) {
        const double tau_b = next_epoch - t_start;
        const Vector4d r_b = so3::QuatExp(RateModelRotationVector(rho_prev, rho_k, tau_b * inv_T));
        const Vector4d q_epoch = so3::QuatMultiply(q, r_b);  // §4.2: q(t_En) = q(t_I(K−1)) ∘ r_K(τ_b)
        const Matrix3d E = B.transpose() * G * B;            // E_K = B_Kᵀ G_K B_K
        ReachEpoch(next_epoch, q_epoch, 0.5 * (E + E.transpose()), k, closed);
        // The next interval: q(t_I(i0+1)) = r(τ_a)* ∘ r(T), and E_(i0+1) = Q_K.
        q = so3::QuatConjugate(r_b);
        q_next = so3::QuatMultiply(q, r_full);
        B = so3::QuatToMatrix(q_next);
        G.setZero();
        AccumulateSampleCovariance(B, w, c, G);
        next_epoch = pending_.empty() ? kInf : pending_.front();
      }
    }
    q = q_next;
    if (++steps_since_normalize_ >= 64) {
      q.normalize();
      steps_since_normalize_ = 0;
    }
    rho_prev = rho_k;
  }
  q_run_ = q;
  G_run_ = G;
  has_last_ = true;
  last_k_ = first_k + static_cast<int64_t>(count) - 1;
  last_rho_ = rho[count - 1];
  return Status::Ok();
}

}  // namespace astrocal
