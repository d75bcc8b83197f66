// Storage behind an interface (issue 4). SQLite is the embedded default (sqlite_storage.h); what every
// backend promises is in docs/ROBUSTNESS.md and tests/server/storage_conformance_test.cpp checks it.
#pragma once

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/core/status.h"
#include "reasons.h"

namespace astrocal::server {

// Session states as stored: the names of v1::SessionState.
inline constexpr const char* kStateOpen = "OPEN";
inline constexpr const char* kStateCalibrated = "CALIBRATED";
inline constexpr const char* kStateCancelled = "CANCELLED";
inline constexpr const char* kStateAbandoned = "ABANDONED";
// Its stored packets could not be replayed (or its stored header is refused): kept, with the reason, for an
// engineer to repair; tried again at every start and by OpenSession with its key.
inline constexpr const char* kStateNeedsRepair = "NEEDS_REPAIR";

// The current UTC time as "YYYY-MM-DDTHH:MM:SSZ" (the service's time stamps; the core has no clocks).
std::string NowUtc();

struct SessionRecord {
  std::string id;
  std::string session_key;
  std::string serial;
  std::string header;  // serialized v1::SessionHeader
  std::string state = kStateOpen;
  std::string state_reason;              // why it was cancelled or abandoned
  int64_t last_sequence = 0;             // highest committed packet
  std::optional<int64_t> last_sample_k;  // where the stored data end (absent: no sample stored)
  std::optional<int64_t> last_epoch_n;
  std::string progress;  // serialized v1::Progress, kept when the session leaves OPEN (empty before)
  std::string created_utc;
  std::string updated_utc;  // the last change: a packet, a state
  std::string audit;        // serialized v1::Audit (issue 12): who opened, fed, finished or cancelled it
  std::string owner;        // the token that opened it (audit.opened_by.token; "" for sessions stored before)
  int64_t position = 0;  // its place in the order of creation (set by the storage; lists are in this order)
};

// A page of the sessions' list (issue 23, item 8): the filters, and where the page starts.
struct SessionQuery {
  std::string state;          // a stored state, or "" for every state
  std::string serial;         // "" for every unit
  std::string owner;          // "" for every caller (a station sees its own: its token's name)
  int64_t after = 0;          // the position of the previous page's last session (0: from the start)
  bool newest_first = false;  // positions going down (after = 0: from the newest)
  int limit = 100;
};
struct SessionPage {
  std::vector<SessionRecord> sessions;
  bool more = false;  // sessions beyond this page match the filters
};

struct CalibrationRecord {
  std::string serial;
  int version = 0;  // assigned by StoreCalibration in its transaction (1, 2, … per serial)
  std::string created_utc;
  std::string session_id;
  std::string estimator;
  std::string estimator_version;
  // The serialized v1::Calibration (issue 26: the calibration's one schema, its document rendered from it),
  // without the fields above (the storage's columns: ToApi sets them again on reading).
  std::string calibration;
  // The header's declared gyro model (the model check's ImuTypeKey): calibrations of other units with the
  // same key are pooled by the next unit's model check (SPEC §15 "Units of one type"). Empty: not pooled.
  std::string imu_type;
};

// A calibration document an earlier schema stored (the whole document, or its body without the header keys)
// → the serialized v1::Calibration of today's schema. Given to the storage by the layer that knows the
// document (calibration_document.h: ConvertStoredDocument); the storage stores bytes.
using DocumentConverter = std::function<Status(const std::string& document, std::string* calibration)>;

// The words that begin a HELD_ELSEWHERE message, for people.
inline constexpr const char* kHeldElsewhere = "the session is held by another astrocal-server";
inline bool HeldElsewhere(const Status& st) {
  return st.reason() == reason::kHeldElsewhere;
}

// Whether the storage can take writes now, and why not (the health service and /healthz report it).
struct StorageHealth {
  bool writable = true;
  std::string reason;  // empty when writable
};

class Storage {
 public:
  virtual ~Storage() = default;
  // Creates the session, or returns the one already stored under proposed.session_key (*created = false).
  virtual Result<SessionRecord> CreateOrGetSession(const SessionRecord& proposed, bool* created) = 0;
  // The session stored under a key; kNotFound when there is none.
  virtual Result<SessionRecord> FindSessionByKey(const std::string& session_key) = 0;
  // Stores one packet (its payload: the packet without the session id) and advances the session's
  // last_sequence and data end in one transaction; returns after the commit. `audit`, when given, replaces
  // the session's audit trail in the same transaction (and likewise below).
  virtual Status AppendPacket(const std::string& session_id, int64_t sequence, const std::string& payload,
                              std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                              const std::optional<std::string>& audit = std::nullopt) = 0;
  // AppendPacket without waiting for the commit (issue 24): `done` is called once, with what AppendPacket
  // would return, after the commit (from the storage's writer; it must not block). The default runs
  // AppendPacket and then `done`, here; SQLite puts the write in its group commit; PostgreSQL on its writers'
  // connections.
  using WriteDone = std::function<void(Status)>;
  virtual void AppendPacketAsync(const std::string& session_id, int64_t sequence, std::string payload,
                                 std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                                 std::optional<std::string> audit, WriteDone done) {
    done(AppendPacket(session_id, sequence, payload, last_sample_k, last_epoch_n, audit));
  }
  // A new state (with its reason and the progress it ends with; both may be empty).
  virtual Status SetSessionState(const std::string& session_id, const std::string& state,
                                 const std::string& reason, const std::string& progress,
                                 const std::optional<std::string>& audit = std::nullopt) = 0;
  // Stores a new version of the serial's calibration and marks the session CALIBRATED (with its final
  // progress), in one transaction; the version is assigned there and returned.
  virtual Result<int> StoreCalibration(const CalibrationRecord& record, const std::string& progress,
                                       const std::optional<std::string>& audit = std::nullopt) = 0;
  virtual Result<SessionRecord> GetSession(const std::string& session_id) = 0;
  // The sessions that match the query's filters, in order of creation, at most query.limit of them.
  virtual Result<SessionPage> ListSessions(const SessionQuery& query) = 0;
  // The payload of one stored packet (a repeat older than the job's digests is compared with it); kNotFound
  // when there is none.
  virtual Result<std::string> PacketPayload(const std::string& session_id, int64_t sequence) = 0;
  // Calls visit for every packet of the session in sequence order; stops at the first error it returns.
  virtual Status ForEachPacket(
      const std::string& session_id,
      const std::function<Status(int64_t sequence, const std::string& payload)>& visit) = 0;
  // version 0 is the latest.
  virtual Result<CalibrationRecord> GetCalibration(const std::string& serial, int version) = 0;
  // The calibration a session made; kNotFound when it made none.
  virtual Result<CalibrationRecord> GetCalibrationOfSession(const std::string& session_id) = 0;
  // Every version of the serial, oldest first, without their bodies.
  virtual Result<std::vector<CalibrationRecord>> ListCalibrations(const std::string& serial) = 0;
  // Units of one IMU type: the latest calibration of each serial other than `other_than_serial` whose latest
  // calibration has this imu_type (not empty), the most recently stored first, at most `limit`, without
  // bodies.
  virtual Result<std::vector<CalibrationRecord>> LatestCalibrationsOfImuType(
      const std::string& imu_type, const std::string& other_than_serial, int limit) = 0;
  // Unwritable after a write failed for a reason of the database or its disk (full, read-only, I/O); writable
  // again after the next write that succeeds. A write that fails so is kUnavailable.
  virtual StorageHealth Health() const = 0;

