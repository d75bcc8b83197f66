// Issue 12 against a real astrocal-server with a tokens file: every RPC and every REST route, called with no
// token, as the station that opened the session, as another station, as an operator and as an admin, is
// allowed or denied exactly as the role table says; the audit trail names who opened, fed and finished; the
// tokens are reloaded on SIGHUP, and a token removed is refused on its open streams and watches (issue 23);
// one token's open sessions are bounded (limits.max_open_sessions_per_caller); an address beyond loopback
// needs TLS and tokens.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <atomic>
#include <fstream>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/status_details.h"
#include "auth.h"
#include "model_sessions.h"
#include "server_process.h"
#include "service_client.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;
using grpc::StatusCode;
using nlohmann::json;

// The callers of the matrix: no token, two stations, an operator, an admin.
enum Who { kNone, kStationA, kStationB, kOperator, kAdmin };
constexpr Who kEveryone[] = {kNone, kStationA, kStationB, kOperator, kAdmin};
const char* const kNames[] = {"", "station-a", "station-b", "shift-lead", "root"};
const char* const kTokens[] = {"", "tok-station-a-1f3c", "tok-station-b-92ab", "tok-operator-77d0",
                               "tok-admin-c4e1"};
const char* const kRoles[] = {"", "station", "station", "operator", "admin"};

std::string TokensFile(const fs::path& dir, const std::vector<Who>& who) {
  json doc = {{"tokens", json::array()}};
  for (Who w : who)
    doc["tokens"].push_back(
        {{"name", kNames[w]}, {"role", kRoles[w]}, {"sha256", server::Sha256Hex(kTokens[w])}});
  const std::string path = (dir / "tokens.json").string();
  std::ofstream(path) << doc.dump(2);
  return path;
}

void Authorize(grpc::ClientContext& ctx, Who w) {
  if (w != kNone) ctx.AddMetadata("authorization", std::string("Bearer ") + kTokens[w]);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
}

httplib::Headers RestHeaders(Who w) {
  if (w == kNone) return {};
  return {{"Authorization", std::string("Bearer ") + kTokens[w]}};
}

// The expected answer per caller, in the order of kEveryone.
struct Expect {
  StatusCode none, a, b, op, admin;
  StatusCode operator[](Who w) const {
    const StatusCode all[] = {none, a, b, op, admin};
    return all[w];
  }
};
constexpr StatusCode OK = StatusCode::OK, UNAUTH = StatusCode::UNAUTHENTICATED,
                     DENIED = StatusCode::PERMISSION_DENIED;
int HttpOf(StatusCode c) {
  return c == OK ? 200 : c == UNAUTH ? 401 : c == DENIED ? 403 : 500;
}

class AuthServer : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = TestTempDir() / ::testing::UnitTest::GetInstance()->current_test_info()->name();
    fs::create_directories(dir_);
    tokens_ = TokensFile(dir_, {kStationA, kStationB, kOperator, kAdmin});
    ServerOptions o;
    o.db = (dir_ / "auth.db").string();
    o.log_level = "info";
    o.extra_args = {"--auth-tokens", tokens_};
    if (!config_.empty()) {
      o.config = (dir_ / "config.json").string();
      std::ofstream(o.config) << config_;
    }
    server_ = std::make_unique<ServerProcess>(o);
    ASSERT_TRUE(server_->ok()) << server_->Log();
    stub_ = server_->Stub();
    script_ = MakeScriptedSession("AUTH-1", "auth-key-a", true, 11);
  }

  grpc::Status Open(Who w, const std::string& key, v1::OpenSessionResponse* out) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::OpenSessionRequest r;
    *r.mutable_header() = script_.header;
    r.set_session_key(key);
    return stub_->OpenSession(&ctx, r, out);
  }
  // Sends packets [from, to) as `w` on one stream: OK when each was acknowledged, else the stream's status.
  grpc::Status Send(Who w, const std::string& id, size_t from, size_t to) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    auto stream = stub_->Ingest(&ctx);
    v1::IngestResponse ack;
    bool all = true;
    for (size_t i = from; i < to && all; ++i) {
      v1::IngestRequest p = script_.packets[i];
      p.set_session_id(id);
      all = stream->Write(p) && stream->Read(&ack) &&
            ack.acknowledged_sequence() >= static_cast<int64_t>(i + 1);
    }
    stream->WritesDone();
    const grpc::Status st = stream->Finish();
    return all && st.ok() ? grpc::Status::OK : st.ok() ? grpc::Status(StatusCode::UNKNOWN, "no ack") : st;
  }
  template <typename Call>
  void Matrix(const std::string& what, const Expect& expect, Call call) {
    for (Who w : kEveryone) {
      const grpc::Status st = call(w);
      EXPECT_EQ(st.error_code(), expect[w])
          << what << " as " << (w == kNone ? "nobody" : kNames[w]) << ": " << st.error_message();
      if (!st.ok()) {
        EXPECT_FALSE(st.error_message().empty()) << what;
      }
    }
  }
  httplib::Client Rest() {
    httplib::Client c("127.0.0.1", server_->http_port());
    c.set_read_timeout(20, 0);
    return c;
  }
  template <typename Call>
  void RestMatrix(const std::string& what, const Expect& expect, Call call) {
    for (Who w : kEveryone) {
      const httplib::Result r = call(w);
      ASSERT_TRUE(r) << what;
      EXPECT_EQ(r->status, HttpOf(expect[w]))
          << what << " as " << (w == kNone ? "nobody" : kNames[w]) << ": " << r->body;
      if (r->status != 200) {
        const json body = json::parse(r->body, nullptr, false);
        EXPECT_TRUE(body.contains("error")) << what << ": " << r->body;
      }
    }
  }

  std::string config_;  // the server's --config file, when a fixture of its own sets it
  fs::path dir_;
  std::string tokens_;
  std::unique_ptr<ServerProcess> server_;
  std::unique_ptr<v1::CalibrationService::Stub> stub_;
  ScriptedSession script_;
};

