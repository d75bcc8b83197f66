// The session layer (issues 4, 11, 24): what the gRPC handlers and the REST routes both call (DESIGN habit 9:
// thin handlers, one logic). It keeps the registry of sessions, their life (OPEN → CALIBRATED, CANCELLED,
// ABANDONED or NEEDS_REPAIR, and back to OPEN), exactly-once ingest with content, the live estimate and the
// calibrations' way to storage.
//
// Threads (docs/DESIGN.md "Threads and locks"): each session has one owner, its strand (strand.h), on a pool
// of a worker per core; a packet is checked against the job as it is, committed (the strand held meanwhile,
// not its thread), then applied in place and acknowledged. Final solves, live estimates and plans run on the
// solve pool; the storage work of requests outside a strand on the request pool. Reads (a session, the lists,
// watches, metrics, health) take the session's published progress and never wait behind a strand, a commit or
// a solve.
//
// Every operation has an asynchronous form (its Reply is called once, from a thread of the layer: gRPC's
// reactors use these) and a synchronous one that waits for it (REST's workers, tests: never from a thread of
// the layer).
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>

#include "astrocal/core/type_check.h"
#include "astrocal/v1/calibration.pb.h"
#include "auth.h"
#include "config.h"
#include "metrics.h"
#include "open_places.h"
#include "session.h"
#include "session_job.h"
#include "storage.h"
#include "strand.h"

namespace astrocal::server {

class Ownership;

class SessionManager {
 public:
  SessionManager(Storage& storage, ServerConfig config, Metrics& metrics);
  ~SessionManager();
  SessionManager(const SessionManager&) = delete;
  SessionManager& operator=(const SessionManager&) = delete;

  // Loads the stored OPEN sessions and rebuilds their jobs by replaying their packets (one idle for longer
  // than limits.abandon_after_s is marked ABANDONED instead, one that cannot be replayed NEEDS_REPAIR). Then
  // starts the background thread.
  Status Recover();

  // Every operation is done for a caller (auth.h): the policy is asked first (PERMISSION_DENIED, logged), and
  // the writes record the caller in the session's audit trail.
  void OpenAsync(const Caller& caller, v1::OpenSessionRequest request, Reply<v1::OpenSessionResponse> reply);
  // A packet's acknowledgement: the sequence durably stored, and the session's progress as published with it
  // (shared, not copied: gRPC's stream copies it into the response it reuses for every packet).
  struct IngestAck {
    int64_t acknowledged_sequence = 0;
    std::shared_ptr<const v1::Progress> progress;
  };
  // The acknowledgement as gRPC and REST answer it, into `out` (a stream reuses its response: no allocation).
  static void FillResponse(const IngestAck& ack, v1::IngestResponse* out);
  // The packet is read until `reply` is called: the caller keeps it alive and unchanged until then (gRPC's
  // stream reads the next packet into the same message).
  void IngestAsync(const Caller& caller, const v1::IngestRequest& packet, Reply<IngestAck> reply);
  // The final solve on the solve pool; a finish asked for while it runs joins it.
  void FinishAsync(const Caller& caller, const std::string& session_id, Reply<v1::Calibration> reply);
  void CancelAsync(const Caller& caller, const std::string& session_id, std::string reason,
                   Reply<v1::Progress> reply);
  void GetAsync(const Caller& caller, const std::string& session_id, Reply<v1::Progress> reply);
  // The session's estimates over its course (SPEC §17): from memory, or from its stored calibration.
  void HistoryAsync(const Caller& caller, const std::string& session_id, Reply<v1::SessionHistory> reply);
  // A page of the sessions the caller may see (a station: its own), read from storage (so that on a shared
  // database every node lists every session), with the live progress of those this server holds.
  void ListAsync(const Caller& caller, v1::ListSessionsRequest request,
                 Reply<v1::ListSessionsResponse> reply);
  void GetCalibrationAsync(const Caller& caller, const std::string& serial, int version,
                           Reply<v1::Calibration> reply);
  void ListCalibrationsAsync(const Caller& caller, const std::string& serial,
                             Reply<v1::ListCalibrationsResponse> reply);

  Result<v1::OpenSessionResponse> Open(const Caller& caller, const v1::OpenSessionRequest& request);
  Result<v1::IngestResponse> Ingest(const Caller& caller, const v1::IngestRequest& packet);
  Result<v1::Calibration> Finish(const Caller& caller, const std::string& session_id);
  Result<v1::Progress> Cancel(const Caller& caller, const std::string& session_id, const std::string& reason);
  Result<v1::Progress> Get(const Caller& caller, const std::string& session_id);
  Result<v1::SessionHistory> History(const Caller& caller, const std::string& session_id);
  Result<v1::ListSessionsResponse> List(const Caller& caller, const v1::ListSessionsRequest& request = {});
  Result<v1::Calibration> GetCalibration(const Caller& caller, const std::string& serial, int version);
  Result<v1::ListCalibrationsResponse> ListCalibrations(const Caller& caller, const std::string& serial);
  // SPEC §19–§20: a unit type's robust mean and spread and its control charts (type_statistics.cpp).
  void TypeStatisticsAsync(const Caller& caller, const v1::GetTypeStatisticsRequest& req,
                           Reply<v1::TypeStatistics> reply);
  Result<v1::TypeStatistics> GetTypeStatistics(const Caller& caller, const v1::GetTypeStatisticsRequest& req);

