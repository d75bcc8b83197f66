// The session layer's reads: a session, the lists, the watches, the stored calibrations. Each is asked of the
// policy (auth.h) first. A read of a session in memory takes its published progress: it never waits for the
// session's strand, a commit or a solve.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <cstdlib>
#include <limits>

#include "astrocal/adapter/convert.h"
#include "calibration_document.h"
#include "ownership.h"
#include "session_manager.h"
#include "session_support.h"
#include "status_map.h"

namespace astrocal::server {

Status SessionManager::Check(const Caller& caller, Action action, const std::string* owner,
                             const std::string& what) {
  Status st = Permit(caller, action, owner);
  if (!st.ok()) {
    spdlog::warn("{}: denied: {}", what, st.message());
  }
  return st;
}

int SessionManager::jobs_in_memory() {
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  int n = 0;
  for (auto& [id, s] : sessions_) n += s->open_here() ? 1 : 0;
  return n;
}

void SessionManager::GetAsync(const Caller& caller, const std::string& id, Reply<v1::Progress> reply) {
  WithSession(caller, Action::kReadSession, id,
              [this, reply = std::move(reply)](Result<std::shared_ptr<Session>> found) mutable {
                if (!found.ok()) return reply(found.status());
                std::shared_ptr<Session> s = *found;
                const PublishedProgress now = s->published();
                const bool summarised =
                    now.progress && (now.progress->samples() > 0 || now.progress->epochs() > 0 ||
                                     now.progress->last_acknowledged_sequence() == 0);
                const bool elsewhere = now.progress && now.progress->state() == v1::OPEN && !s->open_here() &&
                                       ownership_->OthersMayFeed();
                if (now.progress && summarised && !elsewhere) return reply(*now.progress);
                // Fed through another server (read again from storage), or an ended session without its
                // summary (made once, by replaying it): the session's to do.
                Exclusive(s, [this, s, reply] {
                  if (!s->held && s->record.state == kStateOpen) Refresh(*s);
                  EnsureSummary(*s);
                  reply(ProgressOf(*s));
                });
              });
}

std::vector<std::shared_ptr<Session>> SessionManager::Visible(const Caller& caller) {
  std::vector<std::shared_ptr<Session>> all;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (auto& [id, s] : sessions_)
      if (MaySee(caller, s->owner())) all.push_back(s);
  }
  // The id and the place in the order of creation are constant.
  std::sort(all.begin(), all.end(), [](const auto& a, const auto& b) {
    return a->created_utc() != b->created_utc() ? a->created_utc() < b->created_utc() : a->id() < b->id();
  });
  return all;
}

namespace {

constexpr int kDefaultPageSize = 100;
constexpr int kMaxPageSize = 1000;

// The stored name of a state ("" for SESSION_STATE_UNSPECIFIED), or nullptr for a number that is no state.
const char* StoredState(v1::SessionState state) {
  switch (state) {
    case v1::SESSION_STATE_UNSPECIFIED:
      return "";
    case v1::OPEN:
      return kStateOpen;
    case v1::CALIBRATED:
      return kStateCalibrated;
    case v1::CANCELLED:
      return kStateCancelled;
    case v1::ABANDONED:
      return kStateAbandoned;
    case v1::NEEDS_REPAIR:
      return kStateNeedsRepair;
    default:
      return nullptr;
  }
}

}  // namespace

void SessionManager::ListAsync(const Caller& caller, v1::ListSessionsRequest req,
                               Reply<v1::ListSessionsResponse> reply) {
  if (Status st = Check(caller, Action::kListSessions, nullptr, "list of sessions"); !st.ok())
    return reply(st);
  ++in_flight_;
  requests_.Post([this, caller, req = std::move(req), reply = std::move(reply)] {
    reply(ListBlocking(caller, req));
    --in_flight_;
  });
}

