// astrocal-server end to end (issue 4): a real server process on 127.0.0.1 with free ports and a temporary
// database, stations streamed over gRPC and REST, drops, kills and restarts, bad input, 8 units at once.
#include <arpa/inet.h>
#include <fcntl.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/core/calibration.h"
#include "astrocal/adapter/convert.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "simulated_file.h"
#include "stream_packets.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal {
namespace {

namespace fs = std::filesystem;

fs::path TempDir() {
  static const fs::path dir = [] {
    fs::path d = fs::temp_directory_path() / ("astrocal_server_test_" + std::to_string(::getpid()));
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

// One astrocal-server process; stops itself (SIGTERM, then SIGKILL) when destroyed.
class ServerProcess {
 public:
  explicit ServerProcess(const std::string& db, const std::string& config = "", int grpc_port = 0) {
    int out[2];
    if (pipe(out) != 0) return;
    pid_ = fork();
    if (pid_ == 0) {
      dup2(out[1], 1);
      const int devnull = open("/dev/null", O_WRONLY);
      dup2(devnull, 2);
      close(out[0]);
      std::vector<std::string> args = {ASTROCAL_SERVER,
                                       "--grpc-listen",
                                       "127.0.0.1:" + std::to_string(grpc_port),
                                       "--http-listen",
                                       "127.0.0.1:0",
                                       "--db",
                                       db,
                                       "--log-level",
                                       "warn"};
      if (!config.empty()) args.insert(args.end(), {"--config", config});
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    close(out[1]);
    // The first line names the ports: "astrocal-server: listening grpc=H:P http=H:P db=…".
    std::string line;
    pollfd p{out[0], POLLIN, 0};
    char c;
    while (line.find('\n') == std::string::npos && poll(&p, 1, 20000) > 0 && read(out[0], &c, 1) == 1)
      line += c;
    close(out[0]);
    const size_t g = line.find("grpc="), h = line.find("http=");
    if (g == std::string::npos || h == std::string::npos) return;
    grpc_address_ = line.substr(g + 5, line.find(' ', g) - g - 5);
    const std::string http = line.substr(h + 5, line.find(' ', h) - h - 5);
    http_port_ = std::stoi(http.substr(http.rfind(':') + 1));
  }
  ~ServerProcess() { Stop(SIGTERM); }
  ServerProcess(const ServerProcess&) = delete;
  ServerProcess& operator=(const ServerProcess&) = delete;

  bool ok() const { return !grpc_address_.empty(); }
  const std::string& grpc_address() const { return grpc_address_; }
  int http_port() const { return http_port_; }
  std::unique_ptr<v1::CalibrationService::Stub> Stub() const {
    return v1::CalibrationService::NewStub(
        grpc::CreateChannel(grpc_address_, grpc::InsecureChannelCredentials()));
  }
  // SIGTERM drains and stops; SIGKILL is a crash.
  void Stop(int signal) {
    if (pid_ <= 0) return;
    kill(pid_, signal);
    for (int i = 0; i < 200; ++i) {
      if (waitpid(pid_, nullptr, WNOHANG) == pid_) {
        pid_ = -1;
        return;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }

 private:
  pid_t pid_ = -1;
  std::string grpc_address_;
  int http_port_ = 0;
};

struct Station {
  format::SessionFile file;
  std::vector<v1::IngestRequest> packets;
  Vector3d offline_beta_rad;
};

Station MakeStation(sim::Scenario scenario, uint64_t seed, const std::string& serial,
                    int samples_per_packet = 2000) {
  sim::SimulationOptions o;
  o.scenario = scenario;
  o.seed = seed;
  o.serial = serial;
  auto station = sim::Station::Create(o);
  auto simulated = station->Simulate(cli::BuiltInSky());
  Station s{cli::ToSessionFile(*simulated, o), {}, Vector3d::Zero()};
  s.packets = cli::BuildPackets(s.file, samples_per_packet);
  auto cal = IncrementalCalibration::Create(s.file.device);
  EXPECT_TRUE(ReplaySession(s.file.epochs, s.file.imu, *cal).ok());
  if (auto r = cal->Solve(); r.ok()) s.offline_beta_rad = r->estimate.beta_rad;
  return s;
}

v1::OpenSessionRequest OpenRequest(const Station& s, const std::string& key) {
  v1::OpenSessionRequest r;
  *r.mutable_header() = adapter::ToProto(s.file.device);
  r.set_session_key(key);
  return r;
}

// Streams packets [from, to) on one Ingest stream; returns the stream's status and the last ack.
grpc::Status Send(v1::CalibrationService::Stub& stub, const std::string& id,
                  const std::vector<v1::IngestRequest>& packets, size_t from, size_t to, int64_t* acked) {
  grpc::ClientContext ctx;
  auto stream = stub.Ingest(&ctx);
  v1::IngestResponse ack;
  for (size_t i = from; i < to; ++i) {
    v1::IngestRequest p = packets[i];
    p.set_session_id(id);
    if (!stream->Write(p) || !stream->Read(&ack)) break;
    *acked = ack.acknowledged_sequence();
  }
  stream->WritesDone();
  return stream->Finish();
}

grpc::Status SendOne(v1::CalibrationService::Stub& stub, v1::IngestRequest p, const std::string& id) {
  p.set_session_id(id);
  int64_t acked = 0;
  return Send(stub, id, {p}, 0, 1, &acked);
}

Vector3d BetaRadOf(const std::string& document) {
  const auto j = nlohmann::json::parse(document);
  return Vector3d(j["beta_rad"][0], j["beta_rad"][1], j["beta_rad"][2]);
}

std::string OpenSession(v1::CalibrationService::Stub& stub, const v1::OpenSessionRequest& req,
                        v1::OpenSessionResponse* out = nullptr) {
  grpc::ClientContext ctx;
  v1::OpenSessionResponse r;
  const grpc::Status st = stub.OpenSession(&ctx, req, &r);
  EXPECT_TRUE(st.ok()) << st.error_message();
  if (out) *out = r;
  return r.session_id();
}

grpc::Status Finish(v1::CalibrationService::Stub& stub, const std::string& id, v1::Calibration* cal) {
  grpc::ClientContext ctx;
  v1::FinishSessionRequest req;
  req.set_session_id(id);
  return stub.FinishSession(&ctx, req, cal);
}

v1::Progress GetProgress(v1::CalibrationService::Stub& stub, const std::string& id) {
  grpc::ClientContext ctx;
  v1::GetSessionRequest req;
  req.set_session_id(id);
  v1::Progress p;
  EXPECT_TRUE(stub.GetSession(&ctx, req, &p).ok());
  return p;
}

TEST(Server, StreamedPaperSessionEqualsTheOfflineSolve) {
  ServerProcess server((TempDir() / "grpc.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 1, "UNIT-GRPC");
  auto stub = server.Stub();
  v1::OpenSessionResponse opened;
  const std::string id = OpenSession(*stub, OpenRequest(s, "grpc-1"), &opened);
  EXPECT_TRUE(opened.created());
  int64_t acked = 0;
  ASSERT_TRUE(Send(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  EXPECT_EQ(acked, static_cast<int64_t>(s.packets.size()));
  const v1::Progress p = GetProgress(*stub, id);
  EXPECT_EQ(p.samples(), s.file.sample_count());
  EXPECT_EQ(p.epochs(), 73);
  EXPECT_TRUE(p.condition().holds());
  EXPECT_EQ(p.condition().bundles_size(), 3);
  ASSERT_EQ(p.estimate().beta_deg_size(), 3);                 // the live estimate
  ASSERT_EQ(p.estimate().sigma_beta_total_arcsec_size(), 3);  // with its total σ (SPEC §13)
  for (int i = 0; i < 3; ++i)
    EXPECT_GT(p.estimate().sigma_beta_total_arcsec(i), p.estimate().sigma_beta_arcsec(i));
  v1::Calibration cal;
  const grpc::Status st = Finish(*stub, id, &cal);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(cal.version(), 1);
  EXPECT_LT((BetaRadOf(cal.calibration_json()) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
  {
    // Issue 6: the default estimator, its total covariance, and the paper's estimate stored beside it.
    const auto doc = nlohmann::json::parse(cal.calibration_json());
    EXPECT_EQ(doc["estimator"], "batch");
    EXPECT_EQ(cal.estimator(), "batch");
    EXPECT_EQ(doc["P_beta_total_rad2"].size(), 3u);
    EXPECT_EQ(doc["paper"]["estimator"], "paper");
    EXPECT_EQ(doc["paper"]["P_beta_total_rad2"].size(), 3u);
    EXPECT_EQ(doc["cramer_rao"]["sigma_unknown_systematics_arcsec"].size(), 3u);
  }
  // Fetched by serial, and a second session of the same unit is version 2.
  grpc::ClientContext gctx;
  v1::GetCalibrationRequest get;
  get.set_serial("UNIT-GRPC");
  v1::Calibration fetched;
  ASSERT_TRUE(stub->GetCalibration(&gctx, get, &fetched).ok());
  EXPECT_EQ(fetched.calibration_json(), cal.calibration_json());
  const std::string id2 = OpenSession(*stub, OpenRequest(s, "grpc-2"));
  ASSERT_TRUE(Send(*stub, id2, s.packets, 0, s.packets.size(), &acked).ok());
  v1::Calibration cal2;
  ASSERT_TRUE(Finish(*stub, id2, &cal2).ok());
  EXPECT_EQ(cal2.version(), 2);
  // The document holds SPEC §11's artefacts.
  const auto doc = nlohmann::json::parse(cal.calibration_json());
  EXPECT_EQ(doc["artefacts"]["epochs"].size(), 73u);
  EXPECT_EQ(doc["artefacts"]["increments"].size(), 72u);
  EXPECT_TRUE(doc["artefacts"]["epochs"][0].contains("P_mfa_rad2"));
  EXPECT_TRUE(doc["artefacts"]["increments"][0].contains("E_imu_rad2"));
}

TEST(Server, RestGivesTheSameCalibrationWithTheKeysOfSolveJson) {
  ServerProcess server((TempDir() / "rest.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 2, "UNIT-REST", 20000);
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(30, 0);
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  std::string body;
  ASSERT_TRUE(google::protobuf::util::MessageToJsonString(OpenRequest(s, "rest-1"), &body, options).ok());
  auto res = http.Post("/v1/sessions", body, "application/json");
  ASSERT_TRUE(res);
  ASSERT_EQ(res->status, 200) << res->body;
  const std::string id = nlohmann::json::parse(res->body)["session_id"];
  for (const v1::IngestRequest& p : s.packets) {
    body.clear();
    ASSERT_TRUE(google::protobuf::util::MessageToJsonString(p, &body, options).ok());
    res = http.Post("/v1/sessions/" + id + ":ingest", body, "application/json");
    ASSERT_TRUE(res);
    ASSERT_EQ(res->status, 200) << res->body;
    EXPECT_EQ(nlohmann::json::parse(res->body)["acknowledged_sequence"].get<std::string>(),
              std::to_string(p.sequence()));
  }
  res = http.Post("/v1/sessions/" + id + ":finish", "", "application/json");
  ASSERT_TRUE(res);
  ASSERT_EQ(res->status, 200) << res->body;
  EXPECT_LT((BetaRadOf(res->body) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
  const auto doc = nlohmann::json::parse(http.Get("/v1/calibrations/UNIT-REST")->body);
  for (const char* key : {"serial", "version", "created_utc", "estimator", "beta_deg", "sigma_beta_arcsec",
                          "P_beta_rad2", "P_clb_rad2", "condition", "increments", "summary"})
    EXPECT_TRUE(doc.contains(key)) << key;
  EXPECT_EQ(doc["P_beta_rad2"].size(), 3u);
  EXPECT_TRUE(doc["condition"]["holds"].get<bool>());
  EXPECT_EQ(http.Get("/v1/calibrations/UNIT-REST/versions/1")->body,
            http.Get("/v1/calibrations/UNIT-REST")->body);
  EXPECT_EQ(http.Get("/v1/calibrations/UNIT-REST/versions/7")->status, 404);
  EXPECT_EQ(http.Get("/v1/calibrations/UNIT-REST/versions/99999999999999999999")->status, 400);
  EXPECT_EQ(http.Get("/v1/calibrations/NOBODY")->status, 404);
  const auto session = nlohmann::json::parse(http.Get("/v1/sessions/" + id)->body);
  EXPECT_EQ(session["state"], "CALIBRATED");
  EXPECT_EQ(http.Get("/v1/sessions/s-unknown")->status, 404);
  EXPECT_EQ(http.Get("/healthz")->status, 200);
  const std::string metrics = http.Get("/metrics")->body;
  EXPECT_NE(metrics.find("astrocal_samples_ingested_total " + std::to_string(s.file.sample_count())),
            std::string::npos);
  EXPECT_NE(metrics.find("astrocal_ack_latency_seconds_count"), std::string::npos);
  // Bad JSON is a 400 that says what is wrong.
  res = http.Post("/v1/sessions", "{\"header\": 5}", "application/json");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400);
  EXPECT_NE(res->body.find("INVALID_ARGUMENT"), std::string::npos);
}

TEST(Server, ADroppedStreamResumesFromTheLastAck) {
  ServerProcess server((TempDir() / "resume.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 3, "UNIT-RESUME");
  auto stub = server.Stub();
  const v1::OpenSessionRequest open = OpenRequest(s, "resume-1");
  const std::string id = OpenSession(*stub, open);
  int64_t acked = 0;
  ASSERT_TRUE(Send(*stub, id, s.packets, 0, 100, &acked).ok());
  ASSERT_EQ(acked, 100);
  // The station reconnects: same key, same session, resume after 100; repeats of 99 and 100 change nothing.
  v1::OpenSessionResponse again;
  EXPECT_EQ(OpenSession(*stub, open, &again), id);
  EXPECT_FALSE(again.created());
  EXPECT_EQ(again.last_acknowledged_sequence(), 100);
  const v1::Progress before = GetProgress(*stub, id);
  ASSERT_TRUE(Send(*stub, id, s.packets, 98, 100, &acked).ok());
  EXPECT_EQ(acked, 100);
  EXPECT_EQ(GetProgress(*stub, id).samples(), before.samples());
  ASSERT_TRUE(Send(*stub, id, s.packets, 100, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  EXPECT_LT((BetaRadOf(cal.calibration_json()) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
  // A retried finish answers with the same calibration.
  v1::Calibration retried;
  ASSERT_TRUE(Finish(*stub, id, &retried).ok());
  EXPECT_EQ(retried.version(), cal.version());
}

TEST(Server, AKilledServerRestartsWithoutLosingAcknowledgedData) {
  const std::string db = (TempDir() / "kill.db").string();
  const Station s = MakeStation(sim::Scenario::kPaper, 4, "UNIT-KILL");
  std::string id;
  int64_t acked = 0, samples_acked = 0;
  {
    ServerProcess server(db);
    ASSERT_TRUE(server.ok());
    auto stub = server.Stub();
    id = OpenSession(*stub, OpenRequest(s, "kill-1"));
    ASSERT_TRUE(Send(*stub, id, s.packets, 0, 120, &acked).ok());
    samples_acked = GetProgress(*stub, id).samples();
    server.Stop(SIGKILL);  // no chance to flush anything
  }
  ServerProcess server(db);
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  v1::OpenSessionResponse reopened;
  EXPECT_EQ(OpenSession(*stub, OpenRequest(s, "kill-1"), &reopened), id);
  EXPECT_EQ(reopened.last_acknowledged_sequence(), acked);
  EXPECT_EQ(GetProgress(*stub, id).samples(), samples_acked);
  ASSERT_TRUE(Send(*stub, id, s.packets, static_cast<size_t>(acked), s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  EXPECT_LT((BetaRadOf(cal.calibration_json()) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(Server, SingleAxisSessionIsRefusedAndNothingIsStored) {
  ServerProcess server((TempDir() / "single.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kSingleAxis, 5, "UNIT-SINGLE");
  auto stub = server.Stub();
  const std::string id = OpenSession(*stub, OpenRequest(s, "single-1"));
  int64_t acked = 0;
  ASSERT_TRUE(Send(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  EXPECT_FALSE(GetProgress(*stub, id).condition().holds());
  EXPECT_NE(GetProgress(*stub, id).condition().advice().find("missing axis"), std::string::npos);
  v1::Calibration cal;
  const grpc::Status st = Finish(*stub, id, &cal);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(st.error_message().find("missing axis"), std::string::npos) << st.error_message();
  grpc::ClientContext ctx;
  v1::ListCalibrationsRequest list;
  list.set_serial("UNIT-SINGLE");
  v1::ListCalibrationsResponse none;
  ASSERT_TRUE(stub->ListCalibrations(&ctx, list, &none).ok());
  EXPECT_EQ(none.calibrations_size(), 0);
  EXPECT_EQ(GetProgress(*stub, id).state(), v1::OPEN);  // more data may still come
}

TEST(Server, TheConfiguredEstimatorGivesTheStoredCalibration) {
  const std::string config = (TempDir() / "weighted.json").string();
  std::ofstream(config) << R"({"estimator": "weighted"})";
  ServerProcess server((TempDir() / "weighted.db").string(), config);
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 3, "UNIT-WLS");
  auto stub = server.Stub();
  const std::string id = OpenSession(*stub, OpenRequest(s, "wls-1"));
  int64_t acked = 0;
  ASSERT_TRUE(Send(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  EXPECT_EQ(cal.estimator(), "weighted");
  EXPECT_EQ(nlohmann::json::parse(cal.calibration_json())["paper"]["estimator"], "paper");
  // An estimator the server does not know stops it at start, with the key named.
  const std::string bad = (TempDir() / "magic.json").string();
  std::ofstream(bad) << R"({"estimator": "magic"})";
  ServerProcess refused((TempDir() / "magic.db").string(), bad);
  EXPECT_FALSE(refused.ok());
}

TEST(Server, BadInputGetsItsStatusAndLeavesStorageAsItWas) {
  const std::string config = (TempDir() / "small.json").string();
  std::ofstream(config) << R"({"limits": {"max_message_bytes": 1000000, "max_samples_per_packet": 5000}})";
  ServerProcess server((TempDir() / "bad.db").string(), config);
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 6, "UNIT-BAD");
  auto stub = server.Stub();
  const std::string id = OpenSession(*stub, OpenRequest(s, "bad-1"));
  // Up to the packet before the second epoch's.
  size_t j = 1;
  while (s.packets[j].epochs_size() == 0) ++j;
  int64_t acked = 0;
  ASSERT_TRUE(Send(*stub, id, s.packets, 0, j, &acked).ok());
  const v1::Progress before = GetProgress(*stub, id);
  const v1::IngestRequest good = s.packets[j];
  ASSERT_GT(good.imu().rho_rad_size(), 30);
  struct Case {
    const char* what;
    std::function<void(v1::IngestRequest&)> spoil;
    grpc::StatusCode code;
    const char* fragment;
  };
  const std::vector<Case> cases = {
      {"NaN sample", [](v1::IngestRequest& p) { p.mutable_imu()->set_rho_rad(7, std::nan("")); },
       grpc::StatusCode::INVALID_ARGUMENT, "not finite"},
      {"non-unit b", [](v1::IngestRequest& p) { p.mutable_epochs(0)->mutable_stars(2)->set_b(2, 0.5); },
       grpc::StatusCode::INVALID_ARGUMENT, "star 2: \"b\" is not a unit vector"},
      {"unknown camera", [](v1::IngestRequest& p) { p.mutable_epochs(0)->mutable_stars(1)->set_camera(9); },
       grpc::StatusCode::INVALID_ARGUMENT, "stars[1].camera: 9 is not a camera"},
      {"epoch time back", [](v1::IngestRequest& p) { p.mutable_epochs(0)->set_t_s(0.1); },
       grpc::StatusCode::INVALID_ARGUMENT, "epochs[0]"},
      {"indices back", [&](v1::IngestRequest& p) { p.mutable_imu()->set_first_k(p.imu().first_k() - 5); },
       grpc::StatusCode::INVALID_ARGUMENT, "go back"},
      {"gap in interval", [&](v1::IngestRequest& p) { p.mutable_imu()->set_first_k(p.imu().first_k() + 10); },
       grpc::StatusCode::INVALID_ARGUMENT, "missing inside an epoch interval"},
      {"sequence gap", [](v1::IngestRequest& p) { p.set_sequence(p.sequence() + 1); },
       grpc::StatusCode::FAILED_PRECONDITION, "next"},
      {"too many samples",
       [](v1::IngestRequest& p) {
         for (int i = 0; i < 3 * 5001; ++i) p.mutable_imu()->add_rho_rad(0.0);
       },
       grpc::StatusCode::RESOURCE_EXHAUSTED, "limit"},
      {"oversize message",
       [](v1::IngestRequest& p) {
         for (int i = 0; i < 3 * 60000; ++i) p.mutable_imu()->add_rho_rad(0.0);
       },
       grpc::StatusCode::RESOURCE_EXHAUSTED, ""},
  };
  for (const Case& c : cases) {
    v1::IngestRequest bad = good;
    c.spoil(bad);
    const grpc::Status st = SendOne(*stub, bad, id);
    EXPECT_EQ(st.error_code(), c.code) << c.what << ": " << st.error_message();
    EXPECT_NE(st.error_message().find(c.fragment), std::string::npos) << c.what << ": " << st.error_message();
    const v1::Progress now = GetProgress(*stub, id);
    EXPECT_EQ(now.last_acknowledged_sequence(), before.last_acknowledged_sequence()) << c.what;
    EXPECT_EQ(now.samples(), before.samples()) << c.what;
    EXPECT_EQ(now.epochs(), before.epochs()) << c.what;
  }
  // An unknown session.
  EXPECT_EQ(SendOne(*stub, good, "s-nobody").error_code(), grpc::StatusCode::NOT_FOUND);
  // The good packet still goes in, and the session calibrates as if nothing had happened.
  ASSERT_TRUE(Send(*stub, id, s.packets, j, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  EXPECT_LT((BetaRadOf(cal.calibration_json()) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-12);
  // A finished session takes no more data; a key reused with another header is refused.
  v1::IngestRequest more = s.packets.back();
  more.set_sequence(static_cast<int64_t>(s.packets.size()) + 1);
  EXPECT_EQ(SendOne(*stub, more, id).error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  v1::OpenSessionRequest other = OpenRequest(s, "bad-1");
  other.mutable_header()->set_serial("UNIT-OTHER");
  grpc::ClientContext ctx;
  v1::OpenSessionResponse r;
  EXPECT_EQ(stub->OpenSession(&ctx, other, &r).error_code(), grpc::StatusCode::ALREADY_EXISTS);
  // A header that makes no sense.
  v1::OpenSessionRequest absurd = OpenRequest(s, "bad-2");
  absurd.mutable_header()->mutable_imu()->set_period_s(-1);
  grpc::ClientContext ctx2;
  const grpc::Status st = stub->OpenSession(&ctx2, absurd, &r);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(st.error_message().find("imu.period_s"), std::string::npos);
}

TEST(Server, WatchersSeeTheProgressLiveUntilTheSessionEnds) {
  ServerProcess server((TempDir() / "watch.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 8, "UNIT-WATCH");
  auto stub = server.Stub();
  const std::string id = OpenSession(*stub, OpenRequest(s, "watch-1"));
  struct Seen {
    int events = 0;
    bool saw_not_holding = false, saw_holding = false;
    std::string last_state;
  };
  std::vector<Seen> seen(2);
  std::vector<std::thread> watchers;
  for (int w = 0; w < 2; ++w) {
    watchers.emplace_back([&, w] {
      auto wstub = server.Stub();
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
      v1::WatchSessionRequest req;
      req.set_session_id(id);
      auto reader = wstub->WatchSession(&ctx, req);
      v1::Progress p;
      while (reader->Read(&p)) {
        Seen& me = seen[static_cast<size_t>(w)];
        ++me.events;
        (p.condition().holds() ? me.saw_holding : me.saw_not_holding) = true;
        me.last_state = v1::SessionState_Name(p.state());
      }
      reader->Finish();
    });
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  int64_t acked = 0;
  // Slowly enough that the watchers see the condition change.
  for (size_t i = 0; i < s.packets.size(); i += 16) {
    ASSERT_TRUE(Send(*stub, id, s.packets, i, std::min(s.packets.size(), i + 16), &acked).ok());
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  for (auto& t : watchers) t.join();
  for (const Seen& me : seen) {
    EXPECT_GE(me.events, 3);
    EXPECT_TRUE(me.saw_not_holding);
    EXPECT_TRUE(me.saw_holding);
    EXPECT_EQ(me.last_state, "CALIBRATED");  // the watch ends with the session
  }
}

int RunCli(const std::string& args, std::string* out, const std::string& prefix = "") {
  static std::atomic<int> calls{0};
  const std::string path = (TempDir() / ("cli" + std::to_string(calls++) + ".out")).string();
  const int status = std::system(
      (prefix + std::string(ASTROCAL_CLI) + " " + args + " >" + path + " 2>&1 </dev/null").c_str());
  std::ifstream in(path);
  *out = std::string(std::istreambuf_iterator<char>(in), {});
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

TEST(Server, TheCommandLineStreamsAndFetchesWithItsExitCodes) {
  ServerProcess server((TempDir() / "cli.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 9, "UNIT-CLI");
  const std::string file = (TempDir() / "cli.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --json", &out), 0) << out;
  const auto doc = nlohmann::json::parse(out.substr(out.find('{')));
  // Through a file the inputs pass decimal text (SPEC §12's deg and arcsec): the batch then converges to
  // the same β within its parameter tolerance (a few 1e-12 rad), not bit for bit.
  EXPECT_LT((BetaRadOf(out) - s.offline_beta_rad).cwiseAbs().maxCoeff(), 1e-10);
  EXPECT_EQ(doc["version"], 1);
  // Streaming the same file again is the same session (same key): it answers with the stored calibration.
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address() + " --json", &out), 0) << out;
  EXPECT_EQ(nlohmann::json::parse(out.substr(out.find('{')))["version"], 1);
  ASSERT_EQ(RunCli("get UNIT-CLI --server " + server.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-CLI version 1"), std::string::npos) << out;
  EXPECT_NE(out.find("σ total (SPEC §13)"), std::string::npos) << out;
  EXPECT_NE(out.find("paper's estimate"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get UNIT-NONE --server " + server.grpc_address(), &out), 3);
  const Station single = MakeStation(sim::Scenario::kSingleAxis, 9, "UNIT-CLI-1AX");
  const std::string single_file = (TempDir() / "single.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(single.file, single_file).ok());
  EXPECT_EQ(RunCli("stream " + single_file + " --server " + server.grpc_address(), &out), 2);
  EXPECT_NE(out.find("missing axis"), std::string::npos) << out;
  ASSERT_EQ(RunCli("list UNIT-CLI --server " + server.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-CLI version   1"), std::string::npos) << out;
  EXPECT_EQ(RunCli("list UNIT-NONE --server " + server.grpc_address(), &out), 3);
  ASSERT_EQ(RunCli("list --server " + server.grpc_address(), &out), 0) << out;
  EXPECT_NE(out.find("UNIT-CLI"), std::string::npos) << out;
  EXPECT_EQ(RunCli("get UNIT-CLI --server 127.0.0.1:1 --connect-timeout-s 0.5", &out), 4);
  EXPECT_EQ(RunCli("stream " + file + " --server 127.0.0.1:1 --retries 0 --connect-timeout-s 0.5", &out), 4);
}

TEST(Server, WatchCommandPrintsOneLinePerEventWhenPiped) {
  ServerProcess server((TempDir() / "watchcli.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 12, "UNIT-WATCHCLI");
  const std::string file = (TempDir() / "watchcli.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  // Open the session as `astrocal stream` will (same header from the file, same key), so the watcher finds
  // it.
  auto from_file = format::ReadSessionFile(file);
  ASSERT_TRUE(from_file.ok());
  Station read_back{*from_file, {}, Vector3d::Zero()};
  auto stub = server.Stub();
  OpenSession(*stub, OpenRequest(read_back, cli::DefaultSessionKey(*from_file)));
  std::string watched;
  // Bounded: the watch ends with the session, or after 60 s whatever happens.
  std::thread watcher([&] {
    RunCli("watch --serial UNIT-WATCHCLI --server " + server.grpc_address(), &watched, "timeout 60 ");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  std::string out;
  const int streamed = RunCli("stream " + file + " --server " + server.grpc_address() + " --rate 2000", &out);
  watcher.join();
  ASSERT_EQ(streamed, 0) << out;
  EXPECT_NE(watched.find("holds=no"), std::string::npos) << watched.substr(0, 2000);
  EXPECT_NE(watched.find("holds=yes"), std::string::npos);
  EXPECT_NE(watched.find("state=CALIBRATED"), std::string::npos);
  EXPECT_NE(watched.find("beta_deg=["), std::string::npos);
  EXPECT_GT(std::count(watched.begin(), watched.end(), '\n'), 5);
}

TEST(Server, ThePythonStationExampleStreamsASession) {
  // client/examples/station.py with Debian's python3-grpcio and python3-protobuf (installed by
  // install-deps.sh).
  ServerProcess server((TempDir() / "python.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 13, "UNIT-PY");
  const std::string file = (TempDir() / "python.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  // The offline solve of the file as written (the file's deg/arcsec are what the script reads).
  auto written = format::ReadSessionFile(file);
  ASSERT_TRUE(written.ok());
  auto cal = IncrementalCalibration::Create(written->device);
  ASSERT_TRUE(ReplaySession(written->epochs, written->imu, *cal).ok());
  const auto offline = cal->Solve();
  ASSERT_TRUE(offline.ok());
  const std::string out_path = (TempDir() / "python.out").string();
  const std::string cmd = std::string("/usr/bin/python3 ") + ASTROCAL_SOURCE_DIR +
                          "/client/examples/station.py --stubs " + ASTROCAL_PY_STUBS + " --server " +
                          server.grpc_address() + " " + file + " >" + out_path + " 2>&1 </dev/null";
  const int status = std::system(cmd.c_str());
  std::ifstream in(out_path);
  const std::string out((std::istreambuf_iterator<char>(in)), {});
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << out;
  const std::string json = out.substr(out.find('{'));
  EXPECT_LT((BetaRadOf(json) - offline->estimate.beta_rad).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(Server, TheReportHasThePapersFiguresAndRendersInChromium) {
  ServerProcess server((TempDir() / "report.db").string());
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 14, "UNIT-REPORT");
  const std::string file = (TempDir() / "report.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address(), &out), 0) << out;
  const std::string html = (TempDir() / "report.html").string();
  ASSERT_EQ(RunCli("report UNIT-REPORT --server " + server.grpc_address() + " -o " + html, &out), 0) << out;
  const std::string offline_html = (TempDir() / "report_offline.html").string();
  ASSERT_EQ(RunCli("report " + file + " -o " + offline_html, &out), 0) << out;
  std::ifstream in(html);
  const std::string page((std::istreambuf_iterator<char>(in)), {});
  // Self-contained: nothing loaded from elsewhere.
  EXPECT_EQ(page.find("src="), std::string::npos);
  EXPECT_EQ(page.find("href="), std::string::npos);
  // The four figures of the paper (Fig. 3 as one figure per axis), each with data drawn.
  for (const char* id : {"fig1b", "fig2a", "fig2b", "fig3x", "fig3y", "fig3z"}) {
    const size_t at = page.find(std::string("<svg id=\"") + id + "\"");
    ASSERT_NE(at, std::string::npos) << id;
    const std::string figure = page.substr(at, page.find("</svg>", at) - at);
    size_t data = 0;
    for (size_t p = figure.find("class=\"datum\""); p != std::string::npos;
         p = figure.find("class=\"datum\"", p + 1))
      ++data;
    EXPECT_GE(data, std::string(id) == "fig3x" || std::string(id) == "fig3y" || std::string(id) == "fig3z"
                        ? 1u
                        : 50u)
        << id;
  }
  EXPECT_NE(page.find("UNIT-REPORT"), std::string::npos);
  // Headless Chromium renders it (Debian's chromium, installed by deploy/install-deps.sh).
  if (access("/usr/bin/chromium", X_OK) != 0)
    GTEST_SKIP() << "chromium is not installed: run deploy/install-deps.sh";
  const std::string png = (TempDir() / "report.png").string();
  const std::string cmd =
      "timeout 120 /usr/bin/chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run "
      "--disable-background-networking --disable-component-update --disable-sync --user-data-dir=" +
      (TempDir() / "chromium").string() + " --window-size=900,2600 --screenshot=" + png + " file://" + html +
      " >/dev/null 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  ASSERT_TRUE(fs::exists(png));
  EXPECT_GT(fs::file_size(png), 50000u);  // a blank page of that size is a few kB
  const std::string dom = (TempDir() / "dom.html").string();
  const std::string dump =
      "timeout 120 /usr/bin/chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run "
      "--disable-background-networking --disable-component-update --disable-sync --user-data-dir=" +
      (TempDir() / "chromium2").string() + " --dump-dom file://" + html + " >" + dom + " 2>/dev/null";
  ASSERT_EQ(std::system(dump.c_str()), 0);
  std::ifstream din(dom);
  const std::string rendered((std::istreambuf_iterator<char>(din)), {});
  for (const char* id : {"fig1b", "fig2a", "fig2b", "fig3x"})
    EXPECT_NE(rendered.find(std::string("id=\"") + id + "\""), std::string::npos) << id;
}

TEST(Server, ProgressSaysWhyAnEpochWasDropped) {
  ServerProcess server((TempDir() / "dropped.db").string());
  ASSERT_TRUE(server.ok());
  Station s = MakeStation(sim::Scenario::kPaper, 15, "UNIT-DROP");
  s.file.epochs[3].stars.resize(1);
  s.packets = cli::BuildPackets(s.file, 2000);
  auto stub = server.Stub();
  const std::string id = OpenSession(*stub, OpenRequest(s, "drop-1"));
  int64_t acked = 0;
  ASSERT_TRUE(Send(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  const v1::Progress p = GetProgress(*stub, id);
  EXPECT_EQ(p.epochs_dropped(), 1);
  ASSERT_EQ(p.rejected_size(), 1);
  EXPECT_NE(p.rejected(0).find("epoch 4 dropped: only 1 star"), std::string::npos) << p.rejected(0);
}

TEST(Server, StreamReconnectsAndResumesWhenTheServerRestarts) {
  // A free port, fixed for both server lives.
  int port = 0;
  {
    const int fd = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT_EQ(bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
    socklen_t len = sizeof addr;
    getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
    port = ntohs(addr.sin_port);
    close(fd);
  }
  const std::string db = (TempDir() / "reconnect.db").string();
  const Station s = MakeStation(sim::Scenario::kPaper, 16, "UNIT-RECONNECT");
  const std::string file = (TempDir() / "reconnect.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  auto written = format::ReadSessionFile(file);
  ASSERT_TRUE(written.ok());
  auto cal = IncrementalCalibration::Create(written->device);
  ASSERT_TRUE(ReplaySession(written->epochs, written->imu, *cal).ok());
  const Vector3d offline = cal->Solve()->estimate.beta_rad;
  auto first = std::make_unique<ServerProcess>(db, "", port);
  ASSERT_TRUE(first->ok());
  std::string out;
  int code = -1;
  // 36 minutes at 600× real time: ≈ 3.6 s of streaming; the server dies after 1 s and is back 1 s later.
  std::thread station([&] {
    code = RunCli("stream " + file + " --server 127.0.0.1:" + std::to_string(port) + " --rate 600 --json",
                  &out, "timeout 90 ");
  });
  std::this_thread::sleep_for(std::chrono::seconds(1));
  first->Stop(SIGKILL);
  std::this_thread::sleep_for(std::chrono::seconds(1));
  ServerProcess second(db, "", port);
  station.join();
  ASSERT_TRUE(second.ok());
  ASSERT_EQ(code, 0) << out;
  EXPECT_NE(out.find("resuming"), std::string::npos) << out.substr(0, 1000);
  EXPECT_LT((BetaRadOf(out.substr(out.find('{'))) - offline).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(Server, EightUnitsAtOnce) {
  ServerProcess server((TempDir() / "eight.db").string());
  ASSERT_TRUE(server.ok());
  std::vector<Station> stations;
  for (int u = 0; u < 8; ++u)
    stations.push_back(
        MakeStation(sim::Scenario::kPaper, 100 + static_cast<uint64_t>(u), "UNIT-" + std::to_string(u)));
  std::vector<Vector3d> stored(8, Vector3d::Constant(1e9));
  std::vector<std::thread> threads;
  for (int u = 0; u < 8; ++u) {
    threads.emplace_back([&, u] {
      auto stub = server.Stub();
      const Station& s = stations[static_cast<size_t>(u)];
      const std::string id = OpenSession(*stub, OpenRequest(s, "eight-" + std::to_string(u)));
      int64_t acked = 0;
      if (!Send(*stub, id, s.packets, 0, s.packets.size(), &acked).ok()) return;
      v1::Calibration cal;
      if (Finish(*stub, id, &cal).ok()) stored[static_cast<size_t>(u)] = BetaRadOf(cal.calibration_json());
    });
  }
  for (auto& t : threads) t.join();
  for (int u = 0; u < 8; ++u)
    EXPECT_LT((stored[static_cast<size_t>(u)] - stations[static_cast<size_t>(u)].offline_beta_rad)
                  .cwiseAbs()
                  .maxCoeff(),
              1e-12)
        << "unit " << u;
}

}  // namespace
}  // namespace astrocal
