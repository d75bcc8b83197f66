#include "server_commands.h"

#include <fmt/format.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <iostream>
#include <mutex>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/format/session_file.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "calibration_text.h"
#include "exit_codes.h"
#include "grpc_client.h"
#include "session_key.h"

namespace astrocal::cli {

namespace {

struct StreamArgs {
  std::string file, session_key;
  ConnectionOptions connection;
  bool json = false;
  int samples_per_packet = 2000;
  // Attempts in a row that make no progress before giving up (each after a back-off of 0.2 s doubling to 5 s,
  // or the server's retry hint): the default rides out a database restart of half a minute and more.
  int retries = 12;
  double ack_timeout_s =
      5.0;            // no acknowledgement for this long: the node is taken for gone (frozen, cut off)
  double rate = 0.0;  // 0: as fast as the server acknowledges
};

// Refusals a later attempt may not meet (the node is starting, cannot store now, holds the session elsewhere,
// is overloaded, or the connection dropped); the others end the command.
bool Transient(const grpc::Status& st) {
  switch (st.error_code()) {
    case grpc::StatusCode::UNAVAILABLE:
    case grpc::StatusCode::DEADLINE_EXCEEDED:
    case grpc::StatusCode::CANCELLED:
      return ReasonOf(st) != "DATABASE_LOST";
    case grpc::StatusCode::RESOURCE_EXHAUSTED:
      return ReasonOf(st) == "OVERLOADED";
    default:
      return false;
  }
}

// Whether another node of --server may serve where this one did not.
bool TryAnotherNode(const grpc::Status& st) {
  const std::string reason = ReasonOf(st);
  return reason == "HELD_ELSEWHERE" || reason == "LEASE_LAPSED" || reason == "DATABASE_LOST" ||
         reason == "STORAGE_UNAVAILABLE" || reason.empty();
}

std::chrono::system_clock::time_point After(double seconds) {
  return std::chrono::system_clock::now() + std::chrono::microseconds(static_cast<int64_t>(seconds * 1e6));
}

// Cancels an Ingest stream when no acknowledgement comes within the timeout after a packet is sent.
class AckWatchdog {
 public:
  AckWatchdog(grpc::ClientContext* ctx, double timeout_s)
      : ctx_(ctx), timeout_(std::chrono::microseconds(static_cast<int64_t>(timeout_s * 1e6))) {
    thread_ = std::thread([this] { Run(); });
  }
  ~AckWatchdog() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      done_ = true;
    }
    cv_.notify_all();
    thread_.join();
  }
  void Sent() {
    std::lock_guard<std::mutex> lock(mutex_);
    due_ = std::chrono::steady_clock::now() + timeout_;
    waiting_ = true;
    cv_.notify_all();
  }
  void Acknowledged() {
    std::lock_guard<std::mutex> lock(mutex_);
    waiting_ = false;
  }
  bool fired() const { return fired_.load(); }

 private:
  void Run() {
    std::unique_lock<std::mutex> lock(mutex_);
    while (!done_) {
      if (!waiting_) {
        cv_.wait(lock, [&] { return done_ || waiting_; });
        continue;
      }
      if (cv_.wait_until(lock, due_, [&] { return done_ || !waiting_; })) continue;
      if (std::chrono::steady_clock::now() >= due_ && waiting_) {
        fired_ = true;
        waiting_ = false;
        ctx_->TryCancel();
      }
    }
  }
  grpc::ClientContext* ctx_;
  const std::chrono::steady_clock::duration timeout_;
  std::mutex mutex_;
  std::condition_variable cv_;
  bool done_ = false, waiting_ = false;
  std::chrono::steady_clock::time_point due_;
  std::atomic<bool> fired_{false};
  std::thread thread_;
};

