#include "adaptive_command.h"

#include <fmt/format.h>

#include <chrono>
#include <iostream>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "exit_codes.h"

namespace astrocal::cli {

using so3::kArcsecToRad;
using so3::kRadToArcsec;
using so3::kRadToDeg;

namespace {

std::string Arcsec3(const Vector3d& v) {
  return fmt::format("({:.2f}, {:.2f}, {:.2f})″", v[0] * kRadToArcsec, v[1] * kRadToArcsec,
                     v[2] * kRadToArcsec);
}

}  // namespace

void AdaptiveArgs::Add(CLI::App* cmd, bool montecarlo) {
  cmd->add_option("--target-sigma-arcsec", target_sigma_arcsec,
                  "adaptive: the σ_total to reach, one number for every angle or three for ψ ϑ γ")
      ->expected(1, 3)
      ->check(CLI::Range(0.0, 3600.0));
  cmd->add_option("--max-minutes", max_minutes, "adaptive: the longest session, in minutes of station time")
      ->capture_default_str()
      ->check(CLI::Range(0.5, 600.0));
  if (montecarlo) {
    cmd->add_option("--target-from-scenario", target_from,
                    "adaptive: each run's target is the σ_total of the same unit on this fixed schedule")
        ->check(CLI::IsMember({"paper", "short"}));
    return;
  }
  connection.server.clear();
  AddConnectionOptions(cmd, &connection);
  cmd->add_option("--session-key", session_key,
                  "adaptive with --server: the session's key (default: adaptive-SERIAL-seed-SEED)");
}

Result<sim::AdaptiveOptions> AdaptiveArgs::Options() const {
  sim::AdaptiveOptions a;
  a.max_minutes = max_minutes;
  if (target_sigma_arcsec.size() == 1)
    a.planner.target_sigma_rad = Vector3d::Constant(target_sigma_arcsec[0] * kArcsecToRad);
  else if (target_sigma_arcsec.size() == 3)
    a.planner.target_sigma_rad =
        Vector3d(target_sigma_arcsec[0], target_sigma_arcsec[1], target_sigma_arcsec[2]) * kArcsecToRad;
  else if (!target_sigma_arcsec.empty())
    return InvalidArgument("--target-sigma-arcsec takes one number or three (ψ ϑ γ), got " +
                           std::to_string(target_sigma_arcsec.size()));
  if (Status s = a.planner.Validate(); !s.ok()) return s;
  return a;
}

namespace {

// The station's side of a live adaptive session (simulate --server): the session on the server, what has been
// sent of it, and the plan read back from the server's progress.
class LiveStation {
 public:
  LiveStation(const ServerConnection& connection, std::shared_ptr<grpc::Channel> channel, std::string key,
              const Vector3d& target_rad)
      : connection_(connection),
        stub_(v1::CalibrationService::NewStub(std::move(channel))),
        key_(std::move(key)),
        target_rad_(target_rad) {}

