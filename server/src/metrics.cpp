#include "metrics.h"

#include <fmt/format.h>
#include <sys/resource.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <sstream>
#include <vector>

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

void Metrics::CountError(std::string_view code, std::string_view transport) {
  std::lock_guard<std::mutex> lock(errors_mutex_);
  ++errors_[{std::string(code), std::string(transport)}];
}

void Metrics::SetBuildInfo(std::string version, std::string commit, bool dirty, std::string date) {
  build_version_ = std::move(version);
  build_commit_ = std::move(commit);
  build_dirty_ = dirty;
  build_date_ = std::move(date);
}

namespace {

// A label value in the text format: backslash, double quote and line feed escaped.
std::string LabelValue(const std::string& v) {
  std::string out;
  for (char c : v) {
    if (c == '\\' || c == '"') out += '\\';
    if (c == '\n') {
      out += "\\n";
      continue;
    }
    out += c;
  }
  return out;
}

// The process's series (process_cpu_seconds_total, process_resident_memory_bytes,
// process_virtual_memory_bytes, process_open_fds, process_max_fds, process_start_time_seconds,
// process_threads) in Prometheus's text format, from /proc/self; what cannot be read is left out.
std::string RenderProcessMetrics() {
  std::string out;
  const auto series = [&](const char* name, const char* type, const char* help, const std::string& value) {
    out += fmt::format("# HELP {} {}\n# TYPE {} {}\n{} {}\n", name, help, name, type, name, value);
  };
  const long ticks = sysconf(_SC_CLK_TCK), page = sysconf(_SC_PAGESIZE);
  // /proc/self/stat: the fields after the command's closing parenthesis (proc(5)): 3 state … 14 utime, 15
  // stime, 20 num_threads, 22 starttime (clock ticks after boot), 23 vsize (bytes), 24 rss (pages).
  std::ifstream stat_file("/proc/self/stat");
  const std::string stat((std::istreambuf_iterator<char>(stat_file)), {});
  const size_t close = stat.rfind(')');
  if (close != std::string::npos && ticks > 0) {
    std::istringstream fields(stat.substr(close + 2));
    std::vector<std::string> f((std::istream_iterator<std::string>(fields)), {});
    const auto field = [&](size_t n) { return n - 3 < f.size() ? std::stod(f[n - 3]) : -1.0; };
    if (f.size() >= 22) {
      series("process_cpu_seconds_total", "counter", "Total user and system CPU time spent in seconds.",
             fmt::format("{}", (field(14) + field(15)) / static_cast<double>(ticks)));
      series("process_virtual_memory_bytes", "gauge", "Virtual memory size in bytes.",
             fmt::format("{:.0f}", field(23)));
      series("process_resident_memory_bytes", "gauge", "Resident memory size in bytes.",
             fmt::format("{:.0f}", field(24) * static_cast<double>(page)));
      series("process_threads", "gauge", "Number of OS threads in the process.",
             fmt::format("{:.0f}", field(20)));
      // The start: boot time (/proc/stat btime, read once) plus starttime.
      static const double btime = [] {
        std::ifstream proc_stat("/proc/stat");
        std::string key;
        double seconds = -1.0;
        while (proc_stat >> key) {
          if (key == "btime") {
            proc_stat >> seconds;
            break;
          }
          proc_stat.ignore(std::numeric_limits<std::streamsize>::max(), '\n');
        }
        return seconds;
      }();
      if (btime > 0.0)
        series("process_start_time_seconds", "gauge",
               "Start time of the process since unix epoch in seconds.",
               fmt::format("{}", btime + field(22) / static_cast<double>(ticks)));
    }
  }
  std::error_code ec;
  size_t fds = 0;
  for (auto it = std::filesystem::directory_iterator("/proc/self/fd", ec);
       !ec && it != std::filesystem::directory_iterator(); it.increment(ec))
    ++fds;
  if (!ec) series("process_open_fds", "gauge", "Number of open file descriptors.", std::to_string(fds));
  rlimit limit{};
  if (getrlimit(RLIMIT_NOFILE, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY)
    series("process_max_fds", "gauge", "Maximum number of open file descriptors.",
           std::to_string(limit.rlim_cur));
  return out;
}

}  // namespace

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
  out += fmt::format(
      "# HELP astrocal_build_info What was built: its version, git commit and build date\n"
      "# TYPE astrocal_build_info gauge\n"
      "astrocal_build_info{{version=\"{}\",commit=\"{}\",dirty=\"{}\",built=\"{}\"}} 1\n",
      LabelValue(build_version_), LabelValue(build_commit_), build_dirty_ ? "true" : "false",
      LabelValue(build_date_));
  {
    std::lock_guard<std::mutex> lock(errors_mutex_);
    out +=
        "# HELP astrocal_errors_total Requests answered with an error, by gRPC status and transport\n"
        "# TYPE astrocal_errors_total counter\n";
    for (const auto& [key, n] : errors_)
      out +=
          fmt::format("astrocal_errors_total{{code=\"{}\",transport=\"{}\"}} {}\n", key.first, key.second, n);
  }
  out += RenderProcessMetrics();
  return out;
}

}  // namespace astrocal::server
