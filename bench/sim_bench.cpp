// The station simulator: the 36-minute `paper` session (73 epochs, 435 000 samples) in memory, and written;
// and the planner's one plan (SPEC §16) on an adaptive session, what the server makes after each new epoch.
#include <benchmark/benchmark.h>

#include <filesystem>

#include "astrocal/core/calibration.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/planner.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/adaptive.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/station.h"

namespace astrocal {
namespace {

void BM_SimulatePaper(benchmark::State& state) {
  const sim::SkyIndex& sky = sim::BuiltInSky();
  sim::SimulationOptions o;
  for (auto _ : state) {
    auto station = sim::Station::Create(o);
    auto s = station->Simulate(sky);
    benchmark::DoNotOptimize(s);
  }
}
BENCHMARK(BM_SimulatePaper)->Unit(benchmark::kMillisecond);

void BM_SimulatePaperToFile(benchmark::State& state, const char* name) {
  const sim::SkyIndex& sky = sim::BuiltInSky();
  sim::SimulationOptions o;
  const std::string path = (std::filesystem::temp_directory_path() / name).string();
  for (auto _ : state) {
    auto station = sim::Station::Create(o);
    auto s = station->Simulate(sky);
    if (!format::WriteSessionFile(format::ToSessionFile(*s, o), path).ok())
      state.SkipWithError("write failed");
  }
  std::filesystem::remove(path);
}
BENCHMARK_CAPTURE(BM_SimulatePaperToFile, plain, "astrocal_bench_sim.jsonl")->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_SimulatePaperToFile, gzip, "astrocal_bench_sim.jsonl.gz")->Unit(benchmark::kMillisecond);

// One plan at the end of the adaptive session of `astrocal simulate --scenario adaptive --seed 41
// --target-sigma-arcsec 3.2` (16 epochs, 200 Hz): 16 candidate holds of up to 6 epochs each predicted through
// the §4 integrator on noise-free samples, then marginalised (the server's live plan after an epoch).
void BM_PlanNextHold(benchmark::State& state) {
  sim::SimulationOptions o;
  o.seed = 41;
  sim::AdaptiveOptions a;
  a.planner.target_sigma_rad = Vector3d::Constant(3.2 * so3::kArcsecToRad);
  const Result<sim::AdaptiveSession> adaptive = sim::SimulateAdaptive(o, a, sim::BuiltInSky());
  if (!adaptive.ok()) return state.SkipWithError(adaptive.status().message().c_str());
  const sim::SimulatedSession& s = adaptive->session;
  Result<IncrementalCalibration> cal = IncrementalCalibration::Create(s.device);
  if (!cal.ok() || !ReplaySession(s.epochs, s.imu, *cal).ok()) return state.SkipWithError("replay failed");
  const SessionView view{&cal->device(), cal->epochs(), cal->increments()};
  const Result<Matrix3d> C = HandEyeRotation(view.increments);
  if (!C.ok()) return state.SkipWithError(C.status().message().c_str());
  PlannerOptions planner = a.planner;
  planner.epoch_spacing_s = o.epoch_spacing_s;
  for (auto _ : state) {
    Result<HoldPlan> plan = PlanNextHold(view, *C, planner);
    benchmark::DoNotOptimize(plan);
  }
  state.counters["epochs"] = static_cast<double>(view.epochs.size());
}
BENCHMARK(BM_PlanNextHold)->Unit(benchmark::kMillisecond);

void BM_BuiltInCatalogue(benchmark::State& state) {
  for (auto _ : state) {
    auto stars = sim::ParseCatalogCsv(sim::EmbeddedHipparcosCsv());
    sim::SkyIndex sky(std::move(stars).value());
    benchmark::DoNotOptimize(sky);
  }
}
BENCHMARK(BM_BuiltInCatalogue)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace astrocal
