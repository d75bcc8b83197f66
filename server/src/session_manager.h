// The session layer (issue 4, 11): what the gRPC handlers and the REST routes both call (DESIGN habit 9: thin
// handlers, one logic). It keeps the registry of sessions, their life (OPEN → CALIBRATED, CANCELLED or
// ABANDONED, ABANDONED → OPEN again), exactly-once ingest with content, and the calibrations' way to storage.
//
// Each session has its own lock; sessions of different units never wait on one another except for the
// shared writer thread's commit. Only OPEN sessions hold a job in memory: a session that ends leaves its job
// (its data are in storage) and keeps a small summary of its progress; a read that needs more replays it.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "astrocal/v1/calibration.pb.h"
#include "auth.h"
#include "config.h"
#include "metrics.h"
#include "open_places.h"
#include "session_job.h"
#include "storage.h"

namespace astrocal::server {

class SessionManager {
 public:
  SessionManager(Storage& storage, ServerConfig config, Metrics& metrics);
  ~SessionManager();
  SessionManager(const SessionManager&) = delete;
  SessionManager& operator=(const SessionManager&) = delete;

  // Loads every stored session; rebuilds the job of each OPEN one by replaying its packets (one idle for
  // longer than limits.abandon_after_s is marked ABANDONED instead). Then starts the background thread that
  // abandons idle sessions and refreshes live estimates at the end of each burst of packets.
  Status Recover();

  // Every operation is done for a caller (auth.h): the policy is asked first (PERMISSION_DENIED, logged), and
  // the writes record the caller in the session's audit trail.
  Result<v1::OpenSessionResponse> Open(const Caller& caller, const v1::OpenSessionRequest& request);
  Result<v1::IngestResponse> Ingest(const Caller& caller, const v1::IngestRequest& packet);
  Result<v1::Calibration> Finish(const Caller& caller, const std::string& session_id);
  Result<v1::Progress> Cancel(const Caller& caller, const std::string& session_id, const std::string& reason);
  Result<v1::Progress> Get(const Caller& caller, const std::string& session_id);
  // A page of the sessions the caller may see (a station: its own), read from storage (so that on a shared
  // database every node lists every session), with the live progress of those this server holds.
  Result<v1::ListSessionsResponse> List(const Caller& caller, const v1::ListSessionsRequest& request = {});

  // A watcher's wait: until the session's progress is newer than *seen_version (kChanged, *progress set), the
  // timeout (kTimeout), or the server stopping (kStopping, *progress set to the last state).
  enum class WaitResult { kChanged, kTimeout, kStopping };
  Result<WaitResult> WaitForProgress(const Caller& caller, const std::string& session_id,
                                     uint64_t* seen_version, std::chrono::milliseconds timeout,
                                     v1::Progress* progress);
  // A watcher of every session the caller may see: what it has been sent so far.
  struct WatchCursor {
    uint64_t changes = 0;                      // of the manager's change counter
    std::map<std::string, uint64_t> versions;  // each session's progress version sent
    bool started = false;                      // the stored sessions were sent (the first call)
  };
  // Until some session the caller may see has progress newer than the cursor's (kChanged, *changed set to
  // their progress, oldest session first; the first call gives every session), the timeout (kTimeout) or
  // the server stopping (kStopping).
  Result<WaitResult> WaitForAnyProgress(const Caller& caller, WatchCursor* cursor,
                                        std::chrono::milliseconds timeout,
                                        std::vector<v1::Progress>* changed);
  bool shutting_down() const { return shutting_down_.load(); }

  Result<v1::Calibration> GetCalibration(const Caller& caller, const std::string& serial, int version);
  Result<v1::ListCalibrationsResponse> ListCalibrations(const Caller& caller, const std::string& serial);
  // The policy's answer for the caller (PERMISSION_DENIED logged and counted): for the gateways' own routes.
  Status Check(const Caller& caller, Action action, const std::string* owner, const std::string& what);

  StorageHealth Health() const { return storage_.Health(); }
  const ServerConfig& config() const { return config_; }
  // Sessions whose job is in memory (the OPEN ones).
  int jobs_in_memory();
  // Ends the watches (each with a final event) and the background thread.
  void Shutdown();

 private:
  struct Session {
    std::mutex mutex;
    std::condition_variable changed;
    SessionRecord record;
    v1::Audit audit;    // record.audit, parsed: who opened, fed, finished or cancelled it (under mutex)
    std::string owner;  // the token that opened it (audit.opened_by.token): set before it is shared, constant
    DeviceDescription device;
    std::unique_ptr<SessionJob> job;                      // while OPEN
    v1::Progress summary;                                 // counts and condition once the job has left memory
    std::optional<LiveEstimate> final_estimate;           // CALIBRATED: the stored calibration's
    uint64_t version = 1;                                 // of the progress, for watchers
    std::chrono::steady_clock::time_point last_activity;  // the last packet, or the open
    std::chrono::steady_clock::time_point last_refresh;   // of the live estimate
    std::chrono::steady_clock::time_point next_abandon_try;  // after a failed attempt to store ABANDONED
    bool condition_reported = false;
    bool summary_tried = false;  // EnsureSummary ran (once is enough, whatever came of it)
    // This server holds the session (always, unless the storage is shared with other servers: then only once
    // it has created or claimed it, and until another server takes it over). Held and OPEN: it has its job.
    bool held = true;
  };