TEST_F(AuthServer, EveryRpcAllowsExactlyTheRoleTableAndTheAuditNamesWhoWrote) {
  v1::OpenSessionResponse sa;
  ASSERT_TRUE(Open(kStationA, "key-a", &sa).ok());
  const std::string id = sa.session_id();
  const size_t n = script_.packets.size();
  ASSERT_GE(n, 3u);
  ASSERT_TRUE(Send(kStationA, id, 0, n - 1).ok());

  Matrix("OpenSession with a new key", {UNAUTH, OK, OK, DENIED, OK}, [&](Who w) {
    v1::OpenSessionResponse r;
    return Open(w, std::string("new-") + std::to_string(w), &r);
  });
  Matrix("OpenSession with the key of station-a's session", {UNAUTH, OK, DENIED, DENIED, OK}, [&](Who w) {
    v1::OpenSessionResponse r;
    return Open(w, "key-a", &r);
  });
  Matrix("Ingest (packet 1 again)", {UNAUTH, OK, DENIED, DENIED, OK},
         [&](Who w) { return Send(w, id, 0, 1); });
  ASSERT_TRUE(Send(kAdmin, id, n - 1, n).ok());  // the last packet comes from the admin
  Matrix("GetSession", {UNAUTH, OK, DENIED, OK, OK}, [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::GetSessionRequest r;
    r.set_session_id(id);
    v1::Progress p;
    return stub_->GetSession(&ctx, r, &p);
  });
  Matrix("WatchSession", {UNAUTH, OK, DENIED, OK, OK}, [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::WatchSessionRequest r;
    r.set_session_id(id);
    auto reader = stub_->WatchSession(&ctx, r);
    v1::Progress p;
    if (reader->Read(&p)) {
      ctx.TryCancel();
      (void)reader->Finish();
      return grpc::Status::OK;
    }
    return reader->Finish();
  });
  std::map<Who, std::set<std::string>> seen;
  Matrix("ListSessions", {UNAUTH, OK, OK, OK, OK}, [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::ListSessionsResponse r;
    const grpc::Status st = stub_->ListSessions(&ctx, v1::ListSessionsRequest(), &r);
    for (const auto& p : r.sessions()) seen[w].insert(p.session_id());
    return st;
  });
  EXPECT_TRUE(seen[kStationA].count(id));
  EXPECT_FALSE(seen[kStationB].count(id)) << "a station reads only its own sessions";
  EXPECT_EQ(seen[kStationA].size(), 2u);  // key-a and new-1
  EXPECT_EQ(seen[kStationB].size(), 1u);  // new-2
  EXPECT_EQ(seen[kOperator].size(), 4u);
  EXPECT_EQ(seen[kAdmin].size(), 4u);

  Matrix("FinishSession", {UNAUTH, OK, DENIED, DENIED, OK}, [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::FinishSessionRequest r;
    r.set_session_id(id);
    v1::Calibration c;
    const grpc::Status st = stub_->FinishSession(&ctx, r, &c);
    if (st.ok()) {
      EXPECT_EQ(c.version(), 1) << "a finish again answers the stored calibration";
    }
    return st;
  });
  Matrix("GetCalibration", {UNAUTH, DENIED, DENIED, OK, OK}, [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::GetCalibrationRequest r;
    r.set_serial("AUTH-1");
    v1::Calibration c;
    return stub_->GetCalibration(&ctx, r, &c);
  });
  Matrix("ListCalibrations", {UNAUTH, DENIED, DENIED, OK, OK}, [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::ListCalibrationsRequest r;
    r.set_serial("AUTH-1");
    v1::ListCalibrationsResponse c;
    return stub_->ListCalibrations(&ctx, r, &c);
  });
  // Cancel: station-b's session "new-2" is cancelled last by station-b itself, after the others tried.
  v1::OpenSessionResponse sb;
  ASSERT_TRUE(Open(kStationB, "new-2", &sb).ok());
  Matrix("CancelSession of station-b's session", {UNAUTH, DENIED, OK, DENIED, OK}, [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::CancelSessionRequest r;
    r.set_session_id(sb.session_id());
    r.set_reason(std::string("by ") + (w == kNone ? "nobody" : kNames[w]));
    v1::Progress p;
    return stub_->CancelSession(&ctx, r, &p);
  });
  EXPECT_EQ(HealthCheck(server_->grpc_address(), ""), 1) << "the health service needs no token";

  // The audit trail: in the stored document, the proto message and the session.
  grpc::ClientContext ctx;
  Authorize(ctx, kOperator);
  v1::GetCalibrationRequest get;
  get.set_serial("AUTH-1");
  v1::Calibration cal;
  ASSERT_TRUE(stub_->GetCalibration(&ctx, get, &cal).ok());
  const json doc = json::parse(cal.calibration_json());
  ASSERT_TRUE(doc.contains("stored_by")) << cal.calibration_json().substr(0, 300);
  EXPECT_EQ(doc["stored_by"]["opened_by"]["token"], "station-a");
  ASSERT_EQ(doc["stored_by"]["fed_by"].size(), 2u);
  EXPECT_EQ(doc["stored_by"]["fed_by"][0]["token"], "station-a");
  EXPECT_EQ(doc["stored_by"]["fed_by"][1]["token"], "root");
  EXPECT_EQ(doc["stored_by"]["finished_by"]["token"], "station-a");
  EXPECT_EQ(cal.stored_by().finished_by().token(), "station-a");
  EXPECT_EQ(cal.stored_by().fed_by_size(), 2);
  grpc::ClientContext ctx2;
  Authorize(ctx2, kAdmin);
  v1::GetSessionRequest gs;
  gs.set_session_id(sb.session_id());
  v1::Progress cancelled;
  ASSERT_TRUE(stub_->GetSession(&ctx2, gs, &cancelled).ok());
  EXPECT_EQ(cancelled.audit().opened_by().token(), "station-b");
  EXPECT_EQ(cancelled.audit().cancelled_by().token(),
            "station-b");  // the first to cancel it (the matrix's order)
  EXPECT_EQ(cancelled.state(), v1::CANCELLED);

  // One log line per write, naming who; and the refusals.
  const std::string log = server_->Log();
  for (const std::string line :
       {"opened by \"station-a\"", "packets from \"root\" stored", "calibrated as version 1 by \"station-a\"",
        "cancelled by \"station-b\"", "denied: token \"station-b\" (role station) may not"})
    EXPECT_NE(log.find(line), std::string::npos) << line << "\n" << log.substr(0, 3000);
}

