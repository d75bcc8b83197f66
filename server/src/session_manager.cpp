#include "session_manager.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <nlohmann/json.hpp>
#include <random>

#include "astrocal/core/so3.h"
#include "astrocal/proto_adapter/convert.h"
#include "astrocal/session/calibration_json.h"

namespace astrocal::server {

using so3::kRadToArcsec;
using so3::kRadToDeg;

namespace {

constexpr const char* kEstimatorVersion = "astrocal 0.2.0";

Outcome Fail(Code code, std::string message) {
  return {code, std::move(message)};
}

// A storage failure as the client is told it: UNAVAILABLE (send it again later) when the database cannot be
// written, INTERNAL otherwise.
Code StorageCode(const Status& st) {
  switch (st.code()) {
    case StatusCode::kNotFound:
      return Code::kNotFound;
    case StatusCode::kUnavailable:
      return Code::kUnavailable;
    default:
      return Code::kInternal;
  }
}

std::string NewSessionId() {
  static std::mutex mutex;
  static std::mt19937_64 rng(std::random_device{}());
  std::lock_guard<std::mutex> lock(mutex);
  return fmt::format("s-{:016x}", rng());
}

template <typename Repeated>
void AddVec(const Vector3d& v, Repeated* out) {
  for (int i = 0; i < 3; ++i) out->Add(v[i]);
}

}  // namespace

const char* CodeName(Code c) {
  switch (c) {
    case Code::kOk:
      return "OK";
    case Code::kInvalidArgument:
      return "INVALID_ARGUMENT";
    case Code::kFailedPrecondition:
      return "FAILED_PRECONDITION";
    case Code::kNotFound:
      return "NOT_FOUND";
    case Code::kAlreadyExists:
      return "ALREADY_EXISTS";
    case Code::kResourceExhausted:
      return "RESOURCE_EXHAUSTED";
    case Code::kUnavailable:
      return "UNAVAILABLE";
    case Code::kInternal:
      return "INTERNAL";
  }
  return "UNKNOWN";
}

Status Limits::Validate() const {
  if (max_message_bytes < 1024) return InvalidArgument("limits.max_message_bytes must be at least 1024");
  if (max_samples_per_packet < 1) return InvalidArgument("limits.max_samples_per_packet must be positive");
  if (max_epochs_per_packet < 1) return InvalidArgument("limits.max_epochs_per_packet must be positive");
  if (max_stars_per_epoch < 2) return InvalidArgument("limits.max_stars_per_epoch must be at least 2");
  if (max_open_sessions < 1) return InvalidArgument("limits.max_open_sessions must be positive");
  if (!(estimate_refresh_s >= 0.0)) return InvalidArgument("limits.estimate_refresh_s must not be negative");
  return Status::Ok();
}

SessionManager::SessionManager(Storage& storage, Limits limits, Metrics& metrics)
    : storage_(storage), limits_(limits), metrics_(metrics) {}

SessionManager::~SessionManager() {
  Shutdown();
}

void SessionManager::Shutdown() {
  shutting_down_ = true;
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  for (auto& [id, s] : sessions_) s->changed.notify_all();
}

std::shared_ptr<SessionManager::Session> SessionManager::Find(const std::string& id) {
  std::lock_guard<std::mutex> lock(sessions_mutex_);
  auto it = sessions_.find(id);
  return it == sessions_.end() ? nullptr : it->second;
}

Outcome SessionManager::ApplyPacket(Session& s, const v1::IngestRequest& p,
                                    IncrementalCalibration& job) const {
  for (int i = 0; i < p.epochs_size(); ++i) {
    const std::string where = fmt::format("epochs[{}]", i);
    auto epoch = adapter::FromProto(p.epochs(i), s.device, where);
    if (!epoch.ok()) return Fail(Code::kInvalidArgument, epoch.status().message());
    if (Status st = job.AddEpoch(*epoch); !st.ok())
      return Fail(Code::kInvalidArgument, where + ": " + st.message());
  }
  if (p.has_imu() && p.imu().rho_rad_size() > 0) {
    auto block = adapter::FromProto(p.imu());
    if (!block.ok()) return Fail(Code::kInvalidArgument, block.status().message());
    if (const auto last = job.last_sample_index()) {
      if (block->first_k <= *last)
        return Fail(Code::kInvalidArgument,
                    fmt::format("imu.first_k = {}: sample indices go back (the last sample is "
                                "k={}); send k={} next",
                                block->first_k, *last, *last + 1));
      if (block->first_k != *last + 1 && !job.epochs().empty())
        return Fail(
            Code::kInvalidArgument,
            fmt::format(
                "imu.first_k = {}: samples k={}..{} are missing inside an epoch interval; a gap there "
                "is refused: send them",
                block->first_k, *last + 1, block->first_k - 1));
    }
    if (Status st = job.AddImu(block->first_k, block->rho_rad); !st.ok())
      return Fail(Code::kInvalidArgument, "imu: " + st.message());
  }
  return {};
}

void SessionManager::RefreshEstimate(Session& s, bool force) {
  const auto now = std::chrono::steady_clock::now();
  if (!s.job->condition().holds || s.job->increments().size() < 2) return;
  if (!force && std::chrono::duration<double>(now - s.last_refresh).count() < limits_.estimate_refresh_s)
    return;
  GaussNewtonOptions gn = s.job->options().estimator.gauss_newton;
  if (s.estimate_beta_rad) gn.beta0_rad = *s.estimate_beta_rad;  // warm start
  auto est = EstimatePaper(s.job->increments(), gn);
  s.last_refresh = now;
  if (!est.ok()) return;
  const SessionView view{&s.job->device(), s.job->epochs(), s.job->increments()};
  AddPaperSystematics(view, *est);
  s.estimate_beta_rad = est->beta_rad;
  s.estimate_sigma_rad = est->P_beta_rad2.diagonal().cwiseSqrt();
  s.estimate_sigma_total_rad = est->P_beta_total_rad2.diagonal().cwiseMax(0.0).cwiseSqrt();
}

v1::Progress SessionManager::ProgressOf(const Session& s) const {
  v1::Progress p;
  p.set_session_id(s.record.id);
  p.set_serial(s.record.serial);
  p.set_state(s.record.state);
  p.set_last_acknowledged_sequence(s.record.last_sequence);
  if (s.job) {
    p.set_epochs(static_cast<int64_t>(s.job->epochs().size()));
    p.set_epochs_dropped(static_cast<int64_t>(s.job->dropped_epochs().size()));
    p.set_samples(s.job->samples_integrated());
    p.set_increments_used(static_cast<int>(s.job->increments().size()));
    p.set_increments_rejected(static_cast<int>(s.job->rejected().size()));
    adapter::ToProto(s.job->condition(), p.mutable_condition());
    std::vector<std::string> why;
    for (const RejectedIncrement& r : s.job->rejected()) why.push_back(r.reason);
    for (const DroppedEpoch& d : s.job->dropped_epochs())
      why.push_back(fmt::format("epoch {} dropped: {}", d.n, d.reason));
    for (size_t i = why.size() > 10 ? why.size() - 10 : 0; i < why.size(); ++i) p.add_rejected(why[i]);
  }
  if (s.estimate_beta_rad) {
    AddVec(*s.estimate_beta_rad * kRadToDeg, p.mutable_estimate()->mutable_beta_deg());
    AddVec(*s.estimate_sigma_rad * kRadToArcsec, p.mutable_estimate()->mutable_sigma_beta_arcsec());
    if (s.estimate_sigma_total_rad)
      AddVec(*s.estimate_sigma_total_rad * kRadToArcsec,
             p.mutable_estimate()->mutable_sigma_beta_total_arcsec());
    p.mutable_estimate()->set_estimator("paper");
  }
  return p;
}

Status SessionManager::Recover() {
  auto records = storage_.ListSessions();
  if (!records.ok()) return records.status();
  for (const SessionRecord& r : *records) {
    auto s = std::make_shared<Session>();
    s->record = r;
    v1::SessionHeader header;
    if (!header.ParseFromString(r.header))
      return Status(StatusCode::kInternal, "session " + r.id + ": stored header unreadable");
    auto device = adapter::FromProto(header);
    if (!device.ok())
      return Status(StatusCode::kInternal, "session " + r.id + ": " + device.status().message());
    s->device = *device;
    if (r.state == kStateOpen) {
      auto job = IncrementalCalibration::Create(s->device, JobOptions());
      if (!job.ok()) return job.status();
      s->job = std::make_unique<IncrementalCalibration>(std::move(job).value());
      int64_t packets = 0;
      const Status st = storage_.ForEachPacket(r.id, [&](int64_t seq, const std::string& payload) {
        v1::IngestRequest p;
        if (!p.ParseFromString(payload))
          return Status(StatusCode::kInternal, fmt::format("packet {} unreadable", seq));
        const Outcome o = ApplyPacket(*s, p, *s->job);
        if (!o.ok()) return Status(StatusCode::kInternal, fmt::format("packet {}: {}", seq, o.message));
        ++packets;
        return Status::Ok();
      });
      if (!st.ok())
        return Status(StatusCode::kInternal, "session " + r.id + ": replay failed: " + st.message());
      RefreshEstimate(*s, true);
      metrics_.open_sessions++;
      spdlog::info("session {} ({}): recovered, {} packets replayed, last ack {}", r.id, r.serial, packets,
                   r.last_sequence);
    }
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    sessions_[r.id] = s;
  }
  return Status::Ok();
}

Answer<v1::OpenSessionResponse> SessionManager::Open(const v1::OpenSessionRequest& req) {
  Answer<v1::OpenSessionResponse> a;
  if (req.session_key().empty()) {
    a.outcome =
        Fail(Code::kInvalidArgument, "session_key is empty: choose one per session and reuse it on retries");
    return a;
  }
  auto device = adapter::FromProto(req.header());
  if (!device.ok()) {
    a.outcome = Fail(Code::kInvalidArgument, device.status().message());
    return a;
  }
  auto job = IncrementalCalibration::Create(*device, JobOptions());
  if (!job.ok()) {
    a.outcome = Fail(Code::kInvalidArgument, job.status().message());
    return a;
  }
  SessionRecord proposed;
  proposed.id = NewSessionId();
  proposed.session_key = req.session_key();
  proposed.serial = device->serial;
  req.header().SerializeToString(&proposed.header);
  if (metrics_.open_sessions.load() >= limits_.max_open_sessions) {
    // Only a new session is refused; a retry of a known key is answered below.
    auto existing = storage_.ListSessions();
    bool known = false;
    if (existing.ok())
      for (const auto& r : *existing) known = known || r.session_key == req.session_key();
    if (!known) {
      a.outcome =
          Fail(Code::kResourceExhausted,
               fmt::format("{} sessions are open, the limit (limits.max_open_sessions): finish one first",
                           limits_.max_open_sessions));
      return a;
    }
  }
  bool created = false;
  auto record = storage_.CreateOrGetSession(proposed, &created);
  if (!record.ok()) {
    a.outcome =
        Fail(StorageCode(record.status()), "could not store the session: " + record.status().message());
    return a;
  }
  if (!created && record->header != proposed.header) {
    a.outcome = Fail(Code::kAlreadyExists,
                     fmt::format("session_key \"{}\" belongs to session {} with another header; "
                                 "use a new key for a new session",
                                 req.session_key(), record->id));
    return a;
  }
  if (created) {
    auto s = std::make_shared<Session>();
    s->record = *record;
    s->device = *device;
    s->job = std::make_unique<IncrementalCalibration>(std::move(job).value());
    {
      std::lock_guard<std::mutex> lock(sessions_mutex_);
      sessions_[record->id] = s;
    }
    metrics_.open_sessions++;
    spdlog::info("session {} ({}): opened, key \"{}\"", record->id, record->serial, req.session_key());
  }
  a.value.set_session_id(record->id);
  a.value.set_created(created);
  if (auto s = Find(record->id)) {
    std::lock_guard<std::mutex> lock(s->mutex);
    a.value.set_last_acknowledged_sequence(s->record.last_sequence);
    a.value.set_state(s->record.state);
  }
  return a;
}

Answer<v1::IngestResponse> SessionManager::Ingest(const v1::IngestRequest& p) {
  const auto t_start = std::chrono::steady_clock::now();
  Answer<v1::IngestResponse> a;
  if (p.sequence() < 1) {
    metrics_.CountError(CodeName(Code::kInvalidArgument));
    a.outcome =
        Fail(Code::kInvalidArgument,
             fmt::format("sequence = {}: packets are numbered 1, 2, 3, … per session (proto3 sends an "
                         "unset sequence as 0)",
                         p.sequence()));
    return a;
  }
  auto s = Find(p.session_id());
  if (!s) {
    a.outcome = Fail(Code::kNotFound, "no session \"" + p.session_id() + "\": open it first (OpenSession)");
    return a;
  }
  std::unique_lock<std::mutex> lock(s->mutex);
  a.value.set_session_id(s->record.id);
  const auto fail = [&](Outcome o) {
    metrics_.CountError(CodeName(o.code));
    spdlog::warn("session {} ({}): packet {} refused: {}: {}", s->record.id, s->record.serial, p.sequence(),
                 CodeName(o.code), o.message);
    a.outcome = std::move(o);
    return a;
  };
  if (s->record.state != kStateOpen)
    return fail(Fail(Code::kFailedPrecondition,
                     fmt::format("session {} is {}: it takes no more data", s->record.id, s->record.state)));
  if (p.sequence() <= s->record.last_sequence) {  // a repeat: acknowledged again, nothing changes
    a.value.set_acknowledged_sequence(s->record.last_sequence);
    *a.value.mutable_progress() = ProgressOf(*s);
    return a;
  }
  if (p.sequence() != s->record.last_sequence + 1)
    return fail(Fail(Code::kFailedPrecondition,
                     fmt::format("sequence {} does not follow the last acknowledged {}: send {} next",
                                 p.sequence(), s->record.last_sequence, s->record.last_sequence + 1)));
  if (p.epochs_size() > limits_.max_epochs_per_packet)
    return fail(Fail(Code::kResourceExhausted, fmt::format("{} epochs in one packet; the limit is {}",
                                                           p.epochs_size(), limits_.max_epochs_per_packet)));
  for (int i = 0; i < p.epochs_size(); ++i)
    if (p.epochs(i).stars_size() > limits_.max_stars_per_epoch)
      return fail(
          Fail(Code::kResourceExhausted, fmt::format("epochs[{}] has {} stars; the limit is {}", i,
                                                     p.epochs(i).stars_size(), limits_.max_stars_per_epoch)));
  if (p.imu().rho_rad_size() / 3 > limits_.max_samples_per_packet)
    return fail(Fail(Code::kResourceExhausted,
                     fmt::format("{} IMU samples in one packet; the limit is {}", p.imu().rho_rad_size() / 3,
                                 limits_.max_samples_per_packet)));

  auto job = std::make_unique<IncrementalCalibration>(*s->job);
  if (Outcome o = ApplyPacket(*s, p, *job); !o.ok()) return fail(std::move(o));
  std::string payload;
  p.SerializeToString(&payload);
  if (Status st = storage_.AppendPacket(s->record.id, p.sequence(), payload); !st.ok())
    return fail(Fail(StorageCode(st), fmt::format("packet {} could not be stored ({}); it is not "
                                                  "acknowledged: send it again",
                                                  p.sequence(), st.message())));
  s->job = std::move(job);
  s->record.last_sequence = p.sequence();
  ++s->version;
  RefreshEstimate(*s, false);
  metrics_.packets_acknowledged++;
  metrics_.samples_ingested += p.imu().rho_rad_size() / 3;
  metrics_.epochs_ingested += p.epochs_size();
  if (s->job->condition().holds != s->condition_reported) {
    s->condition_reported = s->job->condition().holds;
    spdlog::info("session {} ({}): {}", s->record.id, s->record.serial, s->job->condition().advice);
  }
  a.value.set_acknowledged_sequence(p.sequence());
  *a.value.mutable_progress() = ProgressOf(*s);
  lock.unlock();
  s->changed.notify_all();
  metrics_.ack_latency_s.Observe(
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count());
  return a;
}

Answer<v1::Calibration> SessionManager::ToCalibration(const CalibrationRecord& r, bool with_document) {
  Answer<v1::Calibration> a;
  v1::Calibration& c = a.value;
  c.set_serial(r.serial);
  c.set_version(r.version);
  c.set_created_utc(r.created_utc);
  c.set_session_id(r.session_id);
  c.set_estimator(r.estimator);
  c.set_estimator_version(r.estimator_version);
  if (!r.document.empty()) {
    const auto j = nlohmann::json::parse(r.document, nullptr, false);
    if (!j.is_discarded()) {
      for (const auto& x : j["beta_deg"]) c.add_beta_deg(x.get<double>());
      for (const auto& x : j["sigma_beta_arcsec"]) c.add_sigma_beta_arcsec(x.get<double>());
      for (const auto& row : j["P_beta_rad2"])
        for (const auto& x : row) c.add_p_beta_rad2(x.get<double>());
      for (const auto& row : j["P_clb_rad2"])
        for (const auto& x : row) c.add_p_clb_rad2(x.get<double>());
      // Documents stored before the total covariance existed have none of these keys.
      if (j.contains("sigma_beta_total_arcsec"))
        for (const auto& x : j["sigma_beta_total_arcsec"]) c.add_sigma_beta_total_arcsec(x.get<double>());
      if (j.contains("P_beta_total_rad2"))
        for (const auto& row : j["P_beta_total_rad2"])
          for (const auto& x : row) c.add_p_beta_total_rad2(x.get<double>());
      if (j.contains("paper") && j["paper"].is_object() && j["paper"].contains("beta_deg")) {
        for (const auto& x : j["paper"]["beta_deg"]) c.add_paper_beta_deg(x.get<double>());
        for (const auto& x : j["paper"]["sigma_beta_total_arcsec"])
          c.add_paper_sigma_beta_total_arcsec(x.get<double>());
      }
    }
    if (with_document) c.set_calibration_json(r.document);
  }
  return a;
}

Answer<v1::Calibration> SessionManager::Finish(const std::string& id) {
  Answer<v1::Calibration> a;
  auto s = Find(id);
  if (!s) {
    a.outcome = Fail(Code::kNotFound, "no session \"" + id + "\"");
    return a;
  }
  std::unique_lock<std::mutex> lock(s->mutex);
  if (s->record.state == kStateCalibrated) {
    // A retried finish: answer with the calibration this session made.
    auto list = storage_.ListCalibrations(s->record.serial);
    if (list.ok())
      for (const CalibrationRecord& r : *list)
        if (r.session_id == id) return GetCalibration(r.serial, r.version);
    a.outcome = Fail(Code::kInternal, "session " + id + " is calibrated but its calibration was not found");
    return a;
  }
  const auto t0 = std::chrono::steady_clock::now();
  Result<Calibration> cal = s->job->Solve();
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!cal.ok()) {
    metrics_.CountError("FAILED_PRECONDITION");
    spdlog::info("session {} ({}): finish refused, nothing stored: {}", id, s->record.serial,
                 cal.status().message());
    a.outcome = Fail(Code::kFailedPrecondition,
                     cal.status().message() + " — nothing was stored; the session stays open for more data");
    return a;
  }
  nlohmann::ordered_json doc = session::CalibrationToJson(*cal);
  doc["summary"]["time_s"] = seconds;
  CalibrationRecord r;
  r.serial = s->record.serial;
  r.created_utc = NowUtc();
  r.session_id = id;
  r.estimator = cal->estimate.estimator;
  r.estimator_version = kEstimatorVersion;
  nlohmann::ordered_json full = {{"serial", r.serial},
                                 {"version", nullptr},
                                 {"created_utc", r.created_utc},
                                 {"session_id", id},
                                 {"estimator_version", r.estimator_version}};
  for (auto it = doc.begin(); it != doc.end(); ++it)
    if (it.key() != "serial") full[it.key()] = it.value();
  full["artefacts"] = session::CalibrationArtefactsToJson(*cal);
  r.document = full.dump();
  auto version = storage_.StoreCalibration(r);
  if (!version.ok()) {
    a.outcome = Fail(StorageCode(version.status()), "the calibration could not be stored (" +
                                                        version.status().message() +
                                                        "); the session stays open: finish it again");
    return a;
  }
  r.version = *version;
  r.document = WithVersion(std::move(r.document), r.version);
  s->record.state = kStateCalibrated;
  ++s->version;
  metrics_.solves++;
  metrics_.open_sessions--;
  metrics_.solve_duration_s.Observe(seconds);
  const Vector3d beta_deg = cal->estimate.beta_rad * kRadToDeg;
  spdlog::info("session {} ({}): calibrated as version {}: β = ({:.6f}, {:.6f}, {:.6f})°", id, r.serial,
               r.version, beta_deg[0], beta_deg[1], beta_deg[2]);
  lock.unlock();
  s->changed.notify_all();
  return ToCalibration(r, true);
}

