// What one packet costs a session's job on the server (issue 24): the checks against the job as it is
// (Prepare), the digest of its stored payload, the job taking it in place (Apply) and the progress it answers
// (FillProgress), for a station of the real-time kind (packets of 20 samples at 200 Hz, the `paper` session's
// 36 minutes: 21 600 packets). The cost must not grow with the session: the packet after the 20 000th costs
// what the one after the 100th does.
//   build/release/bench/astrocal_bench --benchmark_filter=Packet
#include <benchmark/benchmark.h>

#include <chrono>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "session_job.h"

namespace astrocal::server {
namespace {

struct PaperPackets {
  DeviceDescription device;
  std::vector<v1::IngestRequest> packets;
};

const PaperPackets& Packets() {
  static const PaperPackets p = [] {
    sim::SimulationOptions o;
    o.seed = 7;
    o.serial = "BENCH-1";
    auto station = sim::Station::Create(o);
    auto s = station->Simulate(sim::BuiltInSky());
    const format::SessionFile f = format::ToSessionFile(*s, o);
    return PaperPackets{f.device, adapter::BuildPackets(f.device, f.epochs, f.imu, 20)};
  }();
  return p;
}

// The mean cost of a packet of samples only among the 1 000 after the first `state.range(0)` (fed untimed);
// the packets that bring an epoch (its stars solved, SPEC §3: one in ≈ 100 here) are timed apart, in the
// counter epoch_packet_us, since a window with one more epoch than another would hide the growth looked for.
void BM_PacketAfter(benchmark::State& state) {
  const PaperPackets& p = Packets();
  const auto after = static_cast<size_t>(state.range(0));
  constexpr size_t kTimed = 1000;
  if (after + kTimed > p.packets.size()) return state.SkipWithError("the session is shorter");
  const Limits limits;
  double epoch_packets_s = 0.0;
  int epoch_packets = 0;
  for (auto _ : state) {
    auto job = SessionJob::Create(p.device, CalibrationOptions{});
    for (size_t i = 0; i < after; ++i)
      if (!(*job)->ApplyStored(p.packets[i], DigestOf(StoredPayload(p.packets[i]))).ok())
        return state.SkipWithError("a packet was refused");
    double samples_only_s = 0.0;
    int samples_only = 0;
    for (size_t i = after; i < after + kTimed; ++i) {
      const auto t0 = std::chrono::steady_clock::now();
      const std::string payload = StoredPayload(p.packets[i]);
      auto prepared = (*job)->Prepare(p.packets[i], DigestOf(payload), limits);
      if (!prepared.ok()) return state.SkipWithError(prepared.status().message().c_str());
      (*job)->Apply(std::move(prepared).value());
      v1::Progress progress;  // what the acknowledgement carries and the watchers get
      (*job)->FillProgress(&progress);
      benchmark::DoNotOptimize(progress);
      const double dt_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      if (p.packets[i].epochs_size() > 0) {
        epoch_packets_s += dt_s;
        ++epoch_packets;
      } else {
        samples_only_s += dt_s;
        ++samples_only;
      }
    }
    state.SetIterationTime(samples_only_s / samples_only);
  }
  state.counters["packets_before"] = static_cast<double>(after);
  state.counters["epoch_packet_us"] = epoch_packets ? 1e6 * epoch_packets_s / epoch_packets : 0.0;
}
BENCHMARK(BM_PacketAfter)
    ->Arg(100)
    ->Arg(1000)
    ->Arg(5000)
    ->Arg(10000)
    ->Arg(20000)
    ->UseManualTime()
    ->Iterations(10)
    ->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace astrocal::server
