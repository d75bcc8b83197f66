// astrocal_load: a bounded load of simulated stations for astrocal-server over gRPC (docs/PERFORMANCE.md).
//
// It is asynchronous (gRPC's callback API): a station is a bidirectional-stream reactor, not a thread, so one
// process on the server's own 2-core machine carries thousands of them. The stations share a few simulated
// `paper` sessions (--distinct, each under its own serial and session key) and stream them:
//   - flat out (the default): each station sends its next packet when the previous one is acknowledged, then
//     finishes its session (or leaves it open: --leave-open);
//   - in real time (--rate-hz R): a station sends its samples as a unit on a stand would, R per second in
//     packets of --samples-per-packet (default R/10: ten packets a second), each packet when its last sample
//     has been "measured" with its epochs; after --duration-s S (or the session's end) the session is
//     cancelled (a bounded load, not a calibration). The stations are out of phase, as on a line: station u
//     starts u/N of a packet interval after the first, so that N packets do not arrive in one burst.
// The acknowledgement time of a packet is measured from the moment it was due (its last sample) to its
// acknowledgement: a station that falls behind sees its queue in the figure.
// --finishers F: F more stations stream whole sessions flat out before the real-time load starts and leave
// them open; at --finish-at-s T into the load all F are finished at once (issue 24: what a solve costs the
// others). --probe-hz Q: GetSession of a random open session Q times a second, its latency measured.
// Percentiles are given over the whole load and, with finishers, over the window in which they were solved.
// --json prints one JSON object instead of the lines for people. Exit 0 when every packet was acknowledged
// and every session ended as asked, 1 otherwise.
#include <grpcpp/grpcpp.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <memory>
#include <mutex>
#include <queue>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/grpc_runtime.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/v1/calibration.grpc.pb.h"

namespace {

using namespace astrocal;
using Clock = std::chrono::steady_clock;

struct Options {
  std::string server = "127.0.0.1:50051";
  int stations = 8, samples_per_packet = 0, distinct = 8, connections = 0, finishers = 0;
  double rate_hz = 0.0, duration_s = 60.0, finish_at_s = -1.0, probe_hz = 0.0;
  bool json = false, leave_open = false;
};

// One simulated session, shared by the stations that stream it.
struct Script {
  v1::SessionHeader header;
  std::vector<v1::IngestRequest> packets;
  std::vector<int64_t> samples_through;  // samples up to and including packet k
};

// Latencies with the time they were measured (seconds since the load's start).
class Samples {
 public:
  void Add(double at_s, double latency_s) {
    std::lock_guard<std::mutex> lock(mutex_);
    values_.emplace_back(at_s, latency_s);
  }
  // The q-quantile in ms of the values measured in [from_s, to_s].
  double Percentile(double q, double from_s = -1e300, double to_s = 1e300) const {
    std::vector<double> v;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      for (const auto& [at, l] : values_)
        if (at >= from_s && at <= to_s) v.push_back(l);
    }
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    return 1e3 * v[std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())))];
  }
  size_t Count() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return values_.size();
  }

 private:
  mutable std::mutex mutex_;
  std::vector<std::pair<double, double>> values_;
};

class Load;

// One station: an Ingest stream on gRPC's callback API. Packets become due (the scheduler in real time, the
// previous acknowledgement flat out); one write is in flight at a time and a read is always outstanding.
class Station final : public grpc::ClientBidiReactor<v1::IngestRequest, v1::IngestResponse> {
 public:
  Station(Load* load, int index, const Script* script, bool real_time)
      : load_(load), index_(index), script_(script), real_time_(real_time) {}

  int index() const { return index_; }
  const Script& script() const { return *script_; }
  const std::string& session_id() const { return session_id_; }

  void Begin(v1::CalibrationService::Stub* stub, std::string session_id, size_t packets_to_send);
  void Due(Clock::time_point at);  // the next packet is due
  bool Failed() const { return failed_; }
  int64_t Acknowledged() const { return acked_; }
  int64_t SamplesAcknowledged() const { return samples_acked_; }
  size_t ToSend() const { return to_send_; }

  void OnWriteDone(bool ok) override;
  void OnReadDone(bool ok) override;
  void OnDone(const grpc::Status& status) override;

 private:
  void WriteNextLocked();