Result<v1::ListSessionsResponse> SessionManager::ListBlocking(const Caller& caller,
                                                              const v1::ListSessionsRequest& req) {
  if (req.page_size() < 0 || req.page_size() > kMaxPageSize)
    return InvalidArgument(fmt::format("page_size = {}: a page has 1 to {} sessions (0: {})", req.page_size(),
                                       kMaxPageSize, kDefaultPageSize));
  SessionQuery q;
  q.limit = req.page_size() == 0 ? kDefaultPageSize : req.page_size();
  if (!req.page_token().empty()) {
    const std::string& t = req.page_token();
    char* end = nullptr;
    const long long after = t.size() > 1 && t[0] == 's' ? std::strtoll(t.c_str() + 1, &end, 10) : 0;
    if (after <= 0 || end == nullptr || *end != '\0')
      return InvalidArgument(
          fmt::format("page_token {} is not one this server gave: give the next_page_token of "
                      "the previous answer, or none for the first page",
                      Quoted(t)));
    q.after = after;
  }
  const char* state = StoredState(req.state());
  if (state == nullptr)
    return InvalidArgument(fmt::format("state = {} is not a session state", static_cast<int>(req.state())));
  q.state = state;
  q.serial = req.serial();
  if (caller.role == Role::kStation) q.owner = caller.token;  // a station sees its own (MaySee)
  auto page = storage_.ListSessions(q);
  if (!page.ok()) return StorageFailure(page.status(), "the sessions could not be listed", "try again");
  v1::ListSessionsResponse out;
  for (const SessionRecord& r : page->sessions) {
    std::shared_ptr<Session> s = Find(r.id);
    if (s && s->open_here()) {  // held here: its live progress
      *out.add_sessions() = *s->published().progress;
      continue;
    }
    // As stored (a session of another server, or an ended one): without bringing it into memory. An ended
    // session stored without a summary (abandoned at start) shows its counts once a read of it has made one.
    *out.add_sessions() = ProgressOf(*Loaded(r));
  }
  if (page->more && !page->sessions.empty())
    out.set_next_page_token("s" + std::to_string(page->sessions.back().position));
  return out;
}

Result<SessionManager::WatchToken> SessionManager::Watch(const Caller& caller, const std::string& id,
                                                         Session::Listener listener) {
  auto found = FindFor(caller, Action::kReadSession, id);
  if (!found.ok()) return found.status();
  std::shared_ptr<Session> s = *found;
  WatchToken token{s, s->AddListener(listener)};
  // The progress now, at once; the listener's later calls come from the publications.
  const PublishedProgress now = s->published();
  listener(now, shutting_down_ || !now.progress || now.progress->state() != v1::OPEN);
  return token;
}

void SessionManager::Unwatch(const WatchToken& token) {
  if (token.session) token.session->RemoveListener(token.listener);
}

Result<SessionManager::WaitResult> SessionManager::WaitForProgress(const Caller& caller,
                                                                   const std::string& id, uint64_t* seen,
                                                                   std::chrono::milliseconds timeout,
                                                                   v1::Progress* progress) {
  auto found = FindFor(caller, Action::kReadSession, id);
  if (!found.ok()) return found.status();
  std::shared_ptr<Session> s = *found;
  PublishedProgress now;
  if (s->WaitNewer(seen, timeout, &now, [this] { return shutting_down_.load(); })) {
    *progress = *now.progress;
    return WaitResult::kChanged;
  }
  if (shutting_down_) {
    *progress = *s->published().progress;
    return WaitResult::kStopping;
  }
  return WaitResult::kTimeout;
}

void SessionManager::NotifyAnyWatchers() {
  {
    std::lock_guard<std::mutex> lock(any_mutex_);
    ++changes_;
  }
  any_changed_.notify_all();
}

