// SPEC §3 (Q_k), §4.1 (rate model), §4.2 (asynchronous integration), §4.3 (covariance recursion).
#include "astrocal/core/gyro.h"

#include <cmath>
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
  return (0.5 * s) * (rho + rho_prev) + (0.5 * s * s) * (rho - rho_prev) +
         (s * s * s / 12.0) * rho_prev.cross(rho);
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

Status GyroIntegrator::AddSamples(int64_t first_k, const Vector3d* rho, size_t count,
                                  std::vector<ImuInterval>* closed) {
  const double T = imu_.period_s;
  for (size_t i = 0; i < count; ++i) {
    const int64_t k = first_k + static_cast<int64_t>(i);
    const Vector3d& rho_k = rho[i];
    const bool gap = has_last_ && k != last_k_ + 1;
    if (has_last_ && k <= last_k_) {
      std::ostringstream os;
      os << "IMU sample index k=" << k << " does not follow the last sample k=" << last_k_
         << ": indices must increase";
      return InvalidArgument(os.str());
    }
    const double t_end = imu_.SampleTime(k);
    const double t_start = t_end - T;

    if (gap || !has_last_) {
      // Nothing is known between t_I(last) and t_start: every epoch in there, and the interval open across
      // it, cannot be integrated.
      const std::string reason = has_last_ ? GapReason(last_k_ + 1, k - 1)
                                           : "the epoch lies before the first IMU sample k=" + std::to_string(k);
      if (reached_ > 0 && has_last_) {
        open_usable_ = false;
        open_reason_ = reason;
      }
      while (!pending_.empty() && pending_.front() < t_start) {
        ReachEpoch(pending_.front(), q_run_, E_run_, k, closed);
        open_usable_ = false;
        open_reason_ = reason;
      }
    }

    const Vector3d& rho_prev = (has_last_ && !gap) ? last_rho_ : rho_k;
    const bool interval_open = reached_ > 0 || (!pending_.empty() && pending_.front() < t_end);
    if (interval_open) {
      const Vector4d r_full = so3::QuatExp(RateModelRotationVector(rho_prev, rho_k, 1.0));
      const Matrix3d Delta = so3::QuatToMatrix(r_full);
      const Vector3d q_diag = GyroSampleVarianceDiagonal(imu_, rho_k);
      Matrix3d E_stepped = Delta.transpose() * E_run_ * Delta;  // §4.3
      E_stepped.diagonal() += q_diag;

      while (!pending_.empty() && pending_.front() < t_end) {
        const double tau_b = pending_.front() - t_start;
        const Vector4d r_b = so3::QuatExp(RateModelRotationVector(rho_prev, rho_k, tau_b / T));
        const Vector4d q_epoch = so3::QuatMultiply(q_run_, r_b);  // §4.2: q(t_En) = q(t_I(K−1)) ∘ r_K(τ_b)
        ReachEpoch(pending_.front(), q_epoch, E_stepped, k, closed);
        q_run_ = so3::QuatConjugate(r_b);  // next interval: q(t_I(i0+1)) = r(τ_a)* ∘ r(T)
        E_stepped = Matrix3d::Zero();
        E_stepped.diagonal() = q_diag;
      }
      q_run_ = so3::QuatMultiply(q_run_, r_full);
      if (++steps_since_normalize_ >= 64) {
        q_run_.normalize();
        steps_since_normalize_ = 0;
      }
      E_run_ = E_stepped;
    }
    has_last_ = true;
    last_k_ = k;
    last_rho_ = rho_k;
  }
  return Status::Ok();
}

}  // namespace astrocal