  Load* load_;
  const int index_;
  const Script* script_;
  const bool real_time_;
  std::string session_id_;
  grpc::ClientContext context_;
  std::mutex mutex_;
  std::deque<Clock::time_point> due_;  // due times of the packets written or waiting, not yet acknowledged
  size_t due_count_ = 0, written_ = 0, to_send_ = 0;
  bool writing_ = false, writes_done_ = false;
  bool ended_ = false;  // the stream is over (a failed read or write, or OnDone): nothing more is written
  v1::IngestRequest out_;
  v1::IngestResponse ack_;
  std::atomic<int64_t> acked_{0}, samples_acked_{0};
  std::atomic<bool> failed_{false};
};

class Load {
 public:
  explicit Load(Options o) : o_(std::move(o)) {}
  int Run();

  // From the stations' reactors.
  void Acknowledged(Clock::time_point due) {
    const auto now = Clock::now();
    acks_.Add(Seconds(now), std::chrono::duration<double>(now - due).count());
  }
  void StreamEnded(Station* s, const grpc::Status& status);

 private:
  double Seconds(Clock::time_point t) const { return std::chrono::duration<double>(t - start_).count(); }
  std::vector<Script> Simulate() const;
  v1::CalibrationService::Stub* Stub(int station) {
    return stubs_[static_cast<size_t>(station) % stubs_.size()].get();
  }
  bool OpenAll(std::vector<std::unique_ptr<Station>>& stations, const std::string& prefix, bool whole);
  void Schedule(std::vector<std::unique_ptr<Station>>& stations);
  void Probe(const std::atomic<bool>& stop);
  void FinishAll(std::vector<std::unique_ptr<Station>>& finishers);
  int Report(double seconds);

  Options o_;
  bool real_time_ = false;
  std::vector<Script> scripts_;
  std::vector<std::unique_ptr<v1::CalibrationService::Stub>> stubs_;
  Clock::time_point start_;
  Samples acks_, gets_, finishes_;
  double finish_from_s_ = -1.0, finish_to_s_ = -1.0;
  std::mutex mutex_;
  std::condition_variable ended_cv_;
  int streams_ended_ = 0, ended_failed_ = 0, sessions_ended_ = 0, sessions_failed_ = 0, opens_failed_ = 0;
  int64_t packets_ = 0, samples_ = 0;
  std::vector<std::string> errors_;
  std::vector<std::string> probe_ids_;
};

void Station::Begin(v1::CalibrationService::Stub* stub, std::string session_id, size_t packets_to_send) {
  session_id_ = std::move(session_id);
  to_send_ = packets_to_send;
  stub->async()->Ingest(&context_, this);
  StartRead(&ack_);
  StartCall();
  if (to_send_ == 0) StartWritesDone();
}

void Station::Due(Clock::time_point at) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (ended_ || due_count_ >= to_send_) return;
  ++due_count_;
  due_.push_back(at);
  if (!writing_) WriteNextLocked();
}

void Station::WriteNextLocked() {
  out_ = script_->packets[written_];
  out_.set_session_id(session_id_);
  writing_ = true;
  StartWrite(&out_);
}

void Station::OnWriteDone(bool ok) {
  std::lock_guard<std::mutex> lock(mutex_);
  writing_ = false;
  if (!ok) {  // the stream ended (OnDone says why)
    failed_ = true;
    ended_ = true;
    return;
  }
  ++written_;
  if (!ended_ && written_ < due_count_) WriteNextLocked();
}

void Station::OnReadDone(bool ok) {
  if (!ok) {  // the server ended the stream (a refused packet): OnDone follows, nothing more is written
    std::lock_guard<std::mutex> lock(mutex_);
    ended_ = true;
    return;
  }
  Clock::time_point due;
  bool all = false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (due_.empty()) {  // an answer nothing asked for
      failed_ = true;
      return;
    }
    due = due_.front();
    due_.pop_front();
    ++acked_;
    samples_acked_ = script_->samples_through[static_cast<size_t>(acked_ - 1)];
    all = static_cast<size_t>(acked_) == to_send_;
    if (all && !writes_done_) {
      writes_done_ = true;
      StartWritesDone();
    }
  }
  load_->Acknowledged(due);
  if (!all) {
    StartRead(&ack_);
    if (!real_time_) Due(Clock::now());
  }
}

void Station::OnDone(const grpc::Status& status) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    ended_ = true;
  }
  load_->StreamEnded(this, status);
}