Result<SessionManager::WaitResult> SessionManager::WaitForAnyProgress(const Caller& caller,
                                                                      WatchCursor* cursor,
                                                                      std::chrono::milliseconds timeout,
                                                                      std::vector<v1::Progress>* changed) {
  if (Status st = Check(caller, Action::kListSessions, nullptr, "watch of every session"); !st.ok())
    return st;
  changed->clear();
  {
    std::unique_lock<std::mutex> lock(any_mutex_);
    any_changed_.wait_for(lock, timeout, [&] { return shutting_down_.load() || changes_ > cursor->changes; });
    if (changes_ == cursor->changes) return shutting_down_ ? WaitResult::kStopping : WaitResult::kTimeout;
    // Read before the sessions: a change made while they are read advances the counter again, so the next
    // wait sees it.
    cursor->changes = changes_;
  }
  if (!cursor->started) {
    cursor->started = true;
    // The first call: besides the sessions in memory (the open ones), the most recent of those in storage,
    // oldest first, so that a console opened now shows the line's last sessions too.
    SessionQuery q;
    q.newest_first = true;
    q.limit = kWatchRecent;
    if (caller.role == Role::kStation) q.owner = caller.token;
    if (auto page = storage_.ListSessions(q); page.ok()) {
      for (auto r = page->sessions.rbegin(); r != page->sessions.rend(); ++r) {
        if (Find(r->id)) continue;  // sent below, live
        cursor->versions[r->id] = 0;
        changed->push_back(ProgressOf(*Loaded(*r)));
      }
    }
  }
  for (auto& s : Visible(caller)) {
    const PublishedProgress now = s->published();
    uint64_t& sent = cursor->versions[s->id()];
    if (!now.progress || now.version <= sent) continue;
    sent = now.version;
    changed->push_back(*now.progress);
  }
  if (!changed->empty()) return WaitResult::kChanged;
  return shutting_down_ ? WaitResult::kStopping : WaitResult::kTimeout;
}

void SessionManager::GetCalibrationAsync(const Caller& caller, const std::string& serial, int version,
                                         Reply<v1::Calibration> reply) {
  if (Status st = Check(caller, Action::kReadCalibrations, nullptr, "calibration of " + Quoted(serial));
      !st.ok())
    return reply(st);
  if (version < 0)
    return reply(
        InvalidArgument(fmt::format("version = {}: versions are 1, 2, …; 0 asks for the latest", version)));
  ++in_flight_;
  requests_.Post([this, serial, version, reply = std::move(reply)] {
    auto r = storage_.GetCalibration(serial, version);
    reply(r.ok() ? ToApi(*r, true) : Result<v1::Calibration>(r.status()));
    --in_flight_;
  });
}

void SessionManager::ListCalibrationsAsync(const Caller& caller, const std::string& serial,
                                           Reply<v1::ListCalibrationsResponse> reply) {
  if (Status st = Check(caller, Action::kReadCalibrations, nullptr, "calibrations of " + Quoted(serial));
      !st.ok())
    return reply(st);
  ++in_flight_;
  requests_.Post([this, serial, reply = std::move(reply)] {
    const auto answer = [&]() -> Result<v1::ListCalibrationsResponse> {
      auto list = storage_.ListCalibrations(serial);
      if (!list.ok()) return list.status();
      v1::ListCalibrationsResponse out;
      for (const CalibrationRecord& r : *list) {
        auto c = ToApi(r, false);
        if (!c.ok()) return c.status();
        // Each whole but for its per-epoch artefacts and history, which GetCalibration answers (for the
        // golden `paper` session ≈ 55 KB of JSON a version instead of ≈ 195 KB).
        c->clear_artefacts();
        c->clear_history();
        *out.add_calibrations() = std::move(c).value();
      }
      return out;
    };
    reply(answer());
    --in_flight_;
  });
}

