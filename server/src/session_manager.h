// The session layer (issue 4): what the gRPC handlers and the REST routes both call (DESIGN habit 9: thin
// handlers, one logic). Each session has its own lock and job; sessions of different units never wait on one
// another except for the shared writer thread's commit.
//
// A packet is applied to a copy of the session's job first, so a bad packet changes nothing (neither the job
// nor storage); then it is committed; then the copy becomes the job and the packet is acknowledged.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <string>

#include "astrocal/core/calibration.h"
#include "astrocal/v1/calibration.pb.h"
#include "metrics.h"
#include "storage.h"

namespace astrocal::server {

// Explicit limits (deploy/astrocal-server.json documents them).
struct Limits {
  int max_message_bytes = 16 << 20;
  int max_samples_per_packet = 100000;
  int max_epochs_per_packet = 64;
  int max_stars_per_epoch = 2000;
  int max_open_sessions = 256;
  double estimate_refresh_s = 1.0;  // the live estimate is refreshed at most this often per session
  // The estimator of the stored calibration (the paper's is always computed and stored beside it). A
  // setting rather than a limit, kept here because it comes from the same config.
  EstimatorKind estimator = kDefaultEstimator;
  Status Validate() const;
};

// A status with the gRPC code it maps to (the REST gateway maps the same codes to HTTP).
enum class Code {
  kOk,
  kInvalidArgument,
  kFailedPrecondition,
  kNotFound,
  kAlreadyExists,
  kResourceExhausted,
  kUnavailable,  // the database cannot be written now: not stored, not acknowledged; send it again later
  kInternal
};
struct Outcome {
  Code code = Code::kOk;
  std::string message;
  bool ok() const { return code == Code::kOk; }
};
const char* CodeName(Code code);
template <typename T>
struct Answer {
  Outcome outcome;
  T value;
};

class SessionManager {
 public:
  SessionManager(Storage& storage, Limits limits, Metrics& metrics);
  ~SessionManager();

  // Rebuilds every OPEN session's job from its stored packets (after a restart).
  Status Recover();

  Answer<v1::OpenSessionResponse> Open(const v1::OpenSessionRequest& request);
  Answer<v1::IngestResponse> Ingest(const v1::IngestRequest& request);
  Answer<v1::Calibration> Finish(const std::string& session_id);
  Answer<v1::Progress> Get(const std::string& session_id);
  Answer<v1::ListSessionsResponse> List();
  // Blocks until the session's progress is newer than *seen_version (or timeout, or shutdown); fills
  // *progress.
  Outcome WaitForProgress(const std::string& session_id, uint64_t* seen_version,
                          std::chrono::milliseconds timeout, v1::Progress* progress);
  Answer<v1::Calibration> GetCalibration(const std::string& serial, int version, bool with_document = true);
  Answer<v1::ListCalibrationsResponse> ListCalibrations(const std::string& serial);
  // Whether the database can be written (the health service and /healthz).
  StorageHealth Health() const { return storage_.Health(); }
  // Wakes watchers so that they return (on shutdown).
  void Shutdown();
  const Limits& limits() const { return limits_; }

 private:
  struct Session {
    std::mutex mutex;
    std::condition_variable changed;
    SessionRecord record;
    DeviceDescription device;
    std::unique_ptr<IncrementalCalibration> job;
    std::optional<Vector3d> estimate_beta_rad;
    std::optional<Vector3d> estimate_sigma_rad;
    std::optional<Vector3d> estimate_sigma_total_rad;  // of the live estimate's P_β,total (SPEC §13)
    std::chrono::steady_clock::time_point last_refresh{};
    uint64_t version = 1;
    bool condition_reported = false;
  };
  std::shared_ptr<Session> Find(const std::string& id);
  Outcome ApplyPacket(Session& s, const v1::IngestRequest& packet, IncrementalCalibration& job) const;
  void RefreshEstimate(Session& s, bool force);
  v1::Progress ProgressOf(const Session& s) const;
  Answer<v1::Calibration> ToCalibration(const CalibrationRecord& r, bool with_document);
  // The calibration options of every session job (the configured estimator).
  CalibrationOptions JobOptions() const {
    CalibrationOptions o;
    o.estimator.kind = limits_.estimator;
    return o;
  }

  Storage& storage_;
  Limits limits_;
  Metrics& metrics_;
  std::mutex sessions_mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  std::atomic<bool> shutting_down_{false};
};

}  // namespace astrocal::server