Answer<v1::Progress> SessionManager::Get(const std::string& id) {
  Answer<v1::Progress> a;
  auto s = Find(id);
  if (!s) {
    a.outcome = Fail(Code::kNotFound, "no session \"" + id + "\"");
    return a;
  }
  std::lock_guard<std::mutex> lock(s->mutex);
  a.value = ProgressOf(*s);
  return a;
}

Answer<v1::ListSessionsResponse> SessionManager::List() {
  Answer<v1::ListSessionsResponse> a;
  std::vector<std::shared_ptr<Session>> all;
  {
    std::lock_guard<std::mutex> lock(sessions_mutex_);
    for (auto& [id, s] : sessions_) all.push_back(s);
  }
  for (auto& s : all) {
    std::lock_guard<std::mutex> lock(s->mutex);
    *a.value.add_sessions() = ProgressOf(*s);
  }
  return a;
}

Outcome SessionManager::WaitForProgress(const std::string& id, uint64_t* seen,
                                        std::chrono::milliseconds timeout, v1::Progress* progress) {
  auto s = Find(id);
  if (!s) return Fail(Code::kNotFound, "no session \"" + id + "\"");
  std::unique_lock<std::mutex> lock(s->mutex);
  s->changed.wait_for(lock, timeout, [&] { return shutting_down_.load() || s->version > *seen; });
  *seen = s->version;
  *progress = ProgressOf(*s);
  return {};
}

Answer<v1::Calibration> SessionManager::GetCalibration(const std::string& serial, int version,
                                                       bool with_document) {
  if (version < 0) {
    Answer<v1::Calibration> a;
    a.outcome = Fail(Code::kInvalidArgument,
                     fmt::format("version = {}: versions are 1, 2, …; 0 asks for the latest", version));
    return a;
  }
  auto r = storage_.GetCalibration(serial, version);
  if (!r.ok()) {
    Answer<v1::Calibration> a;
    a.outcome = Fail(StorageCode(r.status()), r.status().message());
    return a;
  }
  return ToCalibration(*r, with_document);
}

Answer<v1::ListCalibrationsResponse> SessionManager::ListCalibrations(const std::string& serial) {
  Answer<v1::ListCalibrationsResponse> a;
  auto list = storage_.ListCalibrations(serial);
  if (!list.ok()) {
    a.outcome = Fail(StorageCode(list.status()), list.status().message());
    return a;
  }
  for (const CalibrationRecord& r : *list) *a.value.add_calibrations() = ToCalibration(r, false).value;
  return a;
}

}  // namespace astrocal::server