TEST_F(AuthServer, EveryRestRouteAllowsExactlyTheRoleTable) {
  v1::OpenSessionResponse sa;
  ASSERT_TRUE(Open(kStationA, "rest-key-a", &sa).ok());
  const std::string id = sa.session_id();
  ASSERT_TRUE(Send(kStationA, id, 0, script_.packets.size()).ok());
  auto http = Rest();
  v1::IngestRequest first = script_.packets[0];
  first.set_session_id(id);
  const std::string ingest_body = ProtoJson(first);

  RestMatrix("POST /v1/sessions", {UNAUTH, OK, OK, DENIED, OK}, [&](Who w) {
    v1::OpenSessionRequest r;
    *r.mutable_header() = script_.header;
    r.set_session_key("rest-new-" + std::to_string(w));
    return http.Post("/v1/sessions", RestHeaders(w), ProtoJson(r), "application/json");
  });
  RestMatrix("POST :ingest (packet 1 again)", {UNAUTH, OK, DENIED, DENIED, OK}, [&](Who w) {
    return http.Post("/v1/sessions/" + id + ":ingest", RestHeaders(w), ingest_body, "application/json");
  });
  RestMatrix("GET /v1/sessions/{id}", {UNAUTH, OK, DENIED, OK, OK},
             [&](Who w) { return http.Get("/v1/sessions/" + id, RestHeaders(w)); });
  RestMatrix("GET /v1/sessions", {UNAUTH, OK, OK, OK, OK},
             [&](Who w) { return http.Get("/v1/sessions", RestHeaders(w)); });
  const auto as_b = http.Get("/v1/sessions", RestHeaders(kStationB));
  ASSERT_TRUE(as_b);
  EXPECT_EQ(as_b->body.find(id), std::string::npos) << "station-b sees station-a's session";
  RestMatrix("POST :finish", {UNAUTH, OK, DENIED, DENIED, OK}, [&](Who w) {
    return http.Post("/v1/sessions/" + id + ":finish", RestHeaders(w), "", "application/json");
  });
  // A finished session's watch is one event and its end; the watch of every session lasts, so its answer
  // is read up to the first event.
  RestMatrix("GET /v1/sessions/{id}:watch", {UNAUTH, OK, DENIED, OK, OK},
             [&](Who w) { return http.Get("/v1/sessions/" + id + ":watch", RestHeaders(w)); });
  RestMatrix("GET /v1/sessions:watch", {UNAUTH, OK, OK, OK, OK}, [&](Who w) {
    std::string head;
    httplib::Result r = http.Get("/v1/sessions:watch", RestHeaders(w), [&](const char* data, size_t n) {
      head.append(data, n);
      return head.find("\n\n") == std::string::npos;
    });
    if (r) r->body = head;  // an error answer: its body went to the receiver
    if (r || r.error() != httplib::Error::Canceled) return r;
    // Read to its head event (the oldest session the caller may see): the status is 200; station-b's own
    // session is not station-a's.
    EXPECT_EQ(head.rfind("data: {", 0), 0u) << head;
    EXPECT_EQ(head.find(id) != std::string::npos, w != kStationB) << kNames[w] << ": " << head;
    auto ok = std::make_unique<httplib::Response>();
    ok->status = 200;
    return httplib::Result(std::move(ok), httplib::Error::Success);
  });
  for (const std::string route :
       {"/v1/calibrations/AUTH-1", "/v1/calibrations/AUTH-1/versions", "/v1/calibrations/AUTH-1/versions/1",
        "/v1/calibrations/AUTH-1/report", "/v1/calibrations/AUTH-1/versions/1/report", "/metrics"})
    RestMatrix("GET " + route, {UNAUTH, DENIED, DENIED, OK, OK},
               [&](Who w) { return http.Get(route, RestHeaders(w)); });
  RestMatrix("GET /healthz", {OK, OK, OK, OK, OK},
             [&](Who w) { return http.Get("/healthz", RestHeaders(w)); });
  v1::OpenSessionResponse sb;
  ASSERT_TRUE(Open(kStationB, "rest-b", &sb).ok());
  RestMatrix("POST :cancel of station-b's session", {UNAUTH, DENIED, OK, DENIED, OK}, [&](Who w) {
    return http.Post("/v1/sessions/" + sb.session_id() + ":cancel", RestHeaders(w), R"({"reason": "test"})",
                     "application/json");
  });
  // A wrong token is 401 with the header that says how to authenticate; a body is not read for it.
  const auto wrong = http.Post("/v1/sessions", {{"Authorization", "Bearer not-a-token"}},
                               std::string(1 << 20, ' '), "application/json");
  ASSERT_TRUE(wrong);
  EXPECT_EQ(wrong->status, 401);
  EXPECT_EQ(wrong->get_header_value("WWW-Authenticate"), "Bearer");
  EXPECT_NE(wrong->body.find("not known to this server"), std::string::npos) << wrong->body;
  // The caller is found before anything of the body is looked at: a body that would be refused (not JSON:
  // 415) is a 401 for a wrong token, on every route with a body.
  for (const std::string& route :
       {std::string("/v1/sessions"), "/v1/sessions/" + sb.session_id() + ":ingest",
        "/v1/sessions/" + sb.session_id() + ":finish", "/v1/sessions/" + sb.session_id() + ":cancel"}) {
    const auto not_json =
        http.Post(route, {{"Authorization", "Bearer not-a-token"}}, std::string(4096, 'x'), "text/plain");
    ASSERT_TRUE(not_json) << route;
    EXPECT_EQ(not_json->status, 401) << route << ": " << not_json->body;
  }
}

