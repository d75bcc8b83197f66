#include "metrics.h"

#include <fmt/format.h>

namespace astrocal::server {

void Histogram::Observe(double s) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (size_t i = 0; i < kBounds.size(); ++i)
    if (s <= kBounds[i]) ++counts_[i];
  ++count_;
  sum_ += s;
}

std::string Histogram::Render(const std::string& name, const std::string& help) const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::string out = fmt::format("# HELP {} {}\n# TYPE {} histogram\n", name, help, name);
  for (size_t i = 0; i < kBounds.size(); ++i)
    out += fmt::format("{}_bucket{{le=\"{}\"}} {}\n", name, kBounds[i], counts_[i]);
  out += fmt::format("{}_bucket{{le=\"+Inf\"}} {}\n{}_sum {}\n{}_count {}\n", name, count_, name, sum_, name,
                     count_);
  return out;
}

void Metrics::CountError(const std::string& kind) {
  std::lock_guard<std::mutex> lock(errors_mutex_);
  ++errors_[kind];
}

std::string Metrics::Render() const {
  std::string out;
  const auto gauge = [&](const char* name, const char* type, const char* help, int64_t v) {
    out += fmt::format("# HELP {} {}\n# TYPE {} {}\n{} {}\n", name, help, name, type, name, v);
  };
  gauge("astrocal_open_sessions", "gauge", "Sessions open in this server", open_sessions.load());
  gauge("astrocal_sessions_in_memory", "gauge",
        "Sessions this server keeps in memory: its open ones and a bounded number of ended ones",
        sessions_in_memory.load());
  gauge("astrocal_request_body_bytes_in_flight", "gauge",
        "Bytes of request bodies being read or handled (REST and gRPC; limits.max_inflight_body_bytes)",
        body_bytes_in_flight.load());
  gauge("astrocal_samples_ingested_total", "counter", "IMU samples acknowledged", samples_ingested.load());
  gauge("astrocal_epochs_ingested_total", "counter", "Star epochs acknowledged", epochs_ingested.load());
  gauge("astrocal_packets_acknowledged_total", "counter", "Ingest packets acknowledged",
        packets_acknowledged.load());
  gauge("astrocal_solves_total", "counter", "Final solves stored as calibrations", solves.load());
  gauge("astrocal_model_checked_total", "counter",
        "Stored calibrations whose error model was checked against the data (SPEC 15)", model_checked.load());
  gauge("astrocal_model_inconsistent_total", "counter",
        "Stored calibrations whose data contradict the header's error model (widened; SPEC 15)",
        model_inconsistent.load());
  out += ack_latency_s.Render("astrocal_ack_latency_seconds",
                              "Time from a packet's arrival to its acknowledgement");
  out += solve_duration_s.Render("astrocal_solve_duration_seconds", "Duration of final solves");
  std::lock_guard<std::mutex> lock(errors_mutex_);
  out += "# HELP astrocal_errors_total Requests refused, by status\n# TYPE astrocal_errors_total counter\n";
  for (const auto& [kind, n] : errors_)
    out += fmt::format("astrocal_errors_total{{code=\"{}\"}} {}\n", kind, n);
  return out;
}

}  // namespace astrocal::server
