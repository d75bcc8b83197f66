// Load generator for astrocal-server: N stations stream simulated `paper` sessions at once over gRPC and
// finish them. Prints packets/s, samples/s and the round-trip time of a packet's acknowledgement (client
// side) as percentiles. Bounded: N sessions, then it stops.
// Flat out (the default): as fast as the server acknowledges.
// Real time (issue 15, --rate-hz R): each station sends its samples as a unit on a stand would, R per second
// in packets of --samples-per-packet (default R/10: ten packets a second), each packet when its last sample
// has been "measured", its epochs with it; after --duration-s S (or the session's end) the session is
// cancelled (a bounded load, not a calibration). The stations are out of phase, as on a line: station u
// starts u/N of a packet interval after the first, so that N packets do not arrive in one burst.
// --json prints one JSON object instead of the two lines.
// Usage: astrocal_load --server HOST:PORT [--stations 8] [--samples-per-packet N] [--rate-hz R --duration-s
// S]
//        [--json]
#include <grpcpp/grpcpp.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <mutex>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/v1/calibration.grpc.pb.h"

int main(int argc, char** argv) {
  CLI::App app{"astrocal_load — a bounded load of simulated stations for astrocal-server"};
  std::string server = "127.0.0.1:50051";
  int stations = 8, samples_per_packet = 0;
  double rate_hz = 0.0, duration_s = 60.0;
  bool json = false;
  app.add_option("--server", server)->capture_default_str();
  app.add_option("--rate-hz", rate_hz, "real time: samples per second per station (0: flat out)")
      ->check(CLI::Range(0.0, 100000.0));
  app.add_option("--duration-s", duration_s, "real time: how long each station streams")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 86400.0));
  app.add_flag("--json", json, "one JSON object on standard output");
  app.add_option("--stations", stations)->capture_default_str()->check(CLI::Range(1, 256));
  app.add_option("--samples-per-packet", samples_per_packet)->check(CLI::Range(1, 100000));
  CLI11_PARSE(app, argc, argv);
  const bool real_time = rate_hz > 0.0;
  if (samples_per_packet == 0)
    samples_per_packet = real_time ? std::max(1, static_cast<int>(rate_hz / 10.0)) : 2000;

  using namespace astrocal;
  std::vector<std::vector<v1::IngestRequest>> packets(static_cast<size_t>(stations));
  std::vector<v1::OpenSessionRequest> opens(static_cast<size_t>(stations));
  const auto run_id = std::chrono::steady_clock::now().time_since_epoch().count();
  for (int u = 0; u < stations; ++u) {
    sim::SimulationOptions o;
    o.seed = 1000 + static_cast<uint64_t>(u);
    o.serial = "LOAD-" + std::to_string(u);
    auto station = sim::Station::Create(o);
    auto s = station->Simulate(sim::BuiltInSky());
    const format::SessionFile f = format::ToSessionFile(*s, o);
    packets[static_cast<size_t>(u)] = adapter::BuildPackets(f.device, f.epochs, f.imu, samples_per_packet);
    *opens[static_cast<size_t>(u)].mutable_header() = adapter::ToProto(f.device);
    opens[static_cast<size_t>(u)].set_session_key("load-" + std::to_string(run_id) + "-" + std::to_string(u));
  }
  std::mutex mutex;
  std::vector<double> latencies;
  int64_t total_packets = 0, total_samples = 0, failures = 0;
  const auto start = std::chrono::steady_clock::now();
  std::vector<std::thread> threads;
  for (int u = 0; u < stations; ++u) {
    threads.emplace_back([&, u] {
      auto stub =
          v1::CalibrationService::NewStub(grpc::CreateChannel(server, grpc::InsecureChannelCredentials()));
      grpc::ClientContext octx;
      v1::OpenSessionResponse opened;
      if (!stub->OpenSession(&octx, opens[static_cast<size_t>(u)], &opened).ok()) {
        std::lock_guard<std::mutex> lock(mutex);
        ++failures;
        return;
      }
      std::vector<double> mine;
      int64_t samples = 0;
      grpc::ClientContext ictx;
      auto stream = stub->Ingest(&ictx);
      v1::IngestResponse ack;
      if (real_time)
        std::this_thread::sleep_for(std::chrono::duration<double>(
            samples_per_packet / rate_hz * static_cast<double>(u) / static_cast<double>(stations)));
      const auto began = std::chrono::steady_clock::now();
      int64_t sent_samples = 0;
      for (v1::IngestRequest p : packets[static_cast<size_t>(u)]) {
        p.set_session_id(opened.session_id());
        if (real_time) {
          // The packet leaves when its last sample exists: (samples so far) / R after the start.
          sent_samples += p.imu().rho_rad_size() / 3;
          const double due_s = static_cast<double>(sent_samples) / rate_hz;
          if (due_s > duration_s) break;
          std::this_thread::sleep_until(began +
                                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                            std::chrono::duration<double>(due_s)));
        }
        const auto t0 = std::chrono::steady_clock::now();
        if (!stream->Write(p) || !stream->Read(&ack)) break;
        mine.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
        samples += p.imu().rho_rad_size() / 3;
      }
      stream->WritesDone();
      const bool ok = stream->Finish().ok();
      grpc::ClientContext fctx;
      bool finished = false;
      if (real_time) {  // bounded: the session ends without a calibration
        v1::CancelSessionRequest cancel;
        cancel.set_session_id(opened.session_id());
        cancel.set_reason("astrocal_load: the load's duration is over");
        v1::Progress progress;
        finished = stub->CancelSession(&fctx, cancel, &progress).ok();
      } else {
        v1::FinishSessionRequest fin;
        fin.set_session_id(opened.session_id());
        v1::Calibration cal;
        finished = stub->FinishSession(&fctx, fin, &cal).ok();
      }
      std::lock_guard<std::mutex> lock(mutex);
      latencies.insert(latencies.end(), mine.begin(), mine.end());
      total_packets += static_cast<int64_t>(mine.size());
      total_samples += samples;
      if (!ok || !finished) ++failures;
    });
  }
  for (auto& t : threads) t.join();
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::sort(latencies.begin(), latencies.end());
  const auto pct = [&](double q) {
    return latencies.empty()
               ? 0.0
               : 1e3 * latencies[std::min(latencies.size() - 1, static_cast<size_t>(q * latencies.size()))];
  };
  if (json) {
    std::printf(
        "{\"stations\": %d, \"rate_hz\": %g, \"duration_s\": %.3f, \"samples_per_packet\": %d, "
        "\"packets\": %lld, \"samples\": %lld, \"packets_per_s\": %.1f, \"samples_per_s\": %.1f, "
        "\"ack_p50_ms\": %.3f, \"ack_p90_ms\": %.3f, \"ack_p99_ms\": %.3f, \"ack_max_ms\": %.3f, "
        "\"failed_sessions\": %lld}\n",
        stations, rate_hz, seconds, samples_per_packet, static_cast<long long>(total_packets),
        static_cast<long long>(total_samples), total_packets / seconds, total_samples / seconds, pct(0.5),
        pct(0.9), pct(0.99), pct(1.0), static_cast<long long>(failures));
    return failures == 0 ? 0 : 1;
  }
  std::printf(
      "%d stations, %lld packets of %d samples, %lld samples in %.2f s: %.0f packets/s, %.2f M samples/s\n",
      stations, static_cast<long long>(total_packets), samples_per_packet,
      static_cast<long long>(total_samples), seconds, total_packets / seconds, total_samples / seconds / 1e6);
  std::printf("ack round trip: p50 %.2f ms, p90 %.2f ms, p99 %.2f ms, max %.2f ms; %lld failed session(s)\n",
              pct(0.5), pct(0.9), pct(0.99), pct(1.0), static_cast<long long>(failures));
  return failures == 0 ? 0 : 1;
}