  // A watch of one session (gRPC's WatchSession): the listener gets the session's progress now and at every
  // change, then `last` when the session leaves OPEN or the server stops. The token ends it (Unwatch).
  struct WatchToken {
    std::shared_ptr<Session> session;
    int listener = 0;
  };
  Result<WatchToken> Watch(const Caller& caller, const std::string& session_id, Session::Listener listener);
  void Unwatch(const WatchToken& token);

  // A watcher's wait (REST's Server-Sent Events): until the session's progress is newer than *seen_version
  // (kChanged, *progress set), the timeout (kTimeout), or the server stopping (kStopping, *progress set).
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
  // their progress, oldest session first; the first call gives the sessions in memory and the newest stored),
  // the timeout (kTimeout) or the server stopping (kStopping).
  Result<WaitResult> WaitForAnyProgress(const Caller& caller, WatchCursor* cursor,
                                        std::chrono::milliseconds timeout,
                                        std::vector<v1::Progress>* changed);
  bool shutting_down() const { return shutting_down_.load(); }

  // The policy's answer for the caller (PERMISSION_DENIED logged and counted): for the gateways' own routes.
  Status Check(const Caller& caller, Action action, const std::string* owner, const std::string& what);

  StorageHealth Health() const { return storage_.Health(); }
  const ServerConfig& config() const { return config_; }
  // Sessions whose job is in memory (the OPEN ones held here).
  int jobs_in_memory();
  // For tests: waits until no session of the layer has a task, a commit, a solve or a refresh under way.
  void WaitUntilIdle();
  // For tests: called on the solve pool before each final solve (a test holds it there to see that the rest
  // of the server answers meanwhile). Set before the layer serves.
  void set_before_final_solve(std::function<void(const std::string& session_id)> hook) {
    before_final_solve_ = std::move(hook);
  }
  // Ends the watches (each with a final event) and the background thread; the pools run until destruction.
  void Shutdown();

  static constexpr size_t kResidentEnded = 256;
  static constexpr int kWatchRecent = 100;

 private:
  using Clock = std::chrono::steady_clock;

  std::shared_ptr<Session> Find(const std::string& id);
  // A session as stored, not in the registry yet (held when the storage is not shared).
  std::shared_ptr<Session> Loaded(const SessionRecord& r);
  // The session in the registry under s's id: s, or the one put there first.
  std::shared_ptr<Session> Adopt(std::shared_ptr<Session> s);
  // The session (read from storage when it is not in memory), when the caller may do `action` on it:
  // NOT_FOUND or PERMISSION_DENIED otherwise. Blocking: on the request pool, or before serving.
  Result<std::shared_ptr<Session>> FindFor(const Caller& caller, Action action, const std::string& id);
  // Runs `body` with the session found for the caller: at once when it is in memory, else after reading it on
  // the request pool.
  void WithSession(const Caller& caller, Action action, const std::string& id,
                   std::function<void(Result<std::shared_ptr<Session>>)> body);
  // Runs `task` with the session to itself: on its strand, held while the task runs on the request pool
  // (where it may wait for the storage), then the strand goes on. The one way session state is changed
  // outside the hot path of a packet.
  void Exclusive(const std::shared_ptr<Session>& s, std::function<void()> task);
  // The same for a task that goes on elsewhere (the solve pool): the strand stays held until it calls
  // release.
  using Release = std::function<void()>;
  void ExclusiveUntil(const std::shared_ptr<Session>& s, std::function<void(Release)> task);

