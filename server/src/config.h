// astrocal-server's settings: the command line and the config file (deploy/astrocal-server.json documents
// every key). Unknown keys are errors; every limit is explicit and checked before the server starts.
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>

#include "astrocal/core/estimators.h"
#include "astrocal/core/status.h"
#include "astrocal/core/verdict.h"
#include "astrocal/core/version.h"

namespace astrocal::server {

// Explicit limits (README "Limits"; each has a test).
struct Limits {
  int max_message_bytes = 16 << 20;     // one gRPC message or REST body, whatever its transfer encoding
  int max_samples_per_packet = 100000;  // IMU samples in one packet
  int max_epochs_per_packet = 64;
  int max_stars_per_epoch = 2000;
  int max_open_sessions = 1024;  // OPEN sessions (cancelled, abandoned and finished ones do not count)
  // OPEN sessions of one caller (a token of the tokens file), so that one station cannot take every place;
  // without a tokens file every caller is the same "anonymous" one and only max_open_sessions applies.
  int max_open_sessions_per_caller = 64;
  // Request bodies being read or parsed at once, over REST and gRPC together (bytes); a request that would
  // pass it is refused at once (503 / RESOURCE_EXHAUSTED with a retry hint) before its body is read.
  int64_t max_inflight_body_bytes = 64ll << 20;
  double estimate_refresh_s = 1.0;  // no longer used (issue 24: the live estimate follows new data); accepted
  double abandon_after_s = 3600.0;  // an OPEN session without a packet this long becomes ABANDONED
  // An OPEN session without a packet this long is STALLED (its verdict, SPEC §17; it stays OPEN).
  double stalled_after_s = 60.0;
  // An OPEN session whose condition still fails after this many usable increments is FAILING (SPEC §17):
  // its rotations so far are about one axis, and only a turn about the missing one makes it hold.
  int condition_due_increments = 36;
  int max_http_connections = 128;        // REST connections served at once; more are answered 503 at once
  double http_request_timeout_s = 10.0;  // to send a request's head and body; a slower client is cut off
  // REST watches (Server-Sent Events) at once; each holds a connection, so never more than half of
  // max_http_connections (the stations keep the rest).
  int max_event_streams = 32;
  int event_streams_allowed() const { return std::min(max_event_streams, max_http_connections / 2); }
  Status Validate() const;
};

// TLS for both ports (issue 12): PEM files. With client_ca, client certificates are required and verified.
struct TlsSettings {
  std::string cert, key, client_ca;
  bool enabled() const { return !cert.empty(); }
};

struct ServerConfig {
  // What stored calibrations name as their estimator_version: the program sets its --version line (the commit
  // and build date, astrocal/core/build_info.h); not a key of the config file.
  std::string estimator_version = std::string("astrocal ") + kVersion;
  std::string grpc_listen = "127.0.0.1:50051";
  std::string http_listen = "127.0.0.1:8080";
  std::string db = "./astrocal.db";
  // PostgreSQL (--db postgresql://…): connections of the pool for the sessions' writes and reads (a node also
  // keeps one more for its lease). Ignored for SQLite.
  int db_connections = 4;
  EstimatorKind estimator =
      kDefaultEstimator;  // of the stored calibrations (the paper's is stored beside it)
  Limits limits;
  // planner.target_sigma_arcsec: the σ_total at which the planner of a session with a stand says `enough`
  // (SPEC §16) when its OpenSession gives none; per angle ψ, ϑ, γ, 0: no target (the gain alone stops).
  Vector3d planner_target_sigma_arcsec = Vector3d::Zero();
  // model_check.imu_type_history (SPEC §15 "Units of one type"): the latest calibrations of up to this many
  // other units declaring the same gyro model are pooled by each finish's model check; 0 (the default): each
  // unit alone, so that a stored calibration is bit for bit `astrocal solve` of its session's file.
  int model_check_imu_type_history = 0;
  // line.type_history, line.type_min_units, line.type_false_alarm (SPEC §19 "Each unit against its type"):
  // each finish compares the unit's β with the latest calibrations of up to type_history other units of its
  // type (0: no type check); with fewer than type_min_units of them it is not judged; "outside" at the
  // false-alarm level type_false_alarm.
  int line_type_history = 200;
  int line_type_min_units = 10;
  double line_type_false_alarm = 1e-3;
  // line.chart_units (SPEC §20): GetTypeStatistics charts the latest calibrations of up to this many units.
  int line_chart_units = 500;
  // acceptance.sigma_total_arcsec and acceptance.allow_widened (SPEC §17): what a calibration must meet to be
  // ACCEPTED; one outside them is stored all the same, marked OUTSIDE_LIMITS with the limit it passed.
  AcceptanceLimits acceptance;
  // cluster.lease_s (a shared PostgreSQL): how long a node's hold on its sessions lasts without a renewal (it
  // renews every second); a node that could not renew stops acknowledging before that, and another node takes
  // its sessions over after it.
  double cluster_lease_s = 10.0;
  TlsSettings tls;
  std::string tokens_file;  // auth.tokens_file: bearer tokens with roles (auth.h); empty: no authorization
  bool insecure = false;    // listen beyond loopback without TLS and tokens (logged as a warning)
  // The limits, the TLS files given in pairs, and: an address beyond loopback only with TLS and tokens, or
  // insecure.
  Status Validate() const;
};

// Reads a config file over `base`: keys it has replace base's. Errors name the file and the key.
Result<ServerConfig> ReadConfigFile(const std::string& path, ServerConfig base);

// "HOST:PORT" → host and port (0 … 65535); false when it is not of that form.
bool SplitHostPort(const std::string& address, std::string* host, int* port);

}  // namespace astrocal::server