int RunStream(const StreamArgs& args) {
  int code = kExitOk;
  const auto connection = ServerConnection::Create("stream", args.connection, &code);
  if (!connection) return code;
  auto file = format::ReadSessionFile(args.file);
  if (!file.ok()) {
    std::cerr << "astrocal stream: " << file.status().message() << "\n";
    return kExitBadInput;
  }
  const std::string& server = args.connection.server;
  const double connect_timeout_s = args.connection.connect_timeout_s;
  const std::string key = args.session_key.empty() ? DefaultSessionKey(*file) : args.session_key;
  v1::OpenSessionRequest open;
  *open.mutable_header() = adapter::ToProto(file->device);
  open.set_session_key(key);

  std::string session_id;
  std::string streaming_to;  // the node of the last channel (several --server addresses: it may change)
  int failures = 0;          // attempts in a row that made no progress
  // A failed attempt: false when the retries are used up; else after the back-off (the server's hint, when it
  // gave one) the next attempt goes on, through another node when that may help.
  const auto again = [&](const grpc::Status& st, const std::string& what) {
    if (++failures > args.retries) return false;
    if (!what.empty()) std::cerr << "astrocal stream: " << what << "\n";
    if (connection->servers().size() > 1 && TryAnotherNode(st)) connection->MoveOn();
    const double back_off_s = std::min(5.0, 0.2 * static_cast<double>(1 << std::min(failures - 1, 5)));
    std::this_thread::sleep_for(std::chrono::milliseconds(
        static_cast<int64_t>(1000 * std::max(back_off_s, std::min(30.0, RetryAfterOf(st))))));
    return true;
  };
  for (int attempt = 0;; ++attempt) {
    // Within half a second the operator is told what the command waits for, unless it is already connected.
    std::string error;
    bool lasting = false;  // a TLS handshake that fails: another attempt fails the same way
    std::shared_ptr<grpc::Channel> channel;
    if (attempt == 0) channel = connection->Connect(std::min(0.5, connect_timeout_s), &error, &lasting);
    if (!channel && !lasting) {
      std::cerr << fmt::format("astrocal stream: connecting to {} (attempt {} of {})\n", server, failures + 1,
                               args.retries + 1);
      channel = connection->Connect(connect_timeout_s, &error, &lasting);
    }
    if (!channel) {
      if (lasting || !again(grpc::Status(grpc::StatusCode::UNAVAILABLE, error), "")) {
        std::cerr << "astrocal stream: " << error << "\n";
        return kExitServerUnreachable;
      }
      continue;
    }
    if (connection->servers().size() > 1 && connection->current_server() != streaming_to) {
      streaming_to = connection->current_server();
      std::cerr << "astrocal stream: connected to " << streaming_to << "\n";
    }
    auto stub = v1::CalibrationService::NewStub(channel);
    const auto finish = [&](v1::Calibration* cal) {
      v1::FinishSessionRequest fin;
      fin.set_session_id(session_id);
      auto ctx = connection->NewContext();
      ctx->set_deadline(After(600.0));  // the solve, on a loaded server
      return stub->FinishSession(ctx.get(), fin, cal);
    };
    v1::OpenSessionResponse opened;
    grpc::Status st;
    {
      auto ctx = connection->NewContext();
      ctx->set_deadline(After(std::max(connect_timeout_s, 1.0) + 10.0));
      st = stub->OpenSession(ctx.get(), open, &opened);
    }
    if (!st.ok()) {
      if (Transient(st) && again(st, st.error_message())) continue;
      return connection->Fail("open sessions", st);
    }
    session_id = opened.session_id();
    if (opened.state() == v1::CALIBRATED) {  // another stream of this file, or an earlier run, finished it
      v1::Calibration cal;
      st = finish(&cal);  // a finished session's finish answers its stored calibration
      if (!st.ok()) {
        if (Transient(st) && again(st, st.error_message())) continue;
        return connection->Fail("finish this session", st);
      }
      std::cerr << fmt::format("astrocal stream: session {} is calibrated already (version {} of {})\n",
                               session_id, cal.version(), cal.serial());
      PrintCalibration(cal, args.json);
      return kExitOk;
    }
    if (opened.state() == v1::CANCELLED) {
      std::cerr << fmt::format(
          "astrocal stream: session {} was cancelled: it takes no more data; stream with --session-key NEW "
          "to "
          "start a new session\n",
          session_id);
      return kExitBadInput;
    }
    // The rest of the file, after the data the server has stored (whatever packet size sent them).
    adapter::ResumePoint from;
    from.next_sequence = opened.last_acknowledged_sequence() + 1;
    if (opened.has_last_sample_k()) from.after_sample_k = opened.last_sample_k();
    if (opened.has_last_epoch_n()) from.after_epoch_n = opened.last_epoch_n();
    const bool resumable_by_data =
        opened.last_acknowledged_sequence() == 0 || opened.has_last_sample_k() || opened.has_last_epoch_n();
    std::vector<v1::IngestRequest> packets;
    if (resumable_by_data) {
      packets = adapter::BuildPackets(file->device, file->epochs, file->imu, args.samples_per_packet, from);
    } else {  // a session stored before the server kept where its data end: resume by packet count
      packets = adapter::BuildPackets(file->device, file->epochs, file->imu, args.samples_per_packet);
      const auto skip =
          std::min<size_t>(packets.size(), static_cast<size_t>(opened.last_acknowledged_sequence()));
      packets.erase(packets.begin(), packets.begin() + static_cast<long>(skip));
    }
    if (opened.last_acknowledged_sequence() > 0 && opened.state() == v1::OPEN)
      std::cerr << fmt::format("astrocal stream: resuming session {} after packet {} ({} packets to send)\n",
                               session_id, opened.last_acknowledged_sequence(), packets.size());
    int64_t acked = opened.last_acknowledged_sequence();
    const int64_t acked_at_open = acked;
    const int64_t total = acked + static_cast<int64_t>(packets.size());
    if (opened.state() == v1::OPEN && !packets.empty()) {
      const auto ictx = connection->NewContext();
      auto stream = stub->Ingest(ictx.get());
      v1::IngestResponse ack;
      const bool tty = ::isatty(2) != 0;
      const size_t step = std::max<size_t>(1, packets.size() / 10);
      const auto wall_start = std::chrono::steady_clock::now();
      const double t_first = adapter::PacketTime(file->device, packets.front());
      AckWatchdog watchdog(ictx.get(), args.ack_timeout_s);
      for (size_t i = 0; i < packets.size(); ++i) {
        v1::IngestRequest p = packets[i];
        p.set_session_id(session_id);
        if (args.rate >
            0.0) {  // R× real time: a packet leaves when the session's clock reaches its last datum
          const double due_s = (adapter::PacketTime(file->device, p) - t_first) / args.rate;
          std::this_thread::sleep_until(wall_start +
                                        std::chrono::microseconds(static_cast<int64_t>(due_s * 1e6)));
        }
        watchdog.Sent();
        if (!stream->Write(p) || !stream->Read(&ack)) break;
        watchdog.Acknowledged();
        acked = ack.acknowledged_sequence();
        if (!args.json && (tty || (i + 1) % step == 0 || i + 1 == packets.size())) {
          const v1::Progress& pr = ack.progress();
          std::string beta;
          if (pr.estimate().beta_deg_size() == 3) {
            // The live estimate is the paper's; its total σ (SPEC §13) is the one to read when present.
            const auto& e = pr.estimate();
            const bool with_total = e.sigma_beta_total_arcsec_size() == 3;
            beta = fmt::format(", β ≈ ({:.4f}, {:.4f}, {:.4f})° σ{} ({:.1f}, {:.1f}, {:.1f})″", e.beta_deg(0),
                               e.beta_deg(1), e.beta_deg(2), with_total ? " total" : "",
                               with_total ? e.sigma_beta_total_arcsec(0) : e.sigma_beta_arcsec(0),
                               with_total ? e.sigma_beta_total_arcsec(1) : e.sigma_beta_arcsec(1),
                               with_total ? e.sigma_beta_total_arcsec(2) : e.sigma_beta_arcsec(2));
          }
          std::cerr << fmt::format("{}packet {}/{}: {} epochs, {} samples, {} increments, condition {}{}{}",
                                   tty ? "\r" : "", acked, total, pr.epochs(), pr.samples(),
                                   pr.increments_used(), pr.condition().holds() ? "holds" : "not yet", beta,
                                   tty ? "   " : "\n");
        }
      }
      if (tty && !args.json) std::cerr << "\n";
      stream->WritesDone();
      st = stream->Finish();
      if (acked > acked_at_open) failures = 0;  // progress: the retries count again from here
      if (watchdog.fired()) {
        const grpc::Status gone(grpc::StatusCode::UNAVAILABLE, "no acknowledgement");
        if (again(gone,
                  fmt::format("no acknowledgement from {} within {:g} s (--ack-timeout-s) after packet {}; "
                              "resuming",
                              connection->current_server(), args.ack_timeout_s, acked)))
          continue;
        std::cerr << "astrocal stream: the server stopped acknowledging; giving up after the retries\n";
        return kExitServerUnreachable;
      }
      if (!st.ok() || acked < total) {
        if (st.error_code() == grpc::StatusCode::FAILED_PRECONDITION) {
          // Another stream of the same file may have finished the session meanwhile: then its calibration is
          // the answer.
          v1::GetSessionRequest get;
          get.set_session_id(session_id);
          v1::Progress now;
          auto ctx = connection->NewContext();
          ctx->set_deadline(After(connect_timeout_s + 10.0));
          if (stub->GetSession(ctx.get(), get, &now).ok() && now.state() == v1::CALIBRATED) continue;
        }
        if ((st.ok() || Transient(st)) &&
            again(st, st.ok() ? fmt::format("connection lost after packet {}; resuming", acked)
                              : fmt::format("{} (after packet {}); resuming", st.error_message(), acked)))
          continue;
        if (st.ok()) {
          std::cerr << fmt::format("astrocal stream: the server ended the stream after packet {} of {}\n",
                                   acked, total);
          return kExitServerUnreachable;
        }
        return connection->Fail("stream packets to this session", st);
      }
      if (!args.json)
        std::cerr << fmt::format("astrocal stream: {} packets acknowledged ({} epochs, {} samples)\n", acked,
                                 ack.progress().epochs(), ack.progress().samples());
    }
    v1::Calibration cal;
    st = finish(&cal);
    if (!st.ok()) {
      if (Transient(st) && again(st, st.error_message())) continue;
      return connection->Fail("finish this session", st);
    }
    PrintCalibration(cal, args.json);
    return kExitOk;
  }
}

