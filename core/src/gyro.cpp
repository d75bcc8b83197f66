// SPEC §3 (Q_k), §4.1 (rate model), §4.2 (asynchronous integration), §4.3 (covariance recursion).
#include "astrocal/core/gyro.h"

#include <cmath>
#include <limits>
#include <sstream>

#include "astrocal/core/covariance.h"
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

Status GyroIntegrator::CheckEpochTime(double t_s, Order* order) const {
  if (!std::isfinite(t_s)) return InvalidArgument("epoch time is not finite");
  if (t_s <= order->last_epoch_time_s) {
    std::ostringstream os;
    os.precision(12);
    os << "epoch time " << t_s << " s does not follow the previous epoch at " << order->last_epoch_time_s
       << " s: epochs must come in increasing time";
    return InvalidArgument(os.str());
  }
  if (order->has_samples && t_s < imu_.SampleTime(order->last_sample)) {
    std::ostringstream os;
    os.precision(12);
    os << "epoch at " << t_s << " s arrived after IMU sample k=" << order->last_sample
       << " (t=" << imu_.SampleTime(order->last_sample)
       << " s) that closes its interval; send each epoch before the IMU samples past its time";
    return InvalidArgument(os.str());
  }
  order->last_epoch_time_s = t_s;
  return Status::Ok();
}

Status GyroIntegrator::CheckSamples(int64_t first_k, size_t count, Order* order) const {
  if (count == 0) return Status::Ok();
  if (order->has_samples && first_k <= order->last_sample) {
    std::ostringstream os;
    os << "IMU sample indices go back: k=" << first_k << " after k=" << order->last_sample
       << "; send k=" << order->last_sample + 1 << " next";
    return InvalidArgument(os.str());
  }
  order->has_samples = true;
  order->last_sample = first_k + static_cast<int64_t>(count) - 1;
  return Status::Ok();
}