std::vector<Script> Load::Simulate() const {
  const int count = std::min(o_.distinct, o_.stations + o_.finishers);
  std::vector<Script> scripts(static_cast<size_t>(count));
  std::vector<std::thread> threads;
  for (int k = 0; k < count; ++k)
    threads.emplace_back([&, k] {
      sim::SimulationOptions so;
      so.seed = 1000 + static_cast<uint64_t>(k);
      so.serial = "LOAD-" + std::to_string(k);
      auto station = sim::Station::Create(so);
      auto s = station->Simulate(sim::BuiltInSky());
      const format::SessionFile f = format::ToSessionFile(*s, so);
      Script& script = scripts[static_cast<size_t>(k)];
      script.header = adapter::ToProto(f.device);
      script.packets = adapter::BuildPackets(f.device, f.epochs, f.imu, o_.samples_per_packet);
      int64_t total = 0;
      for (const auto& p : script.packets)
        script.samples_through.push_back(total += p.imu().rho_rad_size() / 3);
    });
  for (auto& t : threads) t.join();
  return scripts;
}

bool Load::OpenAll(std::vector<std::unique_ptr<Station>>& stations, const std::string& prefix, bool whole) {
  const auto run_id = Clock::now().time_since_epoch().count();
  std::mutex m;
  std::condition_variable cv;
  size_t answered = 0;
  std::vector<std::string> ids(stations.size());
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts(stations.size());
  std::vector<v1::OpenSessionRequest> requests(stations.size());
  std::vector<v1::OpenSessionResponse> responses(stations.size());
  // At most 64 opens in flight: an open is a commit, and the stations of a line do not all start at once.
  size_t next = 0;
  std::function<void()> open_next = [&] {
    size_t i;
    {
      std::lock_guard<std::mutex> lock(m);
      if (next >= stations.size()) return;
      i = next++;
    }
    Station& s = *stations[i];
    requests[i].mutable_header()->CopyFrom(s.script().header);
    requests[i].mutable_header()->set_serial(prefix + std::to_string(s.index()));
    requests[i].set_session_key("load-" + std::to_string(run_id) + "-" + prefix + std::to_string(s.index()));
    contexts[i] = std::make_unique<grpc::ClientContext>();
    contexts[i]->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
    Stub(s.index())->async()->OpenSession(contexts[i].get(), &requests[i], &responses[i],
                                          [&, i](grpc::Status st) {
                                            // The next open first: once `answered` reaches the count the
                                            // waiter may return and m, cv and open_next are gone, so nothing
                                            // of them is touched after the lock is let go.
                                            open_next();
                                            std::lock_guard<std::mutex> lock(m);
                                            if (st.ok()) {
                                              ids[i] = responses[i].session_id();
                                            } else {
                                              std::lock_guard<std::mutex> l2(mutex_);
                                              ++opens_failed_;
                                              if (errors_.size() < 5)
                                                errors_.push_back("open: " + st.error_message());
                                            }
                                            ++answered;
                                            cv.notify_all();
                                          });
  };
  for (int k = 0; k < 64; ++k) open_next();
  std::unique_lock<std::mutex> lock(m);
  cv.wait(lock, [&] { return answered == stations.size(); });
  lock.unlock();
  // Every open answered first: a refusal ends the load before any stream has begun (a Station destroyed with
  // its call under way would be called back into freed memory).
  for (size_t i = 0; i < stations.size(); ++i)
    if (ids[i].empty()) return false;
  for (size_t i = 0; i < stations.size(); ++i) {
    size_t n = stations[i]->script().packets.size();
    if (real_time_ && !whole) {
      const int64_t budget = static_cast<int64_t>(o_.duration_s * o_.rate_hz);
      const auto& through = stations[i]->script().samples_through;
      n = static_cast<size_t>(std::upper_bound(through.begin(), through.end(), budget) - through.begin());
    }
    stations[i]->Begin(Stub(stations[i]->index()), ids[i], n);
  }
  return true;
}

// Real time: one thread hands each station its packets when they are due, out of phase.
void Load::Schedule(std::vector<std::unique_ptr<Station>>& stations) {
  using Entry = std::pair<Clock::time_point, size_t>;  // (due, station)
  std::priority_queue<Entry, std::vector<Entry>, std::greater<>> queue;
  std::vector<size_t> next(stations.size(), 0);
  const double interval_s = o_.samples_per_packet / o_.rate_hz;
  const auto began = Clock::now();
  const auto at = [&](size_t i, size_t k) {
    const double phase_s = interval_s * static_cast<double>(i) / static_cast<double>(stations.size());
    const double due_s = phase_s + static_cast<double>(stations[i]->script().samples_through[k]) / o_.rate_hz;
    return began + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(due_s));
  };
  for (size_t i = 0; i < stations.size(); ++i)
    if (stations[i]->ToSend() > 0) queue.emplace(at(i, 0), i);
  while (!queue.empty()) {
    const auto [due, i] = queue.top();
    std::this_thread::sleep_until(due);
    queue.pop();
    stations[i]->Due(due);
    if (++next[i] < stations[i]->ToSend()) queue.emplace(at(i, next[i]), i);
  }
}