  // Streams what the station measured since the last step, waits for the server's plan made after the last
  // epoch, and returns it.
  Result<HoldPlan> Step(const sim::SimulatedSession& so_far) {
    if (session_id_.empty())
      if (Status st = Open(so_far.device); !st.ok()) return st;
    const std::vector<v1::IngestRequest> packets =
        adapter::BuildPackets(so_far.device, so_far.epochs, so_far.imu, 2000, from_);
    for (v1::IngestRequest p : packets) {
      p.set_session_id(session_id_);
      const auto ctx = connection_.NewContext();
      auto stream = stub_->Ingest(ctx.get());
      v1::IngestResponse ack;
      if (!stream->Write(p) || !stream->Read(&ack)) {
        stream->WritesDone();
        const grpc::Status st = stream->Finish();
        return Status(StatusCode::kUnavailable,
                      "packet " + std::to_string(p.sequence()) + ": " + st.error_message());
      }
      stream->WritesDone();
      if (const grpc::Status st = stream->Finish(); !st.ok())
        return Status(StatusCode::kUnavailable,
                      "packet " + std::to_string(p.sequence()) + ": " + st.error_message());
      from_.next_sequence = p.sequence() + 1;
    }
    if (!so_far.epochs.empty()) from_.after_epoch_n = so_far.epochs.back().n;
    if (!so_far.imu.empty() && !so_far.imu.back().rho_rad.empty())
      from_.after_sample_k =
          so_far.imu.back().first_k + static_cast<int64_t>(so_far.imu.back().rho_rad.size()) - 1;
    // The server plans again after each new epoch, at the end of a burst of packets.
    const int64_t last_n = so_far.epochs.empty() ? 0 : so_far.epochs.back().n;
    v1::Progress progress;
    for (int i = 0; i < 600; ++i) {
      v1::GetSessionRequest req;
      req.set_session_id(session_id_);
      const auto ctx = connection_.NewContext();
      if (const grpc::Status st = stub_->GetSession(ctx.get(), req, &progress); !st.ok())
        return Status(StatusCode::kUnavailable, "reading the session's progress: " + st.error_message());
      if (progress.has_plan() && progress.plan().epoch_n() == last_n) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    const v1::Plan& pl = progress.plan();
    if (!progress.has_plan() || pl.epoch_n() != last_n)
      return Status(StatusCode::kUnavailable,
                    "the server made no plan after epoch " + std::to_string(last_n) + " within 30 s");
    if (!pl.unavailable().empty()) return FailedPrecondition("the server has no plan: " + pl.unavailable());
    HoldPlan plan;
    plan.next_azimuth_rad = pl.next_azimuth_deg() * so3::kDegToRad;
    plan.next_tilt_rad = pl.next_tilt_deg() * so3::kDegToRad;
    plan.hold_epochs = pl.hold_epochs();
    plan.enough = pl.enough();
    plan.reason = pl.reason();
    plan.target_reachable = pl.target_reachable();
    plan.station_time_s = pl.station_time_s();
    const auto vec = [](const google::protobuf::RepeatedField<double>& v) {
      return v.size() == 3 ? Vector3d(v[0], v[1], v[2]) * kArcsecToRad : Vector3d(Vector3d::Zero());
    };
    plan.sigma_total_rad = vec(pl.sigma_total_arcsec());
    plan.predicted_sigma_total_rad = vec(pl.predicted_sigma_total_arcsec());
    plan.floor_sigma_rad = vec(pl.floor_sigma_arcsec());
    return plan;
  }

  // FinishSession: the stored calibration.
  Result<v1::Calibration> Finish() {
    v1::FinishSessionRequest req;
    req.set_session_id(session_id_);
    v1::Calibration c;
    const auto ctx = connection_.NewContext();
    if (const grpc::Status st = stub_->FinishSession(ctx.get(), req, &c); !st.ok()) {
      finish_status_ = st;
      return Status(StatusCode::kFailedPrecondition, st.error_message());
    }
    return c;
  }
  const grpc::Status& finish_status() const { return finish_status_; }
  const std::string& session_id() const { return session_id_; }

 private:
  Status Open(const DeviceDescription& device) {
    v1::OpenSessionRequest open;
    *open.mutable_header() = adapter::ToProto(device);
    open.set_session_key(key_);
    if ((target_rad_.array() > 0.0).any())
      for (int i = 0; i < 3; ++i) open.add_target_sigma_arcsec(target_rad_[i] * kRadToArcsec);
    v1::OpenSessionResponse opened;
    const auto ctx = connection_.NewContext();
    if (const grpc::Status st = stub_->OpenSession(ctx.get(), open, &opened); !st.ok())
      return Status(StatusCode::kUnavailable, "opening the session: " + st.error_message());
    if (opened.state() != v1::OPEN)
      return FailedPrecondition("session " + opened.session_id() + " under key \"" + key_ +
                                "\" is not OPEN; choose another --session-key");
    if (opened.last_acknowledged_sequence() > 0)
      return FailedPrecondition("session " + opened.session_id() + " under key \"" + key_ +
                                "\" has data already; choose another --session-key");
    session_id_ = opened.session_id();
    std::cerr << "astrocal simulate: streaming to session " << session_id_ << " on "
              << connection_.current_server() << "\n";
    return Status::Ok();
  }

  const ServerConnection& connection_;
  std::unique_ptr<v1::CalibrationService::Stub> stub_;
  std::string key_;
  Vector3d target_rad_;
  std::string session_id_;
  adapter::ResumePoint from_;
  grpc::Status finish_status_;
};

}  // namespace

int RunSimulateAdaptive(const sim::SimulationOptions& options, const AdaptiveArgs& args,
                        const std::string& output) {
  Result<sim::AdaptiveOptions> adaptive = args.Options();
  if (!adaptive.ok()) {
    std::cerr << "astrocal simulate: " << adaptive.status().message() << "\n";
    return kExitBadInput;
  }
  std::unique_ptr<ServerConnection> connection;
  std::unique_ptr<LiveStation> live;
  Status live_failure = Status::Ok();
  sim::AdaptivePlanSource source;
  if (!args.connection.server.empty()) {  // live: follow the server's plan
    int code = kExitOk;
    connection = ServerConnection::Create("simulate", args.connection, &code);
    if (!connection) return code;
    std::shared_ptr<grpc::Channel> channel = connection->ConnectOrSay();
    if (!channel) return kExitServerUnreachable;
    const std::string key = args.session_key.empty()
                                ? "adaptive-" + options.serial + "-seed-" + std::to_string(options.seed)
                                : args.session_key;
    live = std::make_unique<LiveStation>(*connection, channel, key, adaptive->planner.target_sigma_rad);
    source = [&](const sim::SimulatedSession& so_far, const SessionView&, const Matrix3d&) {
      Result<HoldPlan> plan = live->Step(so_far);
      if (!plan.ok()) live_failure = plan.status();
      return plan;
    };
  }
  Result<sim::AdaptiveSession> r = sim::SimulateAdaptive(options, *adaptive, sim::BuiltInSky(), {}, source);
  if (!r.ok()) {
    std::cerr << "astrocal simulate: " << r.status().message() << "\n";
    return kExitBadInput;
  }
  sim::SimulationOptions written = options;
  written.scenario = sim::Scenario::kAdaptive;
  const format::SessionFile file = format::ToSessionFile(r->session, written);
  if (Status s = format::WriteSessionFile(file, output); !s.ok()) {
    std::cerr << "astrocal simulate: " << s.message() << "\n";
    return kExitFailure;
  }
  for (const sim::AdaptiveStep& step : r->steps)
    std::cout << fmt::format("  t {:6.0f} s  σ_total {}  {}\n", step.t_s, Arcsec3(step.plan.sigma_total_rad),
                             step.plan.reason);
  std::cout << fmt::format("{}: {} epochs, {:.1f} min (adaptive scenario, seed {}); {} by {}\n", output,
                           file.epochs.size(), r->duration_s / 60.0, options.seed,
                           r->stopped_by_planner ? "stopped" : "ended", r->stop_reason);
  if (!live) return kExitOk;
  if (!live_failure.ok()) {  // the session stays OPEN on the server: stream again with its key to go on
    std::cerr << "astrocal simulate: " << live_failure.message() << "\n";
    return live_failure.code() == StatusCode::kUnavailable ? kExitServerUnreachable : kExitFailure;
  }
  Result<v1::Calibration> c = live->Finish();
  if (!c.ok()) return connection->Fail("finish the session", live->finish_status());
  std::cout << fmt::format(
      "stored {} version {}: β ({:.6f}, {:.6f}, {:.6f})°, σ_total ({:.2f}, {:.2f}, {:.2f})″\n", c->serial(),
      c->version(), c->beta_deg(0), c->beta_deg(1), c->beta_deg(2), c->sigma_beta_total_arcsec(0),
      c->sigma_beta_total_arcsec(1), c->sigma_beta_total_arcsec(2));
  return kExitOk;
}

nlohmann::ordered_json AdaptiveJson(const sim::AdaptiveStatistics& a) {
  return {{"runs", a.runs},
          {"median_minutes", a.median_minutes},
          {"p90_minutes", a.p90_minutes},
          {"max_minutes", a.max_minutes},
          {"stopped_by_planner", a.stopped_by_planner},
          {"reached_target", a.reached_target},
          {"mean_target_arcsec",
           {a.mean_target_rad[0] * kRadToArcsec, a.mean_target_rad[1] * kRadToArcsec,
            a.mean_target_rad[2] * kRadToArcsec}},
          {"minutes", a.minutes}};
}

std::string AdaptiveText(const sim::AdaptiveStatistics& a) {
  return fmt::format(
      "adaptive station: {} sessions, {:.1f} min median, {:.1f} min 90th percentile, {:.1f} min longest; "
      "{:.0f} % stopped by the planner; mean target {}; stored σ_total at or below the target in {:.0f} %\n",
      a.runs, a.median_minutes, a.p90_minutes, a.max_minutes, 100.0 * a.stopped_by_planner,
      Arcsec3(a.mean_target_rad), 100.0 * a.reached_target);
}

}  // namespace astrocal::cli
