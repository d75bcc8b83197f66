// Storage behind an interface (issue 4). SQLite is the embedded default (sqlite_storage.h); a calibration
// service of a bigger plant could put another database behind the same interface.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "astrocal/core/status.h"

namespace astrocal::server {

// Session states (DESIGN.md "A session's life").
inline constexpr const char* kStateOpen = "OPEN";
inline constexpr const char* kStateCalibrated = "CALIBRATED";

// The current UTC time as "YYYY-MM-DDTHH:MM:SSZ" (the service's time stamps; the core has no clocks).
std::string NowUtc();

// A calibration document is written with "version":null; the storage assigns the version and puts it there.
std::string WithVersion(std::string document, int version);

struct SessionRecord {
  std::string id;
  std::string session_key;
  std::string serial;
  std::string header;  // serialized v1::SessionHeader
  std::string state = kStateOpen;
  int64_t last_sequence = 0;  // highest committed packet
  std::string created_utc;
  std::string updated_utc;
};

struct CalibrationRecord {
  std::string serial;
  int version = 0;
  std::string created_utc;
  std::string session_id;
  std::string estimator;
  std::string estimator_version;
  std::string document;  // the calibration's JSON (keys of `astrocal solve --json` + serial, version, …)
};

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
  // Stores one packet and advances the session's last_sequence in one transaction; returns after the commit.
  virtual Status AppendPacket(const std::string& session_id, int64_t sequence,
                              const std::string& payload) = 0;
  // Stores a new version of the serial's calibration and marks the session CALIBRATED, in one transaction;
  // the version is assigned here (1, 2, …) and returned.
  virtual Result<int> StoreCalibration(CalibrationRecord record) = 0;
  virtual Result<SessionRecord> GetSession(const std::string& session_id) = 0;
  virtual Result<std::vector<SessionRecord>> ListSessions() = 0;
  // Calls visit for every packet of the session in sequence order; stops at the first error it returns.
  virtual Status ForEachPacket(
      const std::string& session_id,
      const std::function<Status(int64_t sequence, const std::string& payload)>& visit) = 0;
  // version 0 is the latest.
  virtual Result<CalibrationRecord> GetCalibration(const std::string& serial, int version) = 0;
  virtual Result<std::vector<CalibrationRecord>> ListCalibrations(const std::string& serial) = 0;
  // Unwritable after a write failed for a reason of the database or its disk (full, read-only, I/O); writable
  // again after the next write that succeeds. A write that fails so is kUnavailable.
  virtual StorageHealth Health() const = 0;
};

}  // namespace astrocal::server