  CalibrationOptions JobOptions() const;
  // The history as answered (the calibration stores it without session_id).
  static v1::SessionHistory HistoryOf(const Session& s);
  // A CALIBRATED session's history from its stored calibration document (on the request pool).
  Result<v1::SessionHistory> StoredHistory(const std::string& session_id);
  Vector3d PlannerTarget(const std::string& stored_header) const;
  // SPEC §18: the calibration against its unit's latest stored version (none for a unit's first, or when that
  // cannot be read: logged).
  std::optional<v1::VersionChange> VersionChangeOf(const Calibration& calibration);
  // The latest calibrations of the other units of the unit's type (ImuTypeKey), newest first, read once for
  // both of a finish's uses below: as many as the larger of model_check.imu_type_history and, when the header
  // names its unit_type, line.type_history (none when neither wants any).
  Result<std::vector<CalibrationRecord>> OtherUnitsOfType(const DeviceDescription& device,
                                                          const std::string& serial);
  // SPEC §15 "Units of one type": the gyro tests of the first model_check.imu_type_history of them (none when
  // it is 0, or when they could not be read: logged).
  std::optional<ImuTypeEvidence> ImuTypeEvidenceOf(const DeviceDescription& device, const std::string& serial,
                                                   const Result<std::vector<CalibrationRecord>>& others);
  // SPEC §19: the β and P_β,total of the first line.type_history of them (none when it is 0, or when they
  // could not be read: logged), for the solve pool's CheckAgainstType.
  struct TypeUnits {
    std::string unit_type;  // the header's ("": none named, nothing to compare with)
    std::vector<TypeUnit> units;
  };
  std::optional<TypeUnits> TypeUnitsOf(const DeviceDescription& device, const std::string& serial,
                                       const Result<std::vector<CalibrationRecord>>& others);
  Status RebuildJob(Session& s);
  void FillProgress(const Session& s, v1::Progress* p) const;
  v1::Progress ProgressOf(const Session& s) const;
  std::shared_ptr<const v1::Progress> SharedProgressOf(const Session& s) const;
  // Publishes the session's progress as it is now (its strand, or Exclusive), and the manager's change.
  void Publish(Session& s);
  Status Leave(Session& s, const std::string& state, const std::string& reason,
               const v1::Audit* audit = nullptr);
  void ReleaseJob(Session& s);
  void NotifyAnyWatchers();
  std::vector<std::shared_ptr<Session>> Visible(const Caller& caller);
  void EnsureSummary(Session& s);
  Status ForEachStored(const std::string& state, const std::function<Status(const SessionRecord&)>& visit);
  void EvictUnused();

  // Sessions held by one server of several (issue 15): see session_ownership.cpp.
  Status Hold(Session& s);
  void Refresh(Session& s);
  void LetGo(Session& s, const std::string& why);
  void DropTakenOver();
  void AbandonOrphans();

  // The parts of an operation on the session's strand (session_ingest.cpp, session_finish.cpp).
  void IngestOnStrand(const std::shared_ptr<Session>& s, const Caller& caller,
                      const v1::IngestRequest& packet, Reply<IngestAck> reply);
  void Committed(const std::shared_ptr<Session>& s, const Caller& caller, const v1::IngestRequest& packet,
                 SessionJob::PreparedPacket prepared, std::optional<v1::Audit> audit, Status stored,
                 Clock::time_point started, Reply<IngestAck> reply);
  void RequestRefresh(const std::shared_ptr<Session>& s);
  void FinishExclusive(const std::shared_ptr<Session>& s, const Caller& caller, Release release);
  void StoreSolved(const std::shared_ptr<Session>& s, const Caller& caller, Result<Calibration> cal,
                   std::optional<v1::TypeCheck> type_check, double seconds, Release release);
  // A finish ends: the session published as no longer solving, every finish waiting for it answered, its
  // strand released.
  void EndFinish(Session& s, const Result<v1::Calibration>& answer, const Release& release);
  Result<v1::ListSessionsResponse> ListBlocking(const Caller& caller, const v1::ListSessionsRequest& req);
  Result<v1::OpenSessionResponse> OpenBlocking(const Caller& caller, const v1::OpenSessionRequest& req,
                                               std::shared_ptr<Session>* opened);
  void Background();
  void AbandonIfIdle(Session& s, Clock::time_point now);

  Storage& storage_;
  std::unique_ptr<Ownership> ownership_;  // alone on the database, or sharing it with leases
  const ServerConfig config_;
  Metrics& metrics_;
  // The OPEN sessions held here, against limits.max_open_sessions (and per caller); before the pools and the
  // sessions, which hold its places (a place that outlives it all the same gives itself back to its counts).
  OpenPlaces places_;
  WorkerPool workers_;   // the sessions' strands
  WorkerPool solves_;    // final solves, live estimates, plans
  WorkerPool requests_;  // blocking storage work outside the strands
  std::mutex sessions_mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  std::mutex open_mutex_;  // a new key's creation and the registration of a session loaded for an open
  std::atomic<bool> shutting_down_{false};
  std::atomic<int64_t> in_flight_{0};  // tasks, commits, solves and refreshes under way (WaitUntilIdle)
  std::mutex any_mutex_;               // after a session's locks, never before
  std::condition_variable any_changed_;
  uint64_t changes_ = 1;  // under any_mutex_
  std::mutex background_mutex_;
  std::condition_variable background_cv_;
  std::thread background_;
  std::function<void(const std::string&)> before_final_solve_;
};

}  // namespace astrocal::server