struct GetArgs {
  std::string serial;
  ConnectionOptions connection;
  int version = 0;
  bool json = false;
};

int RunGet(const GetArgs& args) {
  v1::Calibration cal;
  const int code = FetchCalibration("get", args.connection, args.serial, args.version, &cal);
  if (code == kExitOk) PrintCalibration(cal, args.json);
  return code;
}

}  // namespace

void AddStreamCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<StreamArgs>();
  CLI::App* cmd = app.add_subcommand(
      "stream", "Stream a session file to astrocal-server, finish it, print the calibration");
  cmd->add_option("FILE", args->file, "session file (SPEC §12)")->required();
  AddConnectionOptions(cmd, &args->connection);
  cmd->add_flag("--json", args->json, "print the stored calibration as JSON (the keys of solve --json)");
  cmd->add_option("--session-key", args->session_key, "session key (default: serial and a hash of the file)");
  cmd->add_option("--samples-per-packet", args->samples_per_packet, "IMU samples per packet")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000000));
  cmd->add_option("--retries", args->retries,
                  "attempts in a row without progress before giving up (each after a back-off of 0.2 s "
                  "doubling to 5 s, or the server's retry hint)")
      ->capture_default_str()
      ->check(CLI::Range(0, 1000));
  cmd->add_option(
         "--ack-timeout-s", args->ack_timeout_s,
         "a packet not acknowledged within this time: the server is taken for gone and the stream goes "
         "on through the next --server (or the same one, after a back-off)")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 3600.0));
  cmd->add_option("--rate", args->rate, "stream at R× real time (default: as fast as possible)")
      ->check(CLI::Range(0.0, 1e6));
  cmd->callback([args, &exit_code] { exit_code = RunStream(*args); });
}

void AddGetCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<GetArgs>();
  CLI::App* cmd = app.add_subcommand("get", "Fetch a stored calibration by unit serial");
  cmd->add_option("SERIAL", args->serial, "unit serial")->required();
  AddConnectionOptions(cmd, &args->connection);
  cmd->add_option("--version", args->version, "version (default: the latest)");
  cmd->add_flag("--json", args->json, "print the calibration as JSON (the stored document as it is)");
  cmd->callback([args, &exit_code] { exit_code = RunGet(*args); });
}

}  // namespace astrocal::cli
