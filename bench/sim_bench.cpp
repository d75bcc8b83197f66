// The station simulator: the 36-minute `paper` session (73 epochs, 435 000 samples) in memory, and written.
#include <benchmark/benchmark.h>

#include <filesystem>

#include "astrocal/format/session_file.h"
#include "astrocal/format/simulated_session.h"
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
