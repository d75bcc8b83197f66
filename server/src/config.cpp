#include "config.h"

#include <charconv>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "astrocal/core/so3.h"

namespace astrocal::server {

Status Limits::Validate() const {
  if (max_message_bytes < 1024) return InvalidArgument("limits.max_message_bytes must be at least 1024");
  if (max_samples_per_packet < 1) return InvalidArgument("limits.max_samples_per_packet must be positive");
  if (max_epochs_per_packet < 1) return InvalidArgument("limits.max_epochs_per_packet must be positive");
  if (max_stars_per_epoch < 2) return InvalidArgument("limits.max_stars_per_epoch must be at least 2");
  if (max_open_sessions < 1) return InvalidArgument("limits.max_open_sessions must be positive");
  if (max_open_sessions_per_caller < 1)
    return InvalidArgument("limits.max_open_sessions_per_caller must be positive");
  if (max_inflight_body_bytes < max_message_bytes)
    return InvalidArgument(
        "limits.max_inflight_body_bytes must be at least limits.max_message_bytes (one body of the largest "
        "size must fit)");
  if (!(estimate_refresh_s >= 0.0 && estimate_refresh_s <= 3600.0))
    return InvalidArgument("limits.estimate_refresh_s must be in [0, 3600]");
  if (!(abandon_after_s >= 1.0 && abandon_after_s <= 1e7))
    return InvalidArgument("limits.abandon_after_s must be in [1, 1e7] s");
  if (!(stalled_after_s >= 1.0 && stalled_after_s <= 1e7))
    return InvalidArgument("limits.stalled_after_s must be in [1, 1e7] s");
  if (condition_due_increments < 1 || condition_due_increments > 1000000)
    return InvalidArgument("limits.condition_due_increments must be in [1, 1000000]");
  if (max_http_connections < 4 || max_http_connections > 4096)
    return InvalidArgument("limits.max_http_connections must be in [4, 4096]");
  if (!(http_request_timeout_s >= 0.5 && http_request_timeout_s <= 600.0))
    return InvalidArgument("limits.http_request_timeout_s must be in [0.5, 600] s");
  if (max_event_streams < 0 || max_event_streams > 4096)
    return InvalidArgument("limits.max_event_streams must be in [0, 4096]");
  return Status::Ok();
}

namespace {

bool IsLoopbackHost(const std::string& host) {
  return host == "127.0.0.1" || host == "localhost" || host == "[::1]" || host == "::1" ||
         host.rfind("127.", 0) == 0;
}

}  // namespace

Status ServerConfig::Validate() const {
  if (Status st = limits.Validate(); !st.ok()) return st;
  if (Status st = acceptance.Validate(); !st.ok()) return st;
  if (db_connections < 1 || db_connections > 64)
    return InvalidArgument("db_connections (--db-connections) must be in [1, 64]");
  if (!(cluster_lease_s >= 1.0 && cluster_lease_s <= 600.0))
    return InvalidArgument("cluster.lease_s must be in [1, 600] s");
  if (tls.cert.empty() != tls.key.empty())
    return InvalidArgument("tls.cert and tls.key (--tls-cert, --tls-key) are given together or not at all");
  if (!tls.client_ca.empty() && !tls.enabled())
    return InvalidArgument(
        "tls.client_ca (--tls-client-ca) needs tls.cert and tls.key: client certificates "
        "are verified over TLS");
  if (insecure) return Status::Ok();
  for (const auto& [name, address] : {std::pair<const char*, const std::string&>{"grpc_listen", grpc_listen},
                                      {"http_listen", http_listen}}) {
    std::string host;
    int port = 0;
    if (!SplitHostPort(address, &host, &port)) continue;  // said by the caller, which splits it again
    if (IsLoopbackHost(host)) continue;
    if (!tls.enabled() || tokens_file.empty())
      return InvalidArgument(
          std::string(name) + " = " + Quoted(address) +
          " is reachable from other machines, so the server needs TLS (--tls-cert, --tls-key) and tokens "
          "(--auth-tokens) there: give both, listen on 127.0.0.1, or pass --insecure (anyone who reaches the "
          "port may then store calibrations)");
  }
  return Status::Ok();
}

bool SplitHostPort(const std::string& s, std::string* host, int* port) {
  const size_t colon = s.rfind(':');
  if (colon == std::string::npos || colon == 0) return false;
  *host = s.substr(0, colon);
  const char* first = s.data() + colon + 1;
  const char* last = s.data() + s.size();
  const auto [end, ec] = std::from_chars(first, last, *port);
  return ec == std::errc() && end == last && first != last && *port >= 0 && *port < 65536;
}

namespace {

// A σ per angle in arcseconds: one number for every angle, or three for ψ, ϑ, γ; finite, not negative (0:
// `zero_means` for that angle).
Result<Vector3d> PerAngle(const nlohmann::json& j, const std::string& path, const std::string& key,
                          const char* zero_means) {
  const std::vector<double> v =
      j.is_array() ? j.get<std::vector<double>>() : std::vector<double>{j.get<double>()};
  if (v.size() != 1 && v.size() != 3)
    return InvalidArgument(path + ": \"" + key + "\" must be one number or three (ψ, ϑ, γ)");
  const Vector3d arcsec = v.size() == 1 ? Vector3d::Constant(v[0]) : Vector3d(v[0], v[1], v[2]);
  if (!(arcsec.allFinite() && (arcsec.array() >= 0).all()))
    return InvalidArgument(path + ": \"" + key + "\" must be finite and not negative (0: " + zero_means +
                           ")");
  return arcsec;
}

// A whole number in [1, 2^31): the config's integers (1.5 or 4294967297 are refused, not narrowed).
int WholeNumber(const nlohmann::json& j, const std::string& key) {
  const double x = j.get<double>();
  if (!(x >= 1 && x < 2147483648.0 && x == std::floor(x)))
    throw std::invalid_argument("must be a whole number from 1 to 2147483647, got " + j.dump() + " for " +
                                key);
  return static_cast<int>(x);
}

}  // namespace

Result<ServerConfig> ReadConfigFile(const std::string& path, ServerConfig c) {
  std::ifstream in(path);
  if (!in) return InvalidArgument("cannot read the config file " + path);
  const auto j = nlohmann::json::parse(in, nullptr, false);
  if (j.is_discarded() || !j.is_object()) return InvalidArgument(path + ": not a JSON object");
  std::string key;
  try {
    for (auto it = j.begin(); it != j.end(); ++it) {
      key = it.key();
      if (key == "grpc_listen") {
        c.grpc_listen = it->get<std::string>();
      } else if (key == "http_listen") {
        c.http_listen = it->get<std::string>();
      } else if (key == "db") {
        c.db = it->get<std::string>();
      } else if (key == "db_connections") {
        c.db_connections = it->get<int>();
      } else if (key == "estimator") {
        const auto kind = ParseEstimatorKind(it->get<std::string>());
        if (!kind) return InvalidArgument(path + ": \"estimator\" must be " + EstimatorKindChoices());
        c.estimator = *kind;
      } else if (key == "tls") {
        if (!it->is_object()) return InvalidArgument(path + ": \"tls\" must be an object");
        for (auto t = it->begin(); t != it->end(); ++t) {
          key = "tls." + t.key();
          if (t.key() == "cert")
            c.tls.cert = t->get<std::string>();
          else if (t.key() == "key")
            c.tls.key = t->get<std::string>();
          else if (t.key() == "client_ca")
            c.tls.client_ca = t->get<std::string>();
          else if (t.key().rfind('_', 0) != 0)
            return InvalidArgument(path + ": unknown key " + key + " (cert, key, client_ca)");
        }
      } else if (key == "auth") {
        if (!it->is_object()) return InvalidArgument(path + ": \"auth\" must be an object");
        for (auto a = it->begin(); a != it->end(); ++a) {
          key = "auth." + a.key();
          if (a.key() == "tokens_file")
            c.tokens_file = a->get<std::string>();
          else if (a.key().rfind('_', 0) != 0)
            return InvalidArgument(path + ": unknown key " + key + " (tokens_file)");
        }
      } else if (key == "insecure") {
        c.insecure = it->get<bool>();
      } else if (key == "planner") {
        if (!it->is_object()) return InvalidArgument(path + ": \"planner\" must be an object");
        for (auto p = it->begin(); p != it->end(); ++p) {
          key = "planner." + p.key();
          if (p.key() == "target_sigma_arcsec") {
            const auto arcsec = PerAngle(*p, path, key, "no target");
            if (!arcsec.ok()) return arcsec.status();
            c.planner_target_sigma_arcsec = *arcsec;
          } else if (p.key().rfind('_', 0) != 0) {
            return InvalidArgument(path + ": unknown key " + key + " (target_sigma_arcsec)");
          }
        }
      } else if (key == "model_check") {
        if (!it->is_object()) return InvalidArgument(path + ": \"model_check\" must be an object");
        for (auto m = it->begin(); m != it->end(); ++m) {
          key = "model_check." + m.key();
          if (m.key() == "imu_type_history") {
            const double n = m->get<double>();
            if (!(n >= 0 && n <= 1000 && n == std::floor(n)))
              return InvalidArgument(path + ": \"" + key +
                                     "\" must be a whole number from 0 to 1000 (0: each " +
                                     "unit alone), got " + m->dump());
            c.model_check_imu_type_history = static_cast<int>(n);
          } else if (m.key().rfind('_', 0) != 0) {
            return InvalidArgument(path + ": unknown key " + key + " (imu_type_history)");
          }
        }
      } else if (key == "line") {  // SPEC §19: each unit against its type
        if (!it->is_object()) return InvalidArgument(path + ": \"line\" must be an object");
        for (auto m = it->begin(); m != it->end(); ++m) {
          key = "line." + m.key();
          if (m.key() == "type_history" || m.key() == "type_min_units") {
            // SPEC §19: the degrees-of-freedom share is measured from 10 units; a finish reads up to 1 000
            // other units' calibrations (≈ 65 KB each).
            const bool history = m.key() == "type_history";
            const double n = m->is_number() ? m->get<double>() : -1.0;
            if (!(n >= (history ? 0 : 10) && n <= 1000 && n == std::floor(n)))
              return InvalidArgument(path + ": \"" + key + "\" must be a whole number from " +
                                     (history ? "0 to 1000 (0: no type check)" : "10 to 1000") + ", got " +
                                     m->dump());
            (m.key() == "type_history" ? c.line_type_history : c.line_type_min_units) = static_cast<int>(n);
          } else if (m.key() == "chart_units") {
            const double n = m->is_number() ? m->get<double>() : -1.0;
            if (!(n >= 2 && n <= 10000 && n == std::floor(n)))
              return InvalidArgument(path + ": \"" + key + "\" must be a whole number from 2 to 10000, got " +
                                     m->dump());
            c.line_chart_units = static_cast<int>(n);
          } else if (m.key() == "type_false_alarm") {
            const double p = m->is_number() ? m->get<double>() : -1.0;
            if (!(p > 0.0 && p < 0.5))
              return InvalidArgument(path + ": \"" + key +
                                     "\" must be a probability above 0 and below 0.5 (0.001: one unit in a "
                                     "thousand mounted as its type's is called outside), got " +
                                     m->dump());
            c.line_type_false_alarm = p;
          } else if (m.key().rfind('_', 0) != 0) {
            return InvalidArgument(path + ": unknown key " + key +
                                   " (type_history, type_min_units, type_false_alarm, chart_units)");
          }
        }
      } else if (key == "acceptance") {
        if (!it->is_object()) return InvalidArgument(path + ": \"acceptance\" must be an object");
        for (auto a = it->begin(); a != it->end(); ++a) {
          key = "acceptance." + a.key();
          if (a.key() == "sigma_total_arcsec") {
            const auto arcsec = PerAngle(*a, path, key, "no limit");
            if (!arcsec.ok()) return arcsec.status();
            c.acceptance.sigma_total_rad = *arcsec * so3::kArcsecToRad;
          } else if (a.key() == "allow_widened") {
            c.acceptance.allow_widened = a->get<bool>();
          } else if (a.key().rfind('_', 0) != 0) {
            return InvalidArgument(path + ": unknown key " + key + " (sigma_total_arcsec, allow_widened)");
          }
        }
      } else if (key == "cluster") {
        if (!it->is_object()) return InvalidArgument(path + ": \"cluster\" must be an object");
        for (auto m = it->begin(); m != it->end(); ++m) {
          key = "cluster." + m.key();
          if (m.key() == "lease_s")
            c.cluster_lease_s = m->get<double>();
          else if (m.key().rfind('_', 0) != 0)
            return InvalidArgument(path + ": unknown key " + key + " (lease_s)");
        }
      } else if (key == "limits") {
        if (!it->is_object()) return InvalidArgument(path + ": \"limits\" must be an object");
        for (auto l = it->begin(); l != it->end(); ++l) {
          key = "limits." + l.key();
          const std::string& n = l.key();
          Limits& L = c.limits;
          if (n == "max_message_bytes")
            L.max_message_bytes = WholeNumber(*l, key);
          else if (n == "max_samples_per_packet")
            L.max_samples_per_packet = WholeNumber(*l, key);
          else if (n == "max_epochs_per_packet")
            L.max_epochs_per_packet = WholeNumber(*l, key);
          else if (n == "max_stars_per_epoch")
            L.max_stars_per_epoch = WholeNumber(*l, key);
          else if (n == "max_open_sessions")
            L.max_open_sessions = WholeNumber(*l, key);
          else if (n == "max_open_sessions_per_caller")
            L.max_open_sessions_per_caller = WholeNumber(*l, key);
          else if (n == "max_inflight_body_bytes")
            L.max_inflight_body_bytes = WholeNumber(*l, key);
          else if (n == "estimate_refresh_s")
            L.estimate_refresh_s = l->get<double>();
          else if (n == "abandon_after_s")
            L.abandon_after_s = l->get<double>();
          else if (n == "stalled_after_s")
            L.stalled_after_s = l->get<double>();
          else if (n == "condition_due_increments")
            L.condition_due_increments = WholeNumber(*l, key);
          else if (n == "max_http_connections")
            L.max_http_connections = WholeNumber(*l, key);
          else if (n == "http_request_timeout_s")
            L.http_request_timeout_s = l->get<double>();
          else if (n == "max_event_streams")
            L.max_event_streams = WholeNumber(*l, key);
          else if (n.rfind('_', 0) != 0)
            return InvalidArgument(path + ": unknown key " + key);
        }
      } else if (key.rfind('_', 0) != 0) {  // keys starting with _ are comments
        return InvalidArgument(path + ": unknown key " + key);
      }
    }
  } catch (const std::exception& e) {
    return InvalidArgument(path + ": \"" + key + "\" has the wrong type (" + e.what() + ")");
  }
  return c;
}

}  // namespace astrocal::server
