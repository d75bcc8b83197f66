// Prometheus text metrics (GET /metrics): active sessions, samples and epochs ingested, ack latency, solves
// and their duration; every request refused, by its status code and transport, counted where the answer
// leaves (the gRPC interceptor, the REST port's HTTP layer); what was built (astrocal_build_info); and the
// process's own series (process_*, read from /proc/self as Prometheus's client libraries do).
#pragma once

#include <array>
#include <atomic>
#include <map>
#include <mutex>
#include <string>
#include <string_view>
#include <utility>

namespace astrocal::server {

class Histogram {
 public:
  static constexpr std::array<double, 12> kBounds = {0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025,
                                                     0.05,   0.1,   0.25,   0.5,   1.0,  5.0};
  void Observe(double seconds);
  std::string Render(const std::string& name, const std::string& help) const;

 private:
  mutable std::mutex mutex_;
  std::array<uint64_t, kBounds.size()> counts_{};
  uint64_t count_ = 0;
  double sum_ = 0.0;
};

struct Metrics {
  std::atomic<int64_t> open_sessions{0};
  std::atomic<int64_t> sessions_in_memory{0};    // open ones and at most a few hundred ended ones (issue 23)
  std::atomic<int64_t> body_bytes_in_flight{0};  // of limits.max_inflight_body_bytes (REST and gRPC)
  std::atomic<int64_t> samples_ingested{0};
  std::atomic<int64_t> epochs_ingested{0};
  std::atomic<int64_t> packets_acknowledged{0};
  std::atomic<int64_t> solves{0};
  std::atomic<int64_t> model_checked{0};       // stored calibrations whose estimator checked its model
  std::atomic<int64_t> model_inconsistent{0};  // … and found the header's error model contradicted (§15)
  Histogram ack_latency_s;
  Histogram solve_duration_s;
  // One request answered with an error: its gRPC status name ("NOT_FOUND") and "grpc" or "rest".
  void CountError(std::string_view code, std::string_view transport);
  // The labels of astrocal_build_info (set once at start, before the first Render).
  void SetBuildInfo(std::string version, std::string commit, bool dirty, std::string date);
  std::string Render() const;

 private:
  mutable std::mutex errors_mutex_;
  std::map<std::pair<std::string, std::string>, uint64_t> errors_;  // (code, transport)
  std::string build_version_ = "unknown", build_commit_ = "unknown", build_date_ = "unknown";
  bool build_dirty_ = false;
};

}  // namespace astrocal::server
