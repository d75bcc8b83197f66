#include "memory_storage.h"

#include <algorithm>
#include <set>

namespace astrocal::server {

Result<SessionRecord> MemoryStorage::CreateOrGetSession(const SessionRecord& proposed, bool* created) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (auto it = keys_.find(proposed.session_key); it != keys_.end()) {
    *created = false;
    return sessions_.at(it->second);
  }
  if (sessions_.count(proposed.id))
    return Status(StatusCode::kInternal, "session id " + proposed.id + " is taken");
  SessionRecord r = proposed;
  r.state = kStateOpen;
  r.last_sequence = 0;
  r.created_utc = r.updated_utc = NowUtc();
  r.position = ++order_;
  sessions_[r.id] = r;
  keys_[r.session_key] = r.id;
  *created = true;
  return r;
}

Result<SessionRecord> MemoryStorage::FindSessionByKey(const std::string& key) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = keys_.find(key);
  if (it == keys_.end()) return Status(StatusCode::kNotFound, "no session has this key");
  return sessions_.at(it->second);
}

Status MemoryStorage::AppendPacket(const std::string& id, int64_t sequence, const std::string& payload,
                                   std::optional<int64_t> last_sample_k, std::optional<int64_t> last_epoch_n,
                                   const std::optional<std::string>& audit) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = sessions_.find(id);
  if (it == sessions_.end()) return Status(StatusCode::kNotFound, "no session " + id);
  auto& packets = packets_[id];
  if (packets.count(sequence))
    return Status(StatusCode::kInternal, "packet " + std::to_string(sequence) + " is stored");
  packets[sequence] = payload;
  it->second.last_sequence = sequence;
  it->second.last_sample_k = last_sample_k;
  it->second.last_epoch_n = last_epoch_n;
  it->second.updated_utc = NowUtc();
  if (audit) it->second.audit = *audit;
  return Status::Ok();
}

Status MemoryStorage::SetSessionState(const std::string& id, const std::string& state,
                                      const std::string& reason, const std::string& progress,
                                      const std::optional<std::string>& audit) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = sessions_.find(id);
  if (it == sessions_.end()) return Status(StatusCode::kNotFound, "no session " + id);
  it->second.state = state;
  it->second.state_reason = reason;
  it->second.progress = progress;
  it->second.updated_utc = NowUtc();
  if (audit) it->second.audit = *audit;
  return Status::Ok();
}

Result<int> MemoryStorage::StoreCalibration(const CalibrationRecord& record, const std::string& progress,
                                            const std::optional<std::string>& audit) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = sessions_.find(record.session_id);
  if (it == sessions_.end()) return Status(StatusCode::kNotFound, "no session " + record.session_id);
  auto& versions = calibrations_[record.serial];
  CalibrationRecord r = record;
  r.version = static_cast<int>(versions.size()) + 1;
  versions.push_back(r);
  stored_serials_.push_back(r.serial);
  it->second.state = kStateCalibrated;
  it->second.progress = progress;
  it->second.updated_utc = NowUtc();
  if (audit) it->second.audit = *audit;
  return r.version;
}

Result<SessionRecord> MemoryStorage::GetSession(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = sessions_.find(id);
  if (it == sessions_.end()) return Status(StatusCode::kNotFound, "no session " + id);
  return it->second;
}

Result<SessionPage> MemoryStorage::ListSessions(const SessionQuery& q) {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<const SessionRecord*> match;
  for (const auto& [id, r] : sessions_) {
    if ((!q.state.empty() && r.state != q.state) || (!q.serial.empty() && r.serial != q.serial) ||
        (!q.owner.empty() && r.owner != q.owner))
      continue;
    if (q.after > 0 && (q.newest_first ? r.position >= q.after : r.position <= q.after)) continue;
    match.push_back(&r);
  }
  std::sort(match.begin(), match.end(), [&](const SessionRecord* a, const SessionRecord* b) {
    return q.newest_first ? a->position > b->position : a->position < b->position;
  });
  SessionPage page;
  for (const SessionRecord* r : match) {
    if (static_cast<int>(page.sessions.size()) == q.limit) {
      page.more = true;
      break;
    }
    page.sessions.push_back(*r);
  }
  return page;
}

Result<std::string> MemoryStorage::PacketPayload(const std::string& id, int64_t sequence) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = packets_.find(id);
  if (it == packets_.end() || !it->second.count(sequence))
    return Status(StatusCode::kNotFound, "no packet " + std::to_string(sequence) + " of session " + id);
  return it->second.at(sequence);
}

Status MemoryStorage::ForEachPacket(const std::string& id,
                                    const std::function<Status(int64_t, const std::string&)>& visit) {
  std::map<int64_t, std::string> packets;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (auto it = packets_.find(id); it != packets_.end()) packets = it->second;
  }
  for (const auto& [sequence, payload] : packets)
    if (Status s = visit(sequence, payload); !s.ok()) return s;
  return Status::Ok();
}

Result<CalibrationRecord> MemoryStorage::GetCalibration(const std::string& serial, int version) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = calibrations_.find(serial);
  if (it == calibrations_.end() || it->second.empty())
    return Status(StatusCode::kNotFound,
                  version > 0 ? "no calibration " + serial + " version " + std::to_string(version)
                              : "no calibration is stored for serial " + serial);
  if (version == 0) return it->second.back();
  if (version < 1 || version > static_cast<int>(it->second.size()))
    return Status(StatusCode::kNotFound, "no calibration " + serial + " version " + std::to_string(version));
  return it->second[static_cast<size_t>(version - 1)];
}

Result<CalibrationRecord> MemoryStorage::GetCalibrationOfSession(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (const auto& [serial, versions] : calibrations_)
    for (const CalibrationRecord& r : versions)
      if (r.session_id == id) return r;
  return Status(StatusCode::kNotFound, "session " + id + " made no calibration");
}

Result<std::vector<CalibrationRecord>> MemoryStorage::LatestCalibrationsOfImuType(
    const std::string& imu_type, const std::string& other_than_serial, int limit) {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<CalibrationRecord> out;
  std::set<std::string> seen;
  for (auto it = stored_serials_.rbegin(); it != stored_serials_.rend() && !imu_type.empty(); ++it) {
    if (static_cast<int>(out.size()) >= limit) break;
    if (*it == other_than_serial || !seen.insert(*it).second) continue;
    const CalibrationRecord& latest = calibrations_.at(*it).back();
    if (latest.imu_type != imu_type) continue;
    out.push_back(latest);
  }
  return out;
}

Result<std::vector<CalibrationRecord>> MemoryStorage::ListCalibrations(const std::string& serial) {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<CalibrationRecord> out;
  if (auto it = calibrations_.find(serial); it != calibrations_.end()) out = it->second;
  return out;
}

}  // namespace astrocal::server