void Load::Probe(const std::atomic<bool>& stop) {
  std::mt19937 rng(7);
  std::vector<std::string> ids;
  while (!stop) {
    std::this_thread::sleep_for(std::chrono::duration<double>(1.0 / o_.probe_hz));
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    v1::GetSessionRequest req;
    req.set_session_id(probe_ids_[rng() % probe_ids_.size()]);
    v1::Progress progress;
    const auto t0 = Clock::now();
    const grpc::Status st = Stub(static_cast<int>(rng() % 1024))->GetSession(&ctx, req, &progress);
    if (st.ok()) gets_.Add(Seconds(t0), std::chrono::duration<double>(Clock::now() - t0).count());
  }
}

void Load::FinishAll(std::vector<std::unique_ptr<Station>>& finishers) {
  std::mutex m;
  std::condition_variable cv;
  size_t answered = 0;
  std::vector<grpc::ClientContext> contexts(finishers.size());
  std::vector<v1::FinishSessionRequest> requests(finishers.size());
  std::vector<v1::Calibration> calibrations(finishers.size());
  const auto t0 = Clock::now();
  finish_from_s_ = Seconds(t0);
  for (size_t i = 0; i < finishers.size(); ++i) {
    requests[i].set_session_id(finishers[i]->session_id());
    contexts[i].set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(300));
    Stub(finishers[i]->index())
        ->async()
        ->FinishSession(&contexts[i], &requests[i], &calibrations[i], [&, i](grpc::Status st) {
          finishes_.Add(Seconds(t0), std::chrono::duration<double>(Clock::now() - t0).count());
          std::lock_guard<std::mutex> lock(m);
          if (!st.ok()) {
            std::lock_guard<std::mutex> l2(mutex_);
            ++sessions_failed_;
            if (errors_.size() < 5) errors_.push_back("finish: " + st.error_message());
          }
          ++answered;
          cv.notify_all();
        });
  }
  std::unique_lock<std::mutex> lock(m);
  cv.wait(lock, [&] { return answered == finishers.size(); });
  finish_to_s_ = Seconds(Clock::now());
}

void Load::StreamEnded(Station* s, const grpc::Status& status) {
  const bool ok = status.ok() && !s->Failed() && static_cast<size_t>(s->Acknowledged()) == s->ToSend();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    ++streams_ended_;
    if (!ok) {
      ++ended_failed_;
      if (errors_.size() < 5)
        errors_.push_back("station " + std::to_string(s->index()) + ": " +
                          (status.ok() ? "acknowledged " + std::to_string(s->Acknowledged()) + " of " +
                                             std::to_string(s->ToSend())
                                       : status.error_message()));
    }
    if (s->index() < o_.stations) {  // the finishers' uploads are not the load
      packets_ += s->Acknowledged();
      samples_ += s->SamplesAcknowledged();
    }
    // Under the lock: once the count is full Run may return and this Load be gone, so nothing of it is
    // touched after the lock is let go.
    ended_cv_.notify_all();
  }
}

