#include "server_commands.h"

#include <fmt/format.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <iostream>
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
  int retries = 5;
  double rate = 0.0;  // 0: as fast as the server acknowledges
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
  const int attempts = args.retries + 1;

  std::string session_id;
  std::string streaming_to;  // the node of the last channel (several --server addresses: it may change)
  for (int attempt = 0;; ++attempt) {
    // Within half a second the operator is told what the command waits for, unless it is already connected.
    std::string error;
    bool lasting = false;  // a TLS handshake that fails: another attempt fails the same way
    std::shared_ptr<grpc::Channel> channel;
    if (attempt == 0) channel = connection->Connect(std::min(0.5, connect_timeout_s), &error, &lasting);
    if (!channel && !lasting) {
      std::cerr << fmt::format("astrocal stream: connecting to {} (attempt {} of {})\n", server, attempt + 1,
                               attempts);
      channel = connection->Connect(connect_timeout_s, &error, &lasting);
    }
    if (!channel) {
      if (lasting || attempt + 1 >= attempts) {
        std::cerr << "astrocal stream: " << error << "\n";
        return kExitServerUnreachable;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(200 << std::min(attempt, 4)));
      continue;
    }
    if (connection->servers().size() > 1 && connection->current_server() != streaming_to) {
      streaming_to = connection->current_server();
      std::cerr << "astrocal stream: connected to " << streaming_to << "\n";
    }
    auto stub = v1::CalibrationService::NewStub(channel);
    v1::OpenSessionResponse opened;
    grpc::Status st = stub->OpenSession(connection->NewContext().get(), open, &opened);
    if (!st.ok()) {
      if (st.error_code() == grpc::StatusCode::UNAVAILABLE && attempt + 1 < attempts) {
        std::cerr << "astrocal stream: " << st.error_message() << "\n";
        connection->MoveOn();
        std::this_thread::sleep_for(std::chrono::milliseconds(200 << std::min(attempt, 4)));
        continue;
      }
      return connection->Fail("open sessions", st);
    }
    session_id = opened.session_id();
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
    if (opened.state() == v1::CANCELLED || opened.state() == v1::ABANDONED) {
      // ABANDONED is opened again by OpenSession; CANCELLED takes no more data.
      if (opened.state() == v1::CANCELLED) {
        std::cerr << fmt::format(
            "astrocal stream: session {} was cancelled: it takes no more data; stream with "
            "--session-key NEW to start a new session\n",
            session_id);
        return kExitBadInput;
      }
    }
    int64_t acked = opened.last_acknowledged_sequence();
    const int64_t total = acked + static_cast<int64_t>(packets.size());
    if (opened.state() == v1::OPEN && !packets.empty()) {
      const auto ictx = connection->NewContext();
      auto stream = stub->Ingest(ictx.get());
      v1::IngestResponse ack;
      const bool tty = ::isatty(2) != 0;
      const size_t step = std::max<size_t>(1, packets.size() / 10);
      const auto wall_start = std::chrono::steady_clock::now();
      const double t_first = adapter::PacketTime(file->device, packets.front());
      for (size_t i = 0; i < packets.size(); ++i) {
        v1::IngestRequest p = packets[i];
        p.set_session_id(session_id);
        if (args.rate >
            0.0) {  // R× real time: a packet leaves when the session's clock reaches its last datum
          const double due_s = (adapter::PacketTime(file->device, p) - t_first) / args.rate;
          std::this_thread::sleep_until(wall_start +
                                        std::chrono::microseconds(static_cast<int64_t>(due_s * 1e6)));
        }
        if (!stream->Write(p) || !stream->Read(&ack)) break;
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
      if (!st.ok() || acked < total) {
        if ((st.ok() || st.error_code() == grpc::StatusCode::UNAVAILABLE) && attempt + 1 < attempts) {
          std::cerr << fmt::format("astrocal stream: connection lost after packet {}; resuming\n", acked);
          continue;
        }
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
    v1::FinishSessionRequest fin;
    fin.set_session_id(session_id);
    v1::Calibration cal;
    st = stub->FinishSession(connection->NewContext().get(), fin, &cal);
    if (!st.ok()) {
      if (st.error_code() == grpc::StatusCode::UNAVAILABLE && attempt + 1 < attempts) continue;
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
  cmd->add_option("--retries", args->retries, "reconnections before giving up")->capture_default_str();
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
