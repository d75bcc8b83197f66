#include "watch_command.h"

#include <fmt/format.h>
#include <unistd.h>

#include <ctime>
#include <iostream>

#include "astrocal/core/status.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "calibration_text.h"
#include "exit_codes.h"
#include "grpc_client.h"

namespace astrocal::cli {

namespace {

std::string Axis(const google::protobuf::RepeatedField<double>& v) {
  return v.size() == 3 ? fmt::format("[{:+.3f}, {:+.3f}, {:+.3f}]", v[0], v[1], v[2]) : "[]";
}

std::string Clock() {
  const std::time_t t = std::time(nullptr);
  std::tm tm{};
  localtime_r(&t, &tm);
  char buf[16];
  std::strftime(buf, sizeof buf, "%H:%M:%S", &tm);
  return buf;
}

// The whole view, for a terminal (redrawn in place).
std::string View(const v1::Progress& p) {
  const v1::Condition& c = p.condition();
  std::string out = fmt::format("session {} ({}) {} · packet {} · {} epochs ({} dropped) · {} samples\n",
                                p.session_id(), p.serial(), v1::SessionState_Name(p.state()),
                                p.last_acknowledged_sequence(), p.epochs(), p.epochs_dropped(), p.samples());
  out += "verdict: " + VerdictText(p.verdict(), p.verdict_reason()) + "\n";
  out += fmt::format("increments {} used, {} rejected\n", p.increments_used(), p.increments_rejected());
  out += fmt::format("two-distinct-axes condition: {}\n", c.holds() ? "HOLDS" : "not yet");
  for (int i = 0; i < c.bundles_size(); ++i)
    out += fmt::format("  bundle {}: VF {} · {} increment(s), {:.1f}°\n", i + 1, Axis(c.bundles(i).axis_vf()),
                       c.bundles(i).increments(), c.bundles(i).total_angle_deg());
  if (c.eigenvalues_size() == 3)
    out +=
        fmt::format("  smallest eigenvalue {:.5f} (of {:.5f}); worst axis MF {} VF {}\n", c.min_eigenvalue(),
                    c.eigenvalues(2), Axis(c.worst_axis_mf()), Axis(c.worst_axis_vf()));
  out += "  " + c.advice() + "\n";
  if (p.estimate().beta_deg_size() == 3)
    out += fmt::format(
        "β ≈ ({:+.6f}, {:+.6f}, {:+.6f})°   σ ({:.2f}, {:.2f}, {:.2f})″ ({}){}\n", p.estimate().beta_deg(0),
        p.estimate().beta_deg(1), p.estimate().beta_deg(2), p.estimate().sigma_beta_arcsec(0),
        p.estimate().sigma_beta_arcsec(1), p.estimate().sigma_beta_arcsec(2), p.estimate().estimator(),
        p.estimate().sigma_beta_total_arcsec_size() == 3
            ? fmt::format(", σ total ({:.2f}, {:.2f}, {:.2f})″", p.estimate().sigma_beta_total_arcsec(0),
                          p.estimate().sigma_beta_total_arcsec(1), p.estimate().sigma_beta_total_arcsec(2))
            : std::string());
  if (p.has_plan()) {  // the planner's advice (SPEC §16), when the header describes the stand
    const v1::Plan& pl = p.plan();
    if (!pl.unavailable().empty())
      out += "plan: none yet (" + pl.unavailable() + ")\n";
    else if (pl.enough())
      out += "plan: ENOUGH — " + pl.reason() + "\n";
    else
      out += fmt::format("plan: next azimuth {:.1f}°, tilt {:.1f}°, hold {} epochs — {}\n",
                         pl.next_azimuth_deg(), pl.next_tilt_deg(), pl.hold_epochs(), pl.reason());
  }
  for (const std::string& why : p.rejected()) out += "  rejected: " + why + "\n";
  return out;
}

// One line per event, for a pipe or a log.
std::string Line(const v1::Progress& p) {
  const v1::Condition& c = p.condition();
  std::string beta;
  if (p.estimate().beta_deg_size() == 3)
    beta = fmt::format(" beta_deg=[{:.6f},{:.6f},{:.6f}] sigma_arcsec=[{:.2f},{:.2f},{:.2f}]",
                       p.estimate().beta_deg(0), p.estimate().beta_deg(1), p.estimate().beta_deg(2),
                       p.estimate().sigma_beta_arcsec(0), p.estimate().sigma_beta_arcsec(1),
                       p.estimate().sigma_beta_arcsec(2));
  if (p.estimate().sigma_beta_total_arcsec_size() == 3)
    beta += fmt::format(" sigma_total_arcsec=[{:.2f},{:.2f},{:.2f}]", p.estimate().sigma_beta_total_arcsec(0),
                        p.estimate().sigma_beta_total_arcsec(1), p.estimate().sigma_beta_total_arcsec(2));
  if (p.has_plan() && p.plan().unavailable().empty())
    beta += fmt::format(" plan_enough={} next_azimuth_deg={:.1f} next_tilt_deg={:.1f} hold_epochs={}",
                        p.plan().enough() ? "yes" : "no", p.plan().next_azimuth_deg(),
                        p.plan().next_tilt_deg(), p.plan().hold_epochs());
  return fmt::format(
      "{} {} {} state={} packet={} epochs={} samples={} increments={} rejected={} bundles={} holds={} "
      "min_eigenvalue={:.5f} worst_axis_vf={}{} verdict={}\n",
      Clock(), p.session_id(), p.serial(), v1::SessionState_Name(p.state()), p.last_acknowledged_sequence(),
      p.epochs(), p.samples(), p.increments_used(), p.increments_rejected(), c.bundles_size(),
      c.holds() ? "yes" : "no", c.min_eigenvalue(), Axis(c.worst_axis_vf()), beta,
      v1::Verdict::Value_Name(p.verdict()));
}

struct WatchArgs {
  std::string session_id, serial;
  ConnectionOptions connection;
};

int RunWatch(const WatchArgs& args) {
  int code = kExitOk;
  const auto connection = ServerConnection::Create("watch", args.connection, &code);
  if (!connection) return code;
  auto channel = connection->ConnectOrSay();
  if (!channel) return kExitServerUnreachable;
  auto stub = v1::CalibrationService::NewStub(channel);
  std::string id = args.session_id;
  if (id.empty()) {
    // The unit's open session, else its latest: its sessions only, page by page.
    v1::ListSessionsRequest req;
    req.set_serial(args.serial);
    req.set_page_size(1000);
    for (;;) {
      v1::ListSessionsResponse list;
      const grpc::Status st = stub->ListSessions(connection->NewContext().get(), req, &list);
      if (!st.ok()) return connection->Fail("list sessions", st);
      for (const v1::Progress& p : list.sessions())
        if (p.serial() == args.serial && (id.empty() || p.state() == v1::OPEN)) id = p.session_id();
      if (list.next_page_token().empty()) break;
      req.set_page_token(list.next_page_token());
    }
    if (id.empty()) {
      std::cerr << "astrocal watch: no session of serial " << args.serial << " on " << args.connection.server
                << "\n";
      return kExitBadInput;
    }
  }
  const auto ctx = connection->NewContext();
  v1::WatchSessionRequest req;
  req.set_session_id(id);
  auto reader = stub->WatchSession(ctx.get(), req);
  const bool tty = ::isatty(1) != 0;
  v1::Progress p;
  while (reader->Read(&p)) {
    if (tty) {
      std::cout << "\x1b[H\x1b[2J" << View(p) << std::flush;
    } else {
      std::cout << Line(p) << std::flush;
    }
  }
  const grpc::Status st = reader->Finish();
  if (!st.ok()) return connection->Fail("watch this session", st);
  return kExitOk;
}

struct ListArgs {
  std::string serial;
  std::string state;  // the sessions' list: only this state
  int64_t limit = 0;  // the sessions' list: at most this many (0: all)
  ConnectionOptions connection;
};

int RunList(const ListArgs& args) {
  int code = kExitOk;
  const auto connection = ServerConnection::Create("list", args.connection, &code);
  if (!connection) return code;
  auto channel = connection->ConnectOrSay();
  if (!channel) return kExitServerUnreachable;
  auto stub = v1::CalibrationService::NewStub(channel);
  const auto ctx = connection->NewContext();
  if (args.serial.empty()) {
    // Every session (or those of --state), page by page as the server gives them.
    v1::ListSessionsRequest req;
    req.set_page_size(1000);
    if (!args.state.empty()) {
      v1::SessionState state;
      if (!v1::SessionState_Parse(args.state, &state) || state == v1::SESSION_STATE_UNSPECIFIED) {
        std::cerr << "astrocal list: --state " << args.state
                  << " is not a session state (OPEN, CALIBRATED, CANCELLED, ABANDONED, NEEDS_REPAIR)\n";
        return kExitBadInput;
      }
      req.set_state(state);
    }
    int64_t shown = 0;
    for (;;) {
      v1::ListSessionsResponse list;
      const grpc::Status st = stub->ListSessions(connection->NewContext().get(), req, &list);
      if (!st.ok()) return connection->Fail("list sessions", st);
      for (const v1::Progress& p : list.sessions()) {
        if (args.limit > 0 && shown == args.limit) return kExitOk;
        ++shown;
        std::cout << fmt::format(
            "{}  {:<14} {:<12} packet {:>6}  {:>3} epochs  condition {:<7}  {}{}\n", p.session_id(),
            p.serial(), v1::SessionState_Name(p.state()), p.last_acknowledged_sequence(), p.epochs(),
            p.condition().holds() ? "holds" : "not yet", v1::Verdict::Value_Name(p.verdict()),
            p.state_reason().empty() ? "" : "  (" + p.state_reason() + ")");
      }
      if (list.next_page_token().empty()) break;
      req.set_page_token(list.next_page_token());
    }
    return kExitOk;
  }
  v1::ListCalibrationsRequest req;
  req.set_serial(args.serial);
  v1::ListCalibrationsResponse list;
  const grpc::Status st = stub->ListCalibrations(ctx.get(), req, &list);
  if (!st.ok()) return connection->Fail("read calibrations", st);
  if (list.calibrations_size() == 0) {
    std::cerr << "astrocal list: no calibration is stored for serial " << args.serial << "\n";
    return kExitBadInput;
  }
  for (const v1::Calibration& c : list.calibrations()) {
    // Who stored it (issue 12): the finish's token, from the summary (absent for versions stored before).
    const std::string by = c.stored_by().has_finished_by()
                               ? "  stored by " + Quoted(c.stored_by().finished_by().token())
                               : std::string();
    std::cout << fmt::format("{} version {:>3}  {}  session {}  {} ({}){}\n", c.serial(), c.version(),
                             c.created_utc(), c.session_id(), c.estimator(), c.estimator_version(), by);
  }
  return kExitOk;
}

}  // namespace

void AddWatchCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<WatchArgs>();
  CLI::App* cmd =
      app.add_subcommand("watch", "Watch a session live: axis bundles, the missing axis, β and σ");
  cmd->add_option("SESSION_ID", args->session_id, "session to watch");
  cmd->add_option("--serial", args->serial, "watch the open session of this unit instead");
  AddConnectionOptions(cmd, &args->connection);
  cmd->callback([args, cmd, &exit_code] {
    if (args->session_id.empty() == args->serial.empty())
      throw CLI::ValidationError("watch", "give either SESSION_ID or --serial");
    exit_code = RunWatch(*args);
    (void)cmd;
  });
}

void AddListCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<ListArgs>();
  CLI::App* cmd =
      app.add_subcommand("list", "List a serial's calibration versions, or (no serial) the sessions");
  cmd->add_option("SERIAL", args->serial, "unit serial");
  cmd->add_option("--state", args->state,
                  "the sessions' list: only sessions in this state (OPEN, CALIBRATED, CANCELLED, ABANDONED, "
                  "NEEDS_REPAIR)");
  cmd->add_option("--limit", args->limit, "the sessions' list: at most this many (default: all)")
      ->check(CLI::Range(int64_t{0}, int64_t{1} << 40));
  AddConnectionOptions(cmd, &args->connection);
  cmd->callback([args, &exit_code] { exit_code = RunList(*args); });
}

}  // namespace astrocal::cli