Status GyroIntegrator::AddEpochTime(double t_s) {
  Order o = order();
  if (Status s = CheckEpochTime(t_s, &o); !s.ok()) return s;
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
    iv.E_white_rad2 =
        (arw2 * static_cast<double>(closing_sample - open_first_sample_)) * Matrix3d::Identity();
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

constexpr int kChunk = GyroChunk::kSize;

using Chunk = GyroChunk;

// The open interval's sums in the epoch frame (GyroIntegrator::sums_): G = Σ B_k Q_k B_kᵀ (g00 g01 g02 g11
// g12 g22, its isotropic part Σ c apart) and the §13 sensitivity sums.
[[maybe_unused]] constexpr int kSums = 6 + 1 + 36;  // the size of GyroIntegrator::sums_
Matrix3d SumsG(const double* v) {
  const double c = v[6];
  Matrix3d G;
  G << v[0] + c, v[1], v[2], v[1], v[3] + c, v[4], v[2], v[4], v[5] + c;
  return G;
}

GyroSensitivity SumsSensitivity(const double* v, double T) {
  GyroSensitivity S;
  const double* sn = v + 7;
  for (int ci = 0; ci < 3; ++ci) {
    for (int j = 0; j < 3; ++j)
      S.col(GyroMatrixIndex(ci, j)) = Eigen::Map<const Vector3d>(sn + (ci * 3 + j) * 3);
    S.col(9 + ci) = T * Eigen::Map<const Vector3d>(sn + 27 + ci * 3);
  }
  return S;
}

// Pass B: per sample, B = matrix of q (so3::QuatToMatrix's formula), G += c·I + B·diag(d·ρ²)·Bᵀ with
// c = σ_φG²|ρ|² + white (§3, §4.3), and Σ B[:, i]·ρ_j, Σ B[:, i] (§13). Compiled twice: for x86-64-v3
// (AVX2 + FMA, 4 samples a vector) where the processor has it, and the baseline (SSE2).
#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__) && \
    !defined(ASTROCAL_BASELINE_ONLY)
__attribute__((target_clones("arch=x86-64-v3", "default")))
#endif
void AccumulateChunk(const Chunk& ch, int count, double d, double sigma_phi2, double white, double* out) {
  // B_k's nine entries (b[3r + c] = B(r, c)) and d·ρ² per sample, then one vectorised sum per output:
  // short loops over arrays that stay in L1 vectorise better than one loop with 43 accumulators.
  alignas(64) double b[9][kChunk], wsq[3][kChunk], iso[kChunk];
#pragma omp simd
  for (int i = 0; i < count; ++i) {
    const double w = ch.q0[i], x = ch.q1[i], y = ch.q2[i], z = ch.q3[i];
    const double rx = ch.rx[i], ry = ch.ry[i], rz = ch.rz[i];
    b[0][i] = 1 - 2 * (y * y + z * z), b[1][i] = 2 * (x * y - w * z), b[2][i] = 2 * (x * z + w * y);
    b[3][i] = 2 * (x * y + w * z), b[4][i] = 1 - 2 * (x * x + z * z), b[5][i] = 2 * (y * z - w * x);
    b[6][i] = 2 * (x * z - w * y), b[7][i] = 2 * (y * z + w * x), b[8][i] = 1 - 2 * (x * x + y * y);
    wsq[0][i] = d * rx * rx, wsq[1][i] = d * ry * ry, wsq[2][i] = d * rz * rz;
    iso[i] = sigma_phi2 * (rx * rx + ry * ry + rz * rz) + white;
  }
  // G (upper triangle, row-major order g00 g01 g02 g11 g12 g22): Σ_c B(r, c)·B(s, c)·d·ρ_c².
  const int rows[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
  for (int e = 0; e < 6; ++e) {
    const double* br = b[3 * rows[e][0]];
    const double* bs = b[3 * rows[e][1]];
    double acc = 0.0;
#pragma omp simd reduction(+ : acc)
    for (int i = 0; i < count; ++i)
      acc += br[i] * bs[i] * wsq[0][i] + br[kChunk + i] * bs[kChunk + i] * wsq[1][i] +
             br[2 * kChunk + i] * bs[2 * kChunk + i] * wsq[2][i];
    out[e] += acc;
  }
  {
    double acc = 0.0;
#pragma omp simd reduction(+ : acc)
    for (int i = 0; i < count; ++i) acc += iso[i];
    out[6] += acc;
  }
  // §13: column ci of B times ρ_j at 7 + (ci·3 + j)·3 + r; column ci alone at 7 + 27 + ci·3 + r.
  for (int ci = 0; ci < 3; ++ci) {
    for (int r = 0; r < 3; ++r) {
      const double* brc = b[3 * r + ci];
      double ax = 0.0, ay = 0.0, az = 0.0, a1 = 0.0;
#pragma omp simd reduction(+ : ax, ay, az, a1)
      for (int i = 0; i < count; ++i) {
        ax += brc[i] * ch.rx[i];
        ay += brc[i] * ch.ry[i];
        az += brc[i] * ch.rz[i];
        a1 += brc[i];
      }
      out[7 + (ci * 3 + 0) * 3 + r] += ax;
      out[7 + (ci * 3 + 1) * 3 + r] += ay;
      out[7 + (ci * 3 + 2) * 3 + r] += az;
      out[7 + 27 + ci * 3 + r] += a1;
    }
  }
}

}  // namespace

void GyroIntegrator::FlushChunk() {
  if (chunk_count_ > 0)
    AccumulateChunk(chunk_, chunk_count_, q_terms_.sigma_k2 - q_terms_.sigma_phi2, q_terms_.sigma_phi2,
                    q_terms_.white, sums_.data());
  chunk_count_ = 0;
}

Status GyroIntegrator::AddSamples(int64_t first_k, const Vector3d* rho, size_t count,
                                  std::vector<ImuInterval>* closed) {
  if (count == 0) return Status::Ok();
  {
    Order o = order();
    if (Status s = CheckSamples(first_k, count, &o); !s.ok()) return s;
  }
  const double T = imu_.period_s;
  const double inv_T = 1.0 / T;
  constexpr double kInf = std::numeric_limits<double>::infinity();

  // Samples within one call are consecutive, so only its first sample can follow a gap.
  const bool gap = has_last_ && first_k != last_k_ + 1;
  if (gap || !has_last_) {
    FlushChunk();  // a gap is a chunk end (data-determined, like an epoch)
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

  // Two passes over chunks of up to kChunk samples. Pass A is the sequential part — the rate
  // model's rotation of each step and the running quaternion B_k; it stores B_k's quaternion and ρ_k per
  // sample. Pass B is what is independent from sample to sample given those — B·diag(d·ρ²)·Bᵀ and c of
  // §4.3's G update, and the 36 sensitivity sums of §13 — and runs vectorised across the chunk
  // (AccumulateChunk). A chunk ends at the sample that closes an epoch, whose sums must be complete there.
  Vector3d rho_prev = (has_last_ && !gap) ? last_rho_ : rho[0];
  double q0 = q_run_[0], q1 = q_run_[1], q2 = q_run_[2], q3 = q_run_[3];  // last epoch → t_I(k−1)
  Chunk& chunk = chunk_;
  const ImuSpec spec = imu_;  // a local: stores into the chunk cannot change it
  double next_epoch = pending_.empty() ? kInf : pending_.front();
  bool open = reached_ > 0;
  constexpr double kTwelfth = 1.0 / 12.0;
  double px = rho_prev.x(), py = rho_prev.y(), pz = rho_prev.z();
  int steps = steps_since_normalize_;
  int m = chunk_count_;
  for (size_t i = 0; i < count; ++i) {
    // Pass A.
    const int64_t k = first_k + static_cast<int64_t>(i);
    const double rx = rho[i].x(), ry = rho[i].y(), rz = rho[i].z();
    const double t_end = spec.SampleTime(k);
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
    const double r1 = sh * fx, r2 = sh * fy, r3 = sh * fz;
    // q_next = q ∘ r (Hamilton).
    const double n0 = q0 * c0 - q1 * r1 - q2 * r2 - q3 * r3;
    const double n1 = q0 * r1 + q1 * c0 + q2 * r3 - q3 * r2;
    const double n2 = q0 * r2 - q1 * r3 + q2 * c0 + q3 * r1;
    const double n3 = q0 * r3 + q1 * r2 - q2 * r1 + q3 * c0;
    chunk.q0[m] = n0, chunk.q1[m] = n1, chunk.q2[m] = n2, chunk.q3[m] = n3;
    chunk.rx[m] = rx, chunk.ry[m] = ry, chunk.rz[m] = rz;
    ++m;
    if (next_epoch < t_end) [[unlikely]] {
      // Sample K closes one or more epochs: the sums must be complete up to it (pass B now).
      chunk_count_ = m;
      FlushChunk();
      m = 0;
      const double t_start = t_end - T;
      const Vector3d rho_prev_v(px, py, pz), rho_k(rx, ry, rz);
      const Vector4d r_full(c0, r1, r2, r3);
      Vector4d q_prev(q0, q1, q2, q3);  // q(t_I(K−1)) from the epoch being closed
      Vector4d q_next(n0, n1, n2, n3);  // q(t_I(K))
      while (next_epoch < t_end) {
        const double tau_b = next_epoch - t_start;
        const Vector4d r_b = so3::QuatExp(RateModelRotationVector(rho_prev_v, rho_k, tau_b * inv_T));
        // §4.2: q(t_En) = q(t_I(K−1)) ∘ r_K(τ_b); §4.3: E_K = B_Kᵀ G_K B_K; §13: S_K = B_Kᵀ Σ B_k ∂δρ_k/∂m.
        const Vector4d q_epoch = so3::QuatMultiply(q_prev, r_b);
        const Matrix3d B = so3::QuatToMatrix(q_next);
        const Matrix3d E = B.transpose() * SumsG(sums_.data()) * B;
        ReachEpoch(next_epoch, q_epoch, Symmetrized(E), B.transpose() * SumsSensitivity(sums_.data(), T), k,
                   closed);
        // The next interval: q(t_I(i0+1)) = r(τ_a)* ∘ r(T), and E_(i0+1) = Q_K.
        q_prev = so3::QuatConjugate(r_b);
        q_next = so3::QuatMultiply(q_prev, r_full);
        sums_.fill(0.0);
        chunk.q0[0] = q_next[0], chunk.q1[0] = q_next[1], chunk.q2[0] = q_next[2], chunk.q3[0] = q_next[3];
        chunk.rx[0] = rx, chunk.ry[0] = ry, chunk.rz[0] = rz;
        chunk_count_ = 1;
        FlushChunk();
        next_epoch = pending_.empty() ? kInf : pending_.front();
      }
      q0 = q_next[0], q1 = q_next[1], q2 = q_next[2], q3 = q_next[3];
      steps = 0;
      px = rx, py = ry, pz = rz;
      continue;
    }
    if (m == kChunk) {
      chunk_count_ = m;
      FlushChunk();
      m = 0;
    }
    q0 = n0, q1 = n1, q2 = n2, q3 = n3;
    if (++steps >= 64) {
      const double inv = 1.0 / std::sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3);
      q0 *= inv, q1 *= inv, q2 *= inv, q3 *= inv;
      steps = 0;
    }
    px = rx, py = ry, pz = rz;
  }
  chunk_count_ = m;
  steps_since_normalize_ = steps;
  q_run_ = Vector4d(q0, q1, q2, q3);
  has_last_ = true;
  last_k_ = first_k + static_cast<int64_t>(count) - 1;
  last_rho_ = rho[count - 1];
  return Status::Ok();
}

}  // namespace astrocal