int Load::Run() {
  real_time_ = o_.rate_hz > 0.0;
  if (o_.samples_per_packet == 0)
    o_.samples_per_packet = real_time_ ? std::max(1, static_cast<int>(o_.rate_hz / 10.0)) : 2000;
  if (o_.connections == 0) o_.connections = std::max(1, std::min(64, (o_.stations + 15) / 16));
  scripts_ = Simulate();
  for (int c = 0; c < o_.connections; ++c) {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);  // its own TCP connection
    args.SetMaxReceiveMessageSize(64 << 20);
    stubs_.push_back(v1::CalibrationService::NewStub(
        grpc::CreateCustomChannel(o_.server, grpc::InsecureChannelCredentials(), args)));
  }
  start_ = Clock::now();
  // The finishers' whole sessions first, flat out, left open.
  std::vector<std::unique_ptr<Station>> finishers;
  for (int f = 0; f < o_.finishers; ++f)
    finishers.push_back(std::make_unique<Station>(
        this, o_.stations + f, &scripts_[static_cast<size_t>(f) % scripts_.size()], false));
  if (!finishers.empty()) {
    if (!OpenAll(finishers, "FINISH-", true)) return Report(0.0);
    for (auto& s : finishers) s->Due(Clock::now());
    std::unique_lock<std::mutex> lock(mutex_);
    ended_cv_.wait(lock, [&] { return streams_ended_ == o_.finishers; });
  }
  std::vector<std::unique_ptr<Station>> stations;
  for (int u = 0; u < o_.stations; ++u)
    stations.push_back(
        std::make_unique<Station>(this, u, &scripts_[static_cast<size_t>(u) % scripts_.size()], real_time_));
  start_ = Clock::now();
  if (!OpenAll(stations, "LOAD-", false)) return Report(0.0);
  const auto load_began = Clock::now();
  for (const auto& s : stations) probe_ids_.push_back(s->session_id());
  std::atomic<bool> stop_probe{false};
  std::thread probe;
  if (o_.probe_hz > 0.0) probe = std::thread([&] { Probe(stop_probe); });
  std::thread finish;
  if (!finishers.empty())
    finish = std::thread([&] {
      const double at_s = o_.finish_at_s >= 0.0 ? o_.finish_at_s : (real_time_ ? o_.duration_s / 2 : 0.0);
      std::this_thread::sleep_until(
          load_began + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(at_s)));
      FinishAll(finishers);
    });
  if (real_time_) {
    Schedule(stations);
  } else {
    for (auto& s : stations) s->Due(Clock::now());
  }
  {
    std::unique_lock<std::mutex> lock(mutex_);
    ended_cv_.wait(lock, [&] { return streams_ended_ == o_.finishers + o_.stations; });
  }
  const double seconds = std::chrono::duration<double>(Clock::now() - load_began).count();
  if (finish.joinable()) finish.join();
  stop_probe = true;
  if (probe.joinable()) probe.join();
  // End the sessions: cancelled in real time (a bounded load), finished flat out, or left open.
  if (!o_.leave_open) {
    std::mutex m;
    std::condition_variable cv;
    size_t answered = 0;
    std::vector<grpc::ClientContext> contexts(stations.size());
    std::vector<v1::CancelSessionRequest> cancels(stations.size());
    std::vector<v1::FinishSessionRequest> finishes(stations.size());
    std::vector<v1::Progress> progress(stations.size());
    std::vector<v1::Calibration> calibrations(stations.size());
    for (size_t i = 0; i < stations.size(); ++i) {
      contexts[i].set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(600));
      auto done = [&](grpc::Status st) {
        std::lock_guard<std::mutex> lock(m);
        if (st.ok()) {
          ++sessions_ended_;
        } else {
          ++sessions_failed_;
          std::lock_guard<std::mutex> l2(mutex_);
          if (errors_.size() < 5) errors_.push_back("end: " + st.error_message());
        }
        ++answered;
        cv.notify_all();
      };
      if (real_time_) {
        cancels[i].set_session_id(stations[i]->session_id());
        cancels[i].set_reason("astrocal_load: the load's duration is over");
        Stub(stations[i]->index())->async()->CancelSession(&contexts[i], &cancels[i], &progress[i], done);
      } else {
        finishes[i].set_session_id(stations[i]->session_id());
        Stub(stations[i]->index())
            ->async()
            ->FinishSession(&contexts[i], &finishes[i], &calibrations[i], done);
      }
    }
    std::unique_lock<std::mutex> lock(m);
    cv.wait(lock, [&] { return answered == stations.size(); });
  }
  return Report(seconds);
}

