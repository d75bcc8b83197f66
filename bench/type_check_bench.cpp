// What the type check (SPEC §19, issue 28) adds to a finish: the type's robust statistics from n other units
// (the reweighted MCD), and reading the other units' β from storage: their stored messages (the golden
// `paper` session's calibration with its artefacts, ≈ 65 KB each) read back from SQLite, and β and P_β,total
// read from each without the rest, against parsing each whole.
//   build/release/bench/astrocal_bench --benchmark_filter='Type|StoredBeta'
#include <benchmark/benchmark.h>

#include <filesystem>
#include <random>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/calibration.h"
#include "astrocal/core/type_check.h"
#include "astrocal/format/session_file.h"
#include "calibration_document.h"
#include "sqlite_storage.h"

namespace astrocal::server {
namespace {

// n units of a type mounted with 15″ per angle, each calibrated with 3″.
std::vector<TypeUnit> TypeUnits(int n) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> z;
  std::vector<TypeUnit> units(static_cast<size_t>(n));
  for (TypeUnit& u : units) {
    u.beta_rad = Vector3d(0.5, -0.1, 0.2) + Vector3d(z(rng), z(rng), z(rng)) * 15 * so3::kArcsecToRad;
    u.P_total_rad2 = Matrix3d::Identity() * std::pow(3 * so3::kArcsecToRad, 2);
  }
  return units;
}

void BM_TypeStatistics(benchmark::State& state) {
  const std::vector<TypeUnit> units = TypeUnits(static_cast<int>(state.range(0)));
  for (auto _ : state) benchmark::DoNotOptimize(EstimateType("T", units));
}
BENCHMARK(BM_TypeStatistics)->Arg(10)->Arg(20)->Arg(50)->Arg(200)->Arg(1000)->Unit(benchmark::kMillisecond);

// GetTypeStatistics' work after its read (SPEC §20): the type's statistics over every unit charted (the
// default line.chart_units is 500), then its four charts with limits from the first `baseline` units, each
// baseline unit checked against the others (§20.1).
void BM_TypeCharts(benchmark::State& state) {
  const std::vector<TypeUnit> units = TypeUnits(500);
  for (auto _ : state) {
    const TypeStatistics type = EstimateType("T", units);
    benchmark::DoNotOptimize(MakeTypeCharts(type, units, static_cast<int>(state.range(0))));
  }
}
BENCHMARK(BM_TypeCharts)->Arg(10)->Arg(50)->Arg(200)->Unit(benchmark::kMillisecond);

// The golden paper session's stored message, artefacts and all.
const std::string& StoredPaperCalibration() {
  static const std::string bytes = [] {
    auto file = format::ReadSessionFile(std::string(ASTROCAL_TEST_DATA_DIR) + "/golden/paper.jsonl.gz");
    if (!file.ok()) return std::string();
    auto cal = IncrementalCalibration::Create(file->device);
    if (!cal.ok() || !ReplaySession(file->epochs, file->imu, *cal).ok()) return std::string();
    auto solved = cal->Solve();
    return solved.ok() ? adapter::ToProto(*solved, /*with_artefacts=*/true).SerializeAsString()
                       : std::string();
  }();
  return bytes;
}

void BM_StoredBeta(benchmark::State& state, bool whole) {
  const std::string& bytes = StoredPaperCalibration();
  if (bytes.empty()) return state.SkipWithError("the golden session did not solve");
  for (auto _ : state) {
    if (whole) {
      v1::Calibration c;
      benchmark::DoNotOptimize(c.ParseFromString(bytes));
    } else {
      benchmark::DoNotOptimize(ReadStoredBeta(bytes));
    }
  }
  state.counters["message_bytes"] = static_cast<double>(bytes.size());
}
BENCHMARK_CAPTURE(BM_StoredBeta, beta_only, false)->Unit(benchmark::kMicrosecond);
BENCHMARK_CAPTURE(BM_StoredBeta, whole_message, true)->Unit(benchmark::kMicrosecond);

// A finish's read of its type: the latest calibrations of `range(0)` other units from SQLite (page cache
// warm), each one's β read.
void BM_TypeUnitsFromSqlite(benchmark::State& state) {
  const std::string& bytes = StoredPaperCalibration();
  if (bytes.empty()) return state.SkipWithError("the golden session did not solve");
  const auto dir = std::filesystem::temp_directory_path() / "astrocal_bench_type";
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  {
    auto storage = SqliteStorage::Open((dir / "type.db").string());
    if (!storage.ok()) return state.SkipWithError(storage.status().message().c_str());
    const int n = static_cast<int>(state.range(0));
    for (int i = 0; i < n; ++i) {
      SessionRecord s;
      s.id = s.session_key = "s-" + std::to_string(i);
      s.serial = "U-" + std::to_string(i);
      s.header = "header";
      bool created = false;
      CalibrationRecord r;
      r.serial = s.serial;
      r.created_utc = "2026-12-21T00:00:00Z";
      r.session_id = s.id;
      r.estimator = "batch";
      r.estimator_version = "bench";
      r.calibration = bytes;
      r.imu_type = "unit_type SNS-4 rev B";
      if (!(*storage)->CreateOrGetSession(s, &created).ok() || !(*storage)->StoreCalibration(r, "").ok())
        return state.SkipWithError("could not store the type's units");
    }
    for (auto _ : state) {
      auto latest = (*storage)->LatestCalibrationsOfImuType("unit_type SNS-4 rev B", "U-NEW", n);
      if (!latest.ok()) return state.SkipWithError(latest.status().message().c_str());
      for (const CalibrationRecord& r : *latest) benchmark::DoNotOptimize(ReadStoredBeta(r.calibration));
    }
  }
  std::filesystem::remove_all(dir);
}
BENCHMARK(BM_TypeUnitsFromSqlite)->Arg(20)->Arg(200)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace astrocal::server
