// Storage in memory: for in-process tests of the session layer (the same conformance tests run against it and
// against SQLite), and a model of what a backend must do. Nothing survives the process.
#pragma once

#include <map>
#include <mutex>

#include "storage.h"

namespace astrocal::server {

class MemoryStorage final : public Storage {
 public:
  Result<SessionRecord> CreateOrGetSession(const SessionRecord& proposed, bool* created) override;
  Result<SessionRecord> FindSessionByKey(const std::string& session_key) override;
  Status AppendPacket(const std::string& session_id, int64_t sequence, const std::string& payload,
                      std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                      const std::optional<std::string>& audit = std::nullopt) override;
  Status SetSessionState(const std::string& session_id, const std::string& state, const std::string& reason,
                         const std::string& progress,
                         const std::optional<std::string>& audit = std::nullopt) override;
  Result<int> StoreCalibration(const CalibrationRecord& record, const std::string& progress,
                               const std::optional<std::string>& audit = std::nullopt) override;
  Result<SessionRecord> GetSession(const std::string& session_id) override;
  Result<SessionPage> ListSessions(const SessionQuery& query) override;
  Result<std::string> PacketPayload(const std::string& session_id, int64_t sequence) override;
  Status ForEachPacket(const std::string& session_id,
                       const std::function<Status(int64_t, const std::string&)>& visit) override;
  Result<CalibrationRecord> GetCalibration(const std::string& serial, int version) override;
  Result<CalibrationRecord> GetCalibrationOfSession(const std::string& session_id) override;
  Result<std::vector<CalibrationRecord>> ListCalibrations(const std::string& serial) override;
  Result<std::vector<CalibrationRecord>> LatestCalibrationsOfImuType(const std::string& imu_type,
                                                                     const std::string& other_than_serial,
                                                                     int limit) override;
  StorageHealth Health() const override { return {}; }

 private:
  mutable std::mutex mutex_;
  std::map<std::string, SessionRecord> sessions_;                       // by id
  std::map<std::string, std::string> keys_;                             // key → id
  std::map<std::string, std::map<int64_t, std::string>> packets_;       // id → sequence → payload
  std::map<std::string, std::vector<CalibrationRecord>> calibrations_;  // serial → versions 1, 2, …
  std::vector<std::string> stored_serials_;                             // serial of each store, in order
  int64_t order_ = 0;  // the last position given (SessionRecord::position)
};

}  // namespace astrocal::server
