// Reading session files and the whole offline solve (file → β) on the golden `paper` session
// (73 epochs, 432 614 samples, 32 MB of JSON Lines, 12 MB gzip).
#include <benchmark/benchmark.h>

#include <filesystem>

#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"

namespace astrocal {
namespace {

const std::string kGz = std::string(ASTROCAL_TEST_DATA_DIR) + "/golden/paper.jsonl.gz";

const std::string& PlainCopy() {
  static const std::string path = [] {
    const std::string p = (std::filesystem::temp_directory_path() / "astrocal_bench_paper.jsonl").string();
    auto s = format::ReadSessionFile(kGz);
    if (!s.ok() || !format::WriteSessionFile(*s, p).ok()) return std::string();
    return p;
  }();
  return path;
}

void BM_ReadSession(benchmark::State& state, bool gzip) {
  const std::string path = gzip ? kGz : PlainCopy();
  const auto bytes = std::filesystem::file_size(path);
  for (auto _ : state) {
    auto s = format::ReadSessionFile(path);
    if (!s.ok()) state.SkipWithError(s.status().message().c_str());
    benchmark::DoNotOptimize(s);
  }
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * bytes));
}
BENCHMARK_CAPTURE(BM_ReadSession, plain_32MB, false)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_ReadSession, gzip_12MB, true)->Unit(benchmark::kMillisecond);

// Everything `astrocal solve` does: read, integrate, star attitudes, condition, Gauss–Newton, §8–§9.
void BM_FileToBeta(benchmark::State& state, bool gzip) {
  const std::string path = gzip ? kGz : PlainCopy();
  for (auto _ : state) {
    auto s = format::ReadSessionFile(path);
    auto cal = IncrementalCalibration::Create(s->device);
    if (!ReplaySession(s->epochs, s->imu, *cal).ok()) state.SkipWithError("replay failed");
    auto result = cal->Solve();
    if (!result.ok()) state.SkipWithError(result.status().message().c_str());
    benchmark::DoNotOptimize(result);
  }
}
BENCHMARK_CAPTURE(BM_FileToBeta, plain, false)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_FileToBeta, gzip, true)->Unit(benchmark::kMillisecond);

// The solve alone, from a session already in memory.
void BM_ReplayAndSolve(benchmark::State& state) {
  auto s = format::ReadSessionFile(kGz);
  for (auto _ : state) {
    auto cal = IncrementalCalibration::Create(s->device);
    if (!ReplaySession(s->epochs, s->imu, *cal).ok()) state.SkipWithError("replay failed");
    auto result = cal->Solve();
    benchmark::DoNotOptimize(result);
  }
}
BENCHMARK(BM_ReplayAndSolve)->Unit(benchmark::kMillisecond);

// One estimator on the 72 increments of the session, already replayed (issue 6).
const IncrementalCalibration& ReplayedPaper() {
  static const IncrementalCalibration cal = [] {
    auto s = format::ReadSessionFile(kGz);
    auto c = IncrementalCalibration::Create(s->device);
    (void)ReplaySession(s->epochs, s->imu, *c);
    return std::move(c).value();
  }();
  return cal;
}

void BM_Estimator(benchmark::State& state, EstimatorKind kind) {
  const IncrementalCalibration& cal = ReplayedPaper();
  const SessionView view{&cal.device(), cal.epochs(), cal.increments()};
  EstimatorOptions o;
  o.kind = kind;
  for (auto _ : state) {
    auto est = Estimate(view, o);
    if (!est.ok()) state.SkipWithError(est.status().message().c_str());
    benchmark::DoNotOptimize(est);
  }
}
BENCHMARK_CAPTURE(BM_Estimator, paper, EstimatorKind::kPaper)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_Estimator, weighted, EstimatorKind::kWeighted)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_Estimator, robust, EstimatorKind::kRobust)->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_Estimator, batch, EstimatorKind::kBatch)->Unit(benchmark::kMillisecond);

void BM_CramerRaoBound(benchmark::State& state) {
  const IncrementalCalibration& cal = ReplayedPaper();
  const SessionView view{&cal.device(), cal.epochs(), cal.increments()};
  const Matrix3d C = so3::EulerToMatrix(Vector3d(32, -7, 12) * so3::kDegToRad);
  for (auto _ : state) benchmark::DoNotOptimize(ComputeCramerRao(view, C));
}
BENCHMARK(BM_CramerRaoBound)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace astrocal