int Load::Report(double seconds) {
  const bool ok = opens_failed_ == 0 && ended_failed_ == 0 && sessions_failed_ == 0 &&
                  streams_ended_ == o_.stations + o_.finishers;
  const double pps = seconds > 0 ? static_cast<double>(packets_) / seconds : 0.0;
  const double sps = seconds > 0 ? static_cast<double>(samples_) / seconds : 0.0;
  const double w0 = finish_from_s_, w1 = finish_to_s_;
  if (o_.json) {
    std::printf(
        "{\"stations\": %d, \"connections\": %d, \"rate_hz\": %g, \"duration_s\": %.3f, "
        "\"samples_per_packet\": "
        "%d, \"packets\": %lld, \"samples\": %lld, \"packets_per_s\": %.1f, \"samples_per_s\": %.1f, "
        "\"ack_p50_ms\": %.3f, \"ack_p90_ms\": %.3f, \"ack_p99_ms\": %.3f, \"ack_max_ms\": %.3f, "
        "\"get_p50_ms\": %.3f, \"get_p99_ms\": %.3f, \"gets\": %zu, \"finishers\": %d, \"finish_window_s\": "
        "%.3f, "
        "\"ack_p99_while_finishing_ms\": %.3f, \"get_p99_while_finishing_ms\": %.3f, \"finish_max_s\": %.3f, "
        "\"failed_streams\": %d, \"failed_opens\": %d, \"failed_sessions\": %d",
        o_.stations, o_.connections, o_.rate_hz, seconds, o_.samples_per_packet,
        static_cast<long long>(packets_), static_cast<long long>(samples_), pps, sps, acks_.Percentile(0.5),
        acks_.Percentile(0.9), acks_.Percentile(0.99), acks_.Percentile(1.0), gets_.Percentile(0.5),
        gets_.Percentile(0.99), gets_.Count(), o_.finishers, w1 - w0, acks_.Percentile(0.99, w0, w1),
        gets_.Percentile(0.99, w0, w1), finishes_.Percentile(1.0) / 1e3, ended_failed_, opens_failed_,
        sessions_failed_);
    std::printf(", \"errors\": [");
    for (size_t i = 0; i < errors_.size(); ++i) {
      std::string e;
      for (char c : errors_[i]) e += (c == '"' || c == '\\') ? ' ' : c;
      std::printf("%s\"%s\"", i ? ", " : "", e.c_str());
    }
    std::printf("]}\n");
    return ok ? 0 : 1;
  }
  std::printf(
      "%d stations on %d connection(s), %lld packets of %d samples, %lld samples in %.2f s: %.0f packets/s, "
      "%.2f M samples/s\n",
      o_.stations, o_.connections, static_cast<long long>(packets_), o_.samples_per_packet,
      static_cast<long long>(samples_), seconds, pps, sps / 1e6);
  std::printf("ack (from due to acknowledged): p50 %.2f ms, p90 %.2f ms, p99 %.2f ms, max %.2f ms\n",
              acks_.Percentile(0.5), acks_.Percentile(0.9), acks_.Percentile(0.99), acks_.Percentile(1.0));
  if (gets_.Count() > 0)
    std::printf("GetSession: p50 %.2f ms, p99 %.2f ms (%zu)\n", gets_.Percentile(0.5), gets_.Percentile(0.99),
                gets_.Count());
  if (o_.finishers > 0)
    std::printf("%d sessions finished at once in %.2f s: meanwhile ack p99 %.2f ms, GetSession p99 %.2f ms\n",
                o_.finishers, w1 - w0, acks_.Percentile(0.99, w0, w1), gets_.Percentile(0.99, w0, w1));
  std::printf("%d failed stream(s), %d failed open(s), %d failed session end(s)\n", ended_failed_,
              opens_failed_, sessions_failed_);
  for (const auto& e : errors_) std::printf("  %s\n", e.c_str());
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  astrocal::adapter::PrepareGrpcRuntime();
  CLI::App app{"astrocal_load — a bounded load of simulated stations for astrocal-server"};
  Options o;
  app.add_option("--server", o.server)->capture_default_str();
  app.add_option("--stations", o.stations)->capture_default_str()->check(CLI::Range(1, 16384));
  app.add_option("--rate-hz", o.rate_hz, "real time: samples per second per station (0: flat out)")
      ->check(CLI::Range(0.0, 100000.0));
  app.add_option("--duration-s", o.duration_s, "real time: how long each station streams")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 86400.0));
  app.add_option("--samples-per-packet", o.samples_per_packet)->check(CLI::Range(1, 100000));
  app.add_option("--distinct", o.distinct, "distinct simulated sessions the stations share")
      ->capture_default_str()
      ->check(CLI::Range(1, 1024));
  app.add_option("--connections", o.connections, "TCP connections the stations share (default: one per 16)")
      ->check(CLI::Range(1, 16384));
  app.add_option("--finishers", o.finishers, "sessions streamed first and finished at once during the load")
      ->check(CLI::Range(0, 1024));
  app.add_option("--finish-at-s", o.finish_at_s, "when the finishers finish (default: half the duration)");
  app.add_option("--probe-hz", o.probe_hz, "GetSession calls a second during the load")
      ->check(CLI::Range(0.0, 1000.0));
  app.add_flag("--leave-open", o.leave_open, "flat out: leave the sessions open (to measure their memory)");
  app.add_flag("--json", o.json, "one JSON object on standard output");
  CLI11_PARSE(app, argc, argv);
  return Load(o).Run();
}
