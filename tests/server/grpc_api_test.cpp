// The gRPC API end to end (issue 4): a streamed session equals the offline solve, the condition refused,
// the configured estimator, bad input, watchers, why an epoch was dropped, eight units at once.
#include <arpa/inet.h>
#include <fcntl.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "astrocal/core/calibration.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "google/rpc/error_details.pb.h"
#include "google/rpc/status.pb.h"
#include "sanitizer.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;

TEST(GrpcApi, StreamedPaperSessionEqualsTheOfflineSolve) {
  ServerProcess server({.db = (TestTempDir() / "grpc.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 1, "UNIT-GRPC");
  auto stub = server.Stub();
  v1::OpenSessionResponse opened;
  const std::string id = OpenId(*stub, OpenRequest(s, "grpc-1"), &opened);
  EXPECT_TRUE(opened.created());
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  EXPECT_EQ(acked, static_cast<int64_t>(s.packets.size()));
  const v1::Progress p = GetProgressWithLiveEstimate(*stub, id);
  EXPECT_EQ(p.samples(), s.file.sample_count());
  EXPECT_EQ(p.epochs(), 73);
  EXPECT_TRUE(p.condition().holds());
  EXPECT_EQ(p.condition().bundles_size(), 3);
  ASSERT_EQ(p.estimate().beta_deg_size(), 3);                 // the live estimate
  ASSERT_EQ(p.estimate().sigma_beta_total_arcsec_size(), 3);  // with its total σ (SPEC §13)
  // The configured estimator's (batch co-estimates constants: its own σ may be its total already), and the
  // paper's beside it, whose total adds the systematics of SPEC §13.
  ASSERT_EQ(p.paper_estimate().sigma_beta_total_arcsec_size(), 3);
  for (int i = 0; i < 3; ++i) {
    EXPECT_GE(p.estimate().sigma_beta_total_arcsec(i), p.estimate().sigma_beta_arcsec(i));
    EXPECT_GT(p.paper_estimate().sigma_beta_total_arcsec(i), p.paper_estimate().sigma_beta_arcsec(i));
  }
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
  const std::string id2 = OpenId(*stub, OpenRequest(s, "grpc-2"));
  ASSERT_TRUE(SendPackets(*stub, id2, s.packets, 0, s.packets.size(), &acked).ok());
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

TEST(GrpcApi, SingleAxisSessionIsRefusedAndNothingIsStored) {
  ServerProcess server({.db = (TestTempDir() / "single.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kSingleAxis, 5, "UNIT-SINGLE");
  auto stub = server.Stub();
  const std::string id = OpenId(*stub, OpenRequest(s, "single-1"));
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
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

TEST(GrpcApi, TheConfiguredEstimatorGivesTheStoredCalibration) {
  const std::string config = (TestTempDir() / "weighted.json").string();
  std::ofstream(config) << R"({"estimator": "weighted"})";
  ServerProcess server({.db = (TestTempDir() / "weighted.db").string(), .config = config});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kShort, 3, "UNIT-WLS");
  auto stub = server.Stub();
  const std::string id = OpenId(*stub, OpenRequest(s, "wls-1"));
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, id, &cal).ok());
  EXPECT_EQ(cal.estimator(), "weighted");
  EXPECT_EQ(nlohmann::json::parse(cal.calibration_json())["paper"]["estimator"], "paper");
  // An estimator the server does not know stops it at start, with the key named.
  const std::string bad = (TestTempDir() / "magic.json").string();
  std::ofstream(bad) << R"({"estimator": "magic"})";
  ServerProcess refused({.db = (TestTempDir() / "magic.db").string(), .config = bad});
  EXPECT_FALSE(refused.ok());
}

TEST(GrpcApi, BadInputGetsItsStatusAndLeavesStorageAsItWas) {
  const std::string config = (TestTempDir() / "small.json").string();
  std::ofstream(config) << R"({"limits": {"max_message_bytes": 1000000, "max_samples_per_packet": 5000}})";
  ServerProcess server({.db = (TestTempDir() / "bad.db").string(), .config = config});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 6, "UNIT-BAD");
  auto stub = server.Stub();
  const std::string id = OpenId(*stub, OpenRequest(s, "bad-1"));
  // Up to the packet before the second epoch's.
  size_t j = 1;
  while (s.packets[j].epochs_size() == 0) ++j;
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, j, &acked).ok());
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
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, j, s.packets.size(), &acked).ok());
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

TEST(GrpcApi, WatchersSeeTheProgressLiveUntilTheSessionEnds) {
  ServerProcess server({.db = (TestTempDir() / "watch.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 8, "UNIT-WATCH");
  auto stub = server.Stub();
  const std::string id = OpenId(*stub, OpenRequest(s, "watch-1"));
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
    ASSERT_TRUE(SendPackets(*stub, id, s.packets, i, std::min(s.packets.size(), i + 16), &acked).ok());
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

TEST(GrpcApi, ProgressSaysWhyAnEpochWasDropped) {
  ServerProcess server({.db = (TestTempDir() / "dropped.db").string()});
  ASSERT_TRUE(server.ok());
  Station s = MakeStation(sim::Scenario::kPaper, 15, "UNIT-DROP");
  s.file.epochs[3].stars.resize(1);
  s.packets = adapter::BuildPackets(s.file.device, s.file.epochs, s.file.imu, 2000);
  auto stub = server.Stub();
  const std::string id = OpenId(*stub, OpenRequest(s, "drop-1"));
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, id, s.packets, 0, s.packets.size(), &acked).ok());
  const v1::Progress p = GetProgress(*stub, id);
  EXPECT_EQ(p.epochs_dropped(), 1);
  ASSERT_EQ(p.rejected_size(), 1);
  EXPECT_NE(p.rejected(0).find("epoch 4 dropped: only 1 star"), std::string::npos) << p.rejected(0);
}

TEST(GrpcApi, EightUnitsAtOnce) {
  ServerProcess server({.db = (TestTempDir() / "eight.db").string()});
  ASSERT_TRUE(server.ok());
  // Eight paper sessions at once; under AddressSanitizer (ten times slower) the 10-minute short schedule,
  // which tests the same concurrency in a CI's time.
  const sim::Scenario scenario = FullOrUnderSanitizer(sim::Scenario::kPaper, sim::Scenario::kShort);
  std::vector<Station> stations;
  for (int u = 0; u < 8; ++u)
    stations.push_back(MakeStation(scenario, 100 + static_cast<uint64_t>(u), "UNIT-" + std::to_string(u)));
  std::vector<Vector3d> stored(8, Vector3d::Constant(1e9));
  std::vector<std::thread> threads;
  for (int u = 0; u < 8; ++u) {
    threads.emplace_back([&, u] {
      auto stub = server.Stub();
      const Station& s = stations[static_cast<size_t>(u)];
      const std::string id = OpenId(*stub, OpenRequest(s, "eight-" + std::to_string(u)));
      int64_t acked = 0;
      if (!SendPackets(*stub, id, s.packets, 0, s.packets.size(), &acked).ok()) return;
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

// The field a station got wrong, over gRPC too (issue 26, item 5): a packet's or a header's fault is a
// google.rpc.BadRequest field violation with its path into the request, the same over REST.
std::string ViolatedField(const std::string& details) {
  google::rpc::Status status;
  if (!status.ParseFromString(details)) return "(no details)";
  for (const auto& any : status.details()) {
    google::rpc::BadRequest bad;
    if (any.UnpackTo(&bad) && bad.field_violations_size() == 1) return bad.field_violations(0).field();
  }
  return "(no BadRequest)";
}

TEST(GrpcApi, AFieldsFaultNamesTheFieldInABadRequestOverBothTransports) {
  ServerProcess server({.db = (TestTempDir() / "fields.db").string()});
  ASSERT_TRUE(server.ok());
  auto stub = server.Stub();
  const Station s = MakeStation(sim::Scenario::kPaper, 5, "UNIT-FIELDS");
  v1::OpenSessionRequest no_site = OpenRequest(s, "fields-0");
  no_site.mutable_header()->clear_site();
  {
    grpc::ClientContext ctx;
    v1::OpenSessionResponse r;
    const grpc::Status st = stub->OpenSession(&ctx, no_site, &r);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_EQ(ViolatedField(st.error_details()), "header.site") << st.error_message();
  }
  const std::string id = OpenId(*stub, OpenRequest(s, "fields-1"));
  ASSERT_GT(s.packets.size(), 1u);
  // The first packet with an epoch (the first ones may hold samples only), sent first: its sequence is 1.
  auto with_epoch = std::find_if(s.packets.begin(), s.packets.end(),
                                 [](const v1::IngestRequest& p) { return p.epochs_size() > 0; });
  ASSERT_NE(with_epoch, s.packets.end());
  v1::IngestRequest bad = *with_epoch;
  bad.set_sequence(1);
  ASSERT_GT(bad.epochs(0).stars_size(), 1);
  bad.mutable_epochs(0)->mutable_stars(1)->mutable_b()->RemoveLast();  // 2 numbers for a unit vector
  const grpc::Status st = SendOne(*stub, bad, id);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(ViolatedField(st.error_details()), "epochs[0].stars[1].b") << st.error_message();
  v1::IngestRequest odd = s.packets.front();
  odd.mutable_imu()->add_rho_rad(0.0);  // not 3 numbers a sample
  EXPECT_EQ(ViolatedField(SendOne(*stub, odd, id).error_details()), "imu.rho_rad");
  // The same packet over REST: the same field in the body's details.
  httplib::Client http("127.0.0.1", server.http_port());
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  bad.set_session_id(id);
  std::string body;
  ASSERT_TRUE(google::protobuf::util::MessageToJsonString(bad, &body, options).ok());
  auto res = http.Post("/v1/sessions/" + id + ":ingest", body, "application/json");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 400) << res->body;
  const auto error = nlohmann::json::parse(res->body)["error"];
  bool named = false;
  for (const auto& d : error["details"])
    if (d["@type"] == "type.googleapis.com/google.rpc.BadRequest")
      named = d["fieldViolations"][0]["field"] == "epochs[0].stars[1].b";
  EXPECT_TRUE(named) << res->body;
}

}  // namespace
}  // namespace astrocal::testing