  std::shared_ptr<Session> Find(const std::string& id);
  // A session as stored, not in the registry yet (held when the storage is not shared).
  std::shared_ptr<Session> Loaded(const SessionRecord& r);
  // The session in the registry under s's id: s, or the one put there first.
  std::shared_ptr<Session> Adopt(std::shared_ptr<Session> s);
  // Shared storage (issue 15): the session is taken for this server (ClaimSession) unless it holds it; an
  // OPEN one gets its job back from its stored packets. HeldElsewhere while another server holds it.
  Status Hold(Session& s);
  // Shared storage, a session not held here: its record, summary and audit as stored now.
  void Refresh(Session& s);
  // Another server holds the session now (a write was refused): its job leaves memory.
  void LetGo(Session& s, const std::string& why);
  // Shared storage: the OPEN sessions this server thinks it holds but another has taken over are let go.
  void DropTakenOver();
  // Shared storage: OPEN sessions idle for limits.abandon_after_s whose holder is gone (and whose station
  // never came back) are taken and marked ABANDONED, as their holder would have done.
  void AbandonOrphans();
  // The session, when the caller may do `action` on it: NOT_FOUND or PERMISSION_DENIED otherwise.
  Result<std::shared_ptr<Session>> FindFor(const Caller& caller, Action action, const std::string& id);
  CalibrationOptions JobOptions() const;
  // The planner's target of a session (SPEC §16): its stored header's, else planner.target_sigma_arcsec.
  Vector3d PlannerTarget(const std::string& stored_header) const;
  // SPEC §15 "Units of one type": the header-model gyro tests of the latest calibrations of up to
  // model_check.imu_type_history other serials whose header declares the same gyro model; none when that is 0
  // or nothing is stored yet (a failed read is logged and the unit is checked alone).
  std::optional<ImuTypeEvidence> ImuTypeEvidenceOf(const DeviceDescription& device,
                                                   const std::string& serial);
  // The job of a session that has none (ABANDONED, or one whose summary is missing): its packets replayed.
  Status RebuildJob(Session& s);
  v1::Progress ProgressOf(const Session& s) const;
  // The session leaves OPEN: its state stored (with its final progress), its job released.
  Status Leave(Session& s, const std::string& state, const std::string& reason,
               const v1::Audit* audit = nullptr);
  void ReleaseJob(Session& s);
  // The session's progress changed (under its lock): its version and the manager's change counter advance,
  // and the watchers of every session are woken (the session's own watchers by its condition variable).
  void Touch(Session& s);
  // A session joined the registry.
  void NotifyAnyWatchers();
  // The sessions the caller may see, oldest first.
  std::vector<std::shared_ptr<Session>> Visible(const Caller& caller);
  // A session that ended without a progress summary (abandoned at start, stored by schema 1): its packets are
  // replayed once to make one.
  void EnsureSummary(Session& s);
  // The stored sessions of one state, page by page (at start).
  Status ForEachStored(const std::string& state, const std::function<Status(const SessionRecord&)>& visit);
  // Sessions in memory that are neither OPEN here nor in use are let go of beyond kResidentEnded of them,
  // the longest unused first: ended sessions are read from storage again when asked for, so that memory
  // does not grow with every session the server has seen (issue 23, item 8).
  void EvictUnused();
  static constexpr size_t kResidentEnded = 256;
  // How many of the stored sessions a watch of every session sends first (the newest).
  static constexpr int kWatchRecent = 100;
  void Background();
  void AbandonIfIdle(Session& s, std::chrono::steady_clock::time_point now);

  Storage& storage_;
  const ServerConfig config_;
  Metrics& metrics_;
  std::mutex sessions_mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  std::mutex open_mutex_;  // a new key's creation and the registration of a session loaded for an open
  OpenPlaces places_;      // the OPEN sessions held here, against limits.max_open_sessions (and per caller)
  std::atomic<bool> shutting_down_{false};
  std::mutex any_mutex_;  // after a session's mutex, never before
  std::condition_variable any_changed_;
  uint64_t changes_ = 1;  // under any_mutex_
  std::mutex background_mutex_;
  std::condition_variable background_cv_;
  std::thread background_;
};

}  // namespace astrocal::server