std::optional<v1::VersionChange> SessionManager::VersionChangeOf(const Calibration& cal) {
  auto latest = storage_.GetCalibration(cal.serial, 0);
  if (!latest.ok()) {
    if (latest.status().code() != StatusCode::kNotFound)
      spdlog::warn(
          "unit {}: its latest calibration could not be read ({}); this one is stored without the "
          "comparison with it",
          cal.serial, latest.status().message());
    return std::nullopt;
  }
  auto previous = ToApi(*latest, false);
  if (!previous.ok()) {
    spdlog::warn("unit {}: {}; this calibration is stored without the comparison with it", cal.serial,
                 previous.status().message());
    return std::nullopt;
  }
  Vector3d beta_rad = Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  for (int i = 0; i < 3 && previous->beta_deg_size() == 3; ++i)
    beta_rad[i] = previous->beta_deg(i) * so3::kDegToRad;
  Matrix3d P = Matrix3d::Zero();  // a version stored before σ_total was kept: not judged (version_change.h)
  for (int i = 0; i < 9 && previous->p_beta_total_rad2_size() == 9; ++i)
    P(i / 3, i % 3) = previous->p_beta_total_rad2(i);
  v1::VersionChange out;
  adapter::ToProto(CompareVersions(previous->version(), previous->created_utc(), beta_rad, P,
                                   cal.estimate.beta_rad, cal.estimate.P_beta_total_rad2),
                   &out);
  return out;
}

// session_manager.h.
Result<std::vector<CalibrationRecord>> SessionManager::OtherUnitsOfType(const DeviceDescription& device,
                                                                        const std::string& serial) {
  const int history = std::max(config_.model_check_imu_type_history,
                               device.unit_type.empty() ? 0 : config_.line_type_history);
  if (history <= 0) return std::vector<CalibrationRecord>{};
  return storage_.LatestCalibrationsOfImuType(ImuTypeKey(device), serial, history);
}

// SPEC §15 "Units of one type" (session_manager.h).
std::optional<ImuTypeEvidence> SessionManager::ImuTypeEvidenceOf(
    const DeviceDescription& device, const std::string& serial,
    const Result<std::vector<CalibrationRecord>>& latest) {
  const int history = config_.model_check_imu_type_history;
  if (history <= 0) return std::nullopt;
  ImuTypeEvidence ev;
  ev.imu_type = ImuTypeKey(device);
  if (!latest.ok()) {
    spdlog::warn(
        "unit {}: the earlier units of its IMU type could not be read ({}); its model check uses its own "
        "session alone",
        serial, latest.status().message());
    return std::nullopt;
  }
  const size_t n = std::min(latest->size(), static_cast<size_t>(history));
  for (size_t i = 0; i < n; ++i) {
    const CalibrationRecord& r = (*latest)[i];
    v1::Calibration c;
    if (!c.ParseFromString(r.calibration) || !c.has_model_check() ||
        c.model_check().imu_type().key() != ev.imu_type)
      continue;
    std::vector<ModelCheckTest> tests;
    for (const v1::ModelCheckTest& t : c.model_check().tests()) tests.push_back(adapter::FromProto(t));
    ev.Add(tests);
  }
  if (ev.sessions == 0) return std::nullopt;
  return ev;
}

// SPEC §19 "Each unit against its type" (session_manager.h).
std::optional<SessionManager::TypeUnits> SessionManager::TypeUnitsOf(
    const DeviceDescription& device, const std::string& serial,
    const Result<std::vector<CalibrationRecord>>& latest) {
  const int history = config_.line_type_history;
  if (history <= 0) return std::nullopt;
  // A type is the header's unit_type: units that name none are not pooled by their IMU datasheet (§15's key),
  // which says nothing of how their star units are mounted.
  if (device.unit_type.empty()) return TypeUnits{};
  if (!latest.ok()) {
    spdlog::warn(
        "unit {}: the other units of its type could not be read ({}); it is stored without the comparison "
        "with its type",
        serial, latest.status().message());
    return std::nullopt;
  }
  TypeUnits type{device.unit_type, {}};
  const size_t n = std::min(latest->size(), static_cast<size_t>(history));
  for (size_t i = 0; i < n; ++i) {
    const CalibrationRecord& r = (*latest)[i];
    auto unit = ReadTypeUnit(r.calibration);
    if (!unit.ok()) {
      spdlog::warn("unit {}: the calibration of unit {} version {} is left out of its type's ({})", serial,
                   r.serial, r.version, unit.status().message());
      continue;
    }
    type.units.push_back(*unit);
  }
  return type;
}

}  // namespace astrocal::server