  // Sessions shared by several servers (issue 15, part 2; docs/ROBUSTNESS.md "Several nodes"). A database
  // that one server uses alone (SQLite) holds every session for it: these defaults.
  //
  // Whether other servers may use the same database: sessions this server has not loaded may exist, and each
  // session is held by one server at a time. Writes to a session held by another server are refused
  // (HeldElsewhere) in their own transaction, so two servers never both acknowledge packets of one session.
  virtual bool Shared() const { return false; }
  // This server's name in the database (empty when not shared).
  virtual std::string NodeName() const { return {}; }
  // This server takes the session, and returns it as stored once taken: when it holds it already, when nobody
  // does, or when its holder is gone (that server's connection to the database has closed). HeldElsewhere,
  // naming the holder, while the holder lives; *previous_holder (when given) is set to the holder before.
  virtual Result<SessionRecord> ClaimSession(const std::string& session_id,
                                             std::string* previous_holder = nullptr) {
    if (previous_holder) previous_holder->clear();
    return GetSession(session_id);
  }
  // This server no longer holds the session (a claim it could not follow through): any server may take it.
  virtual Status ReleaseSession(const std::string& /*session_id*/) { return Status::Ok(); }
  // The ids of the OPEN sessions this server holds (when shared; the others may have been taken over).
  virtual Result<std::vector<std::string>> HeldOpenSessions() { return std::vector<std::string>(); }
  // The ids of the OPEN sessions that have had no write for idle_s (when shared): candidates to be abandoned
  // by this server once ClaimSession finds their holder gone (or the holder is this server, which has let go
  // of it in memory).
  virtual Result<std::vector<std::string>> IdleOpenSessions(double /*idle_s*/) {
    return std::vector<std::string>();
  }
};

}  // namespace astrocal::server
