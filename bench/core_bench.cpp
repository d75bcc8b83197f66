// Throughput of the core's hot paths: gyro integration with its covariance (SPEC §4), star attitude (§5).
#include <benchmark/benchmark.h>

#include <random>

#include "astrocal/core/calibration.h"
#include "astrocal/core/gyro.h"
#include "astrocal/core/so3.h"

namespace astrocal {
namespace {

std::vector<Vector3d> TurningSamples(size_t count) {
  std::mt19937_64 rng(1);
  std::normal_distribution<double> n01(0, 1);
  std::vector<Vector3d> rho(count);
  for (size_t k = 0; k < count; ++k) {
    const double t = 0.005 * static_cast<double>(k);
    // A slow turn plus Earth rate plus noise: typical stand data.
    rho[k] = 0.005 * Vector3d(0.02 * std::sin(0.1 * t), 3.6e-5, 0.05 * std::cos(0.07 * t)) +
             1e-8 * Vector3d(n01(rng), n01(rng), n01(rng));
  }
  return rho;
}

ImuSpec PaperImu() {
  ImuSpec imu;
  imu.period_s = 0.005;
  imu.t_imu0_s = 0.0023;
  imu.sigma_misalignment_rad = 3.0 * so3::kArcsecToRad;
  imu.sigma_scale_factor = 1e-5;
  imu.arw_rad_per_sqrt_s = 0.0012 * so3::kDegToRad / 60.0;
  imu.sigma_bias_rad_per_s = 0.007 * so3::kDegToRad / 3600.0;
  return imu;
}

// Rotation and covariance E_k per sample, epochs every 30 s (6000 samples), as in a paper-size session.
void BM_GyroIntegrationWithCovariance(benchmark::State& state) {
  const ImuSpec imu = PaperImu();
  const size_t count = 432000;
  const auto rho = TurningSamples(count);
  std::vector<ImuInterval> closed;
  for (auto _ : state) {
    GyroIntegrator integrator(imu);
    closed.clear();
    const size_t chunk = 6000;
    for (size_t i = 0; i < count; i += chunk) {
      benchmark::DoNotOptimize(integrator.AddEpochTime(imu.SampleTime(static_cast<int64_t>(i)) + 0.001).ok());
      benchmark::DoNotOptimize(
          integrator.AddSamples(static_cast<int64_t>(i), rho.data() + i, std::min(chunk, count - i), &closed)
              .ok());
    }
    benchmark::DoNotOptimize(closed.data());
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * count));
  state.counters["samples_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations() * count), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_GyroIntegrationWithCovariance)->Unit(benchmark::kMillisecond);

void BM_QuatExpSmallAngle(benchmark::State& state) {
  Vector3d theta(1e-4, -2e-4, 3e-4);
  for (auto _ : state) {
    benchmark::DoNotOptimize(so3::QuatExp(theta));
    theta.x() += 1e-12;
  }
}
BENCHMARK(BM_QuatExpSmallAngle);

}  // namespace
}  // namespace astrocal