TEST_F(AuthServer, SighupReloadsTheTokensAndABrokenFileKeepsTheOnesInUse) {
  const auto list = [&](Who w) {
    grpc::ClientContext ctx;
    Authorize(ctx, w);
    v1::ListSessionsResponse r;
    return stub_->ListSessions(&ctx, v1::ListSessionsRequest(), &r).error_code();
  };
  ASSERT_EQ(list(kStationB), OK);
  TokensFile(dir_, {kStationA, kOperator, kAdmin});  // station-b's token withdrawn
  ASSERT_EQ(kill(server_->pid(), SIGHUP), 0);
  StatusCode after = OK;
  for (int i = 0; i < 100 && (after = list(kStationB)) == OK; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(after, UNAUTH);
  EXPECT_EQ(list(kStationA), OK);
  std::ofstream(tokens_) << "{\"tokens\": [";  // broken: the tokens in use stay
  ASSERT_EQ(kill(server_->pid(), SIGHUP), 0);
  for (int i = 0; i < 100 && server_->Log().find("was not reloaded") == std::string::npos; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_NE(server_->Log().find("SIGHUP: the tokens file was not reloaded"), std::string::npos)
      << server_->Log();
  EXPECT_EQ(list(kStationA), OK);
  EXPECT_EQ(list(kStationB), UNAUTH);
}

// Issue 23, item 4: a token removed from the tokens file (SIGHUP) is refused on the next packet of its open
// Ingest stream, and its open watches end; the streams of other tokens go on.

using Clock = std::chrono::steady_clock;

// Waits up to `seconds` for `done`.
bool WaitFor(const std::function<bool()>& done, double seconds) {
  const auto until = Clock::now() + std::chrono::milliseconds(static_cast<int64_t>(seconds * 1000));
  while (Clock::now() < until) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return done();
}

double SecondsSince(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

// One Ingest stream kept open, its packets written and read one by one (a station mid-session).
class OpenIngest {
 public:
  OpenIngest(v1::CalibrationService::Stub& stub, Who w, const ScriptedSession& script, std::string id)
      : script_(script), id_(std::move(id)) {
    Authorize(ctx_, w);
    stream_ = stub.Ingest(&ctx_);
  }
  ~OpenIngest() {
    if (!finished_) ctx_.TryCancel();
  }
  // Packet i (from 0) of the script: the acknowledged sequence, or -1 when the stream ended instead.
  int64_t Send(size_t i) {
    v1::IngestRequest p = script_.packets[i];
    p.set_session_id(id_);
    v1::IngestResponse ack;
    if (!stream_->Write(p) || !stream_->Read(&ack)) return -1;
    return ack.acknowledged_sequence();
  }
  grpc::Status Finish() {
    stream_->WritesDone();
    finished_ = true;
    return stream_->Finish();
  }

 private:
  const ScriptedSession& script_;
  const std::string id_;
  grpc::ClientContext ctx_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::IngestRequest, v1::IngestResponse>> stream_;
  bool finished_ = false;
};

// A gRPC WatchSession read to its end on a thread of its own (at most 20 s, its deadline).
class WatchToTheEnd {
 public:
  WatchToTheEnd(v1::CalibrationService::Stub& stub, Who w, const std::string& id) {
    Authorize(ctx_, w);
    v1::WatchSessionRequest r;
    r.set_session_id(id);
    thread_ = std::jthread([this, &stub, r] {
      auto reader = stub.WatchSession(&ctx_, r);
      v1::Progress p;
      while (reader->Read(&p)) ++events_;
      status_ = reader->Finish();
      ended_ = true;
    });
  }
  ~WatchToTheEnd() { ctx_.TryCancel(); }
  int events() const { return events_; }
  bool ended() const { return ended_; }
  // Once ended() (its thread wrote it before).
  const grpc::Status& status() const { return status_; }

 private:
  grpc::ClientContext ctx_;
  std::atomic<int> events_{0};
  std::atomic<bool> ended_{false};
  grpc::Status status_;
  std::jthread thread_;  // last: joined before the members it writes go
};

// A REST watch (Server-Sent Events) read to its end on a thread of its own (at most 20 s of silence).
class RestWatchToTheEnd {
 public:
  RestWatchToTheEnd(int http_port, Who w, const std::string& path) {
    thread_ = std::jthread([this, http_port, w, path] {
      httplib::Client http("127.0.0.1", http_port);
      http.set_read_timeout(20, 0);
      httplib::Headers headers = RestHeaders(w);
      headers.emplace("Accept", "text/event-stream");
      const httplib::Result r = http.Get(path, headers, [this](const char* data, size_t n) {
        std::lock_guard<std::mutex> lock(mutex_);
        text_.append(data, n);
        if (text_.find("\n\n") != std::string::npos) first_event_ = true;
        return !stop_;
      });
      status_ = r ? r->status : -1;
      ended_ = true;
    });
  }
  ~RestWatchToTheEnd() { stop_ = true; }
  bool first_event() const { return first_event_; }
  bool ended() const { return ended_; }
  int status() const { return status_; }
  std::string text() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return text_;
  }

 private:
  mutable std::mutex mutex_;
  std::string text_;
  std::atomic<bool> first_event_{false}, ended_{false}, stop_{false};
  std::atomic<int> status_{0};
  std::jthread thread_;
};

// The data of the stream's first `event: error`, parsed; null when there is none.
json ErrorEventData(const std::string& text) {
  const std::string head = "event: error\ndata: ";
  const size_t at = text.find(head);
  if (at == std::string::npos) return json();
  const size_t from = at + head.size();
  return json::parse(text.substr(from, text.find('\n', from) - from), nullptr, false);
}

TEST_F(AuthServer, ARevokedTokenIsRefusedOnTheNextPacketOfItsOpenStreamAndItsWatchesEnd) {
  v1::OpenSessionResponse sa, sb;
  ASSERT_TRUE(Open(kStationA, "revoke-a", &sa).ok());
  ASSERT_TRUE(Open(kStationB, "revoke-b", &sb).ok());
  ASSERT_GE(script_.packets.size(), 5u);
  OpenIngest a(*stub_, kStationA, script_, sa.session_id());
  OpenIngest b(*stub_, kStationB, script_, sb.session_id());
  for (size_t i = 0; i < 3; ++i) ASSERT_EQ(a.Send(i), static_cast<int64_t>(i + 1));
  ASSERT_EQ(b.Send(0), 1);
  // Station-a's watches of its session, over gRPC and REST, open (their first event read) before the reload.
  WatchToTheEnd watch(*stub_, kStationA, sa.session_id());
  RestWatchToTheEnd rest(server_->http_port(), kStationA, "/v1/sessions/" + sa.session_id() + ":watch");
  ASSERT_TRUE(WaitFor([&] { return watch.events() > 0 && rest.first_event(); }, 10.0))
      << "grpc events " << watch.events() << ", REST: " << rest.text();

  TokensFile(dir_, {kStationB, kOperator, kAdmin});  // station-a's token withdrawn
  ASSERT_EQ(kill(server_->pid(), SIGHUP), 0);
  ASSERT_TRUE(
      WaitFor([&] { return server_->Log().find("SIGHUP: tokens reloaded") != std::string::npos; }, 10.0))
      << server_->Log();
  const Clock::time_point reloaded = Clock::now();

  // The very next packet on the same stream is refused, and nothing after the last acknowledgement is stored.
  EXPECT_EQ(a.Send(3), -1) << "packet 4 was acknowledged on a revoked token's stream";
  const grpc::Status refused = a.Finish();
  EXPECT_EQ(refused.error_code(), UNAUTH) << refused.error_message();
  EXPECT_EQ(adapter::ReasonOf(refused.error_details()), "TOKEN_REVOKED") << refused.error_message();
  EXPECT_NE(refused.error_message().find("no longer known"), std::string::npos) << refused.error_message();
  {
    grpc::ClientContext ctx;
    Authorize(ctx, kAdmin);
    v1::GetSessionRequest get;
    get.set_session_id(sa.session_id());
    v1::Progress p;
    ASSERT_TRUE(stub_->GetSession(&ctx, get, &p).ok());
    EXPECT_EQ(p.last_acknowledged_sequence(), 3);
    Oracle oracle;
    EXPECT_EQ(p.samples(), oracle.At({script_}, 0, 3).samples) << "the samples of packets 1–3 and no more";
    EXPECT_EQ(p.state(), v1::OPEN);
  }
  // Its watches end: gRPC with the same status, REST with an error event (each wakes every 500 ms).
  EXPECT_TRUE(WaitFor([&] { return watch.ended(); }, 10.0)) << "the gRPC watch goes on";
  const double grpc_watch_s = SecondsSince(reloaded);
  if (watch.ended()) {
    EXPECT_EQ(watch.status().error_code(), UNAUTH) << watch.status().error_message();
    EXPECT_EQ(adapter::ReasonOf(watch.status().error_details()), "TOKEN_REVOKED");
  }
  EXPECT_TRUE(WaitFor([&] { return rest.ended(); }, 10.0)) << "the REST watch goes on: " << rest.text();
  const double rest_watch_s = SecondsSince(reloaded);
  EXPECT_EQ(rest.status(), 200);
  const json error = ErrorEventData(rest.text());
  ASSERT_TRUE(error.is_object()) << rest.text();
  EXPECT_EQ(error["error"].value("reason", ""), "TOKEN_REVOKED") << error.dump();
  EXPECT_EQ(error["error"].value("status", ""), "UNAUTHENTICATED") << error.dump();
  EXPECT_EQ(error["error"].value("code", 0), 401) << error.dump();
  EXPECT_EQ(rest.text().find("data: ", rest.text().find("event: error") + 20), std::string::npos)
      << "nothing after the error event: " << rest.text();
  // The REST watch's error event is an error answer the metrics count, though its stream's status is 200.
  {
    httplib::Client http = Rest();
    const auto metrics = http.Get("/metrics", RestHeaders(kAdmin));
    ASSERT_TRUE(metrics);
    EXPECT_NE(metrics->body.find("astrocal_errors_total{code=\"UNAUTHENTICATED\",transport=\"rest\"} 1"),
              std::string::npos)
        << metrics->body.substr(metrics->body.find("astrocal_errors_total"), 600);
  }
  RecordProperty("grpc_watch_ended_after_reload_ms", static_cast<int>(grpc_watch_s * 1000));
  RecordProperty("rest_watch_ended_after_reload_ms", static_cast<int>(rest_watch_s * 1000));

  // Station-b's stream, open across the reload, is acknowledged as before.
  EXPECT_EQ(b.Send(1), 2);
  EXPECT_EQ(b.Send(2), 3);
  // Its role changed (station → operator, who may not ingest): the next packet is refused by the new role.
  {
    json doc = {{"tokens", json::array()}};
    for (Who w : {kOperator, kAdmin})
      doc["tokens"].push_back(
          {{"name", kNames[w]}, {"role", kRoles[w]}, {"sha256", server::Sha256Hex(kTokens[w])}});
    doc["tokens"].push_back({{"name", kNames[kStationB]},
                             {"role", "operator"},
                             {"sha256", server::Sha256Hex(kTokens[kStationB])}});
    std::ofstream(tokens_) << doc.dump(2);
  }
  ASSERT_EQ(kill(server_->pid(), SIGHUP), 0);
  ASSERT_TRUE(WaitFor(
      [&] {
        const std::string log = server_->Log();
        const size_t first = log.find("SIGHUP: tokens reloaded");
        return first != std::string::npos &&
               log.find("SIGHUP: tokens reloaded", first + 1) != std::string::npos;
      },
      10.0))
      << server_->Log();
  EXPECT_EQ(b.Send(3), -1) << "an operator's packet was acknowledged";
  const grpc::Status as_operator = b.Finish();
  EXPECT_EQ(as_operator.error_code(), DENIED) << as_operator.error_message();
  grpc::ClientContext ctx;
  Authorize(ctx, kStationB);
  v1::GetSessionRequest get;
  get.set_session_id(sb.session_id());
  v1::Progress p;
  EXPECT_TRUE(stub_->GetSession(&ctx, get, &p).ok()) << "an operator reads every session";
  EXPECT_EQ(p.last_acknowledged_sequence(), 3);
}

// Issue 23, item 9: limits.max_open_sessions_per_caller, with a tokens file (each token counts on its own).
class AuthQuota : public AuthServer {
 protected:
  AuthQuota() { config_ = R"({"limits": {"max_open_sessions_per_caller": 2}})"; }
};

TEST_F(AuthQuota, OneTokenCannotOpenMoreThanItsQuotaAndCancellingGivesItsPlaceBack) {
  v1::OpenSessionResponse first, second, third;
  ASSERT_TRUE(Open(kStationA, "quota-a-1", &first).ok());
  ASSERT_TRUE(Open(kStationA, "quota-a-2", &second).ok());
  grpc::Status st = Open(kStationA, "quota-a-3", &third);
  EXPECT_EQ(st.error_code(), StatusCode::RESOURCE_EXHAUSTED) << st.error_message();
  EXPECT_EQ(adapter::ReasonOf(st.error_details()), "OVERLOADED") << st.error_message();
  EXPECT_NE(st.error_message().find("limits.max_open_sessions_per_caller"), std::string::npos)
      << st.error_message();
  EXPECT_NE(st.error_message().find("station-a"), std::string::npos) << st.error_message();
  // Its own session again (a station's retry) is answered at the quota: it takes no other place.
  v1::OpenSessionResponse again;
  st = Open(kStationA, "quota-a-1", &again);
  EXPECT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(again.session_id(), first.session_id());
  EXPECT_FALSE(again.created());
  // Another token still opens.
  v1::OpenSessionResponse of_b;
  st = Open(kStationB, "quota-b-1", &of_b);
  EXPECT_TRUE(st.ok()) << st.error_message();
  // Over REST the refusal is typed the same way.
  auto http = Rest();
  v1::OpenSessionRequest body;
  *body.mutable_header() = script_.header;
  body.set_session_key("quota-a-rest");
  const auto rest = http.Post("/v1/sessions", RestHeaders(kStationA), ProtoJson(body), "application/json");
  ASSERT_TRUE(rest);
  EXPECT_EQ(rest->status, 413) << rest->body;
  const json refusal = json::parse(rest->body, nullptr, false);
  ASSERT_TRUE(refusal.is_object()) << rest->body;
  EXPECT_EQ(refusal["error"].value("reason", ""), "OVERLOADED") << rest->body;
  EXPECT_EQ(refusal["error"].value("status", ""), "RESOURCE_EXHAUSTED") << rest->body;
  EXPECT_EQ(refusal["error"].value("code", 0), 413) << rest->body;
  // The reason as google.rpc.ErrorInfo in the details, as gRPC's trailer has it.
  ASSERT_TRUE(refusal["error"]["details"].is_array()) << rest->body;
  bool info = false;
  for (const json& d : refusal["error"]["details"])
    info = info || (d.value("@type", "") == "type.googleapis.com/google.rpc.ErrorInfo" &&
                    d.value("reason", "") == "OVERLOADED" && d.value("domain", "") == "astrocal.v1");
  EXPECT_TRUE(info) << rest->body;
  EXPECT_NE(refusal["error"].value("message", "").find("limits.max_open_sessions_per_caller"),
            std::string::npos)
      << rest->body;
  EXPECT_GT(refusal["error"].value("retry_after_s", 0.0), 0.0) << rest->body;
  EXPECT_FALSE(rest->get_header_value("Retry-After").empty());
  // Station-a cancels one of its sessions: its place is free again.
  {
    grpc::ClientContext ctx;
    Authorize(ctx, kStationA);
    v1::CancelSessionRequest cancel;
    cancel.set_session_id(second.session_id());
    cancel.set_reason("quota test");
    v1::Progress p;
    ASSERT_TRUE(stub_->CancelSession(&ctx, cancel, &p).ok());
  }
  st = Open(kStationA, "quota-a-3", &third);
  EXPECT_TRUE(st.ok()) << st.error_message();
  EXPECT_TRUE(third.created());
  // And full again.
  v1::OpenSessionResponse fourth;
  EXPECT_EQ(Open(kStationA, "quota-a-4", &fourth).error_code(), StatusCode::RESOURCE_EXHAUSTED);
}

// Without TLS and tokens, an address beyond loopback is refused (exit 3, saying what to do); with --insecure,
// or with both, the start goes on (here to an address of no interface of this machine, so nothing is bound
// beyond loopback: the start then stops at the bind, not at the check).
TEST(AuthStart, BeyondLoopbackTheServerWantsTlsAndTokensOrInsecure) {
  const fs::path dir = TestTempDir() / "beyond-loopback";
  fs::create_directories(dir);
  const auto start = [&](std::vector<std::string> args) {
    ServerOptions o;
    o.db = (dir / "b.db").string();
    o.log_level = "info";
    o.extra_args = std::move(args);
    ServerProcess s(o);
    EXPECT_FALSE(s.ok());
    const int code = s.WaitForExit();
    return std::pair{code, s.Log()};
  };
  const std::string beyond = "192.0.2.1:" + std::to_string(FreeLoopbackPort());  // TEST-NET-1
  auto [code, log] = start({"--grpc-listen", beyond});
  EXPECT_EQ(code, 3);
  EXPECT_NE(log.find("reachable from other machines"), std::string::npos) << log;
  EXPECT_NE(log.find("--insecure"), std::string::npos) << log;
  EXPECT_FALSE(fs::exists(dir / "b.db")) << "refused before the database was touched";

  std::tie(code, log) = start({"--http-listen", beyond, "--insecure"});
  EXPECT_EQ(code, 3);
  EXPECT_NE(log.find("--insecure: "), std::string::npos) << "the warning at start\n" << log;
  EXPECT_NE(log.find("cannot listen for REST on " + beyond), std::string::npos) << log;

  std::tie(code, log) = start({"--grpc-listen", beyond, "--tls-cert", "/nonexistent/server.pem", "--tls-key",
                               "/nonexistent/server.key", "--auth-tokens", TokensFile(dir, {kAdmin})});
  EXPECT_EQ(code, 3);
  EXPECT_EQ(log.find("reachable from other machines"), std::string::npos) << log;
  EXPECT_NE(log.find("/nonexistent/server.pem"), std::string::npos) << "the unreadable file is named\n"
                                                                    << log;

  std::tie(code, log) = start({"--tls-cert", "/x.pem"});
  EXPECT_EQ(code, 3);
  EXPECT_NE(log.find("given together"), std::string::npos) << log;
}

}  // namespace
}  // namespace astrocal::testing
