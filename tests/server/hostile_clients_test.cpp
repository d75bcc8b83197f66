// Careless and hostile clients against a real astrocal-server (issue 11): every REST error with its JSON
// body, bounded bodies whatever the transfer encoding, bytes that are not UTF-8 over REST and gRPC, slow and
// many connections, a flooding station beside another, memory given back, a prompt SIGTERM with watchers, and
// the stream command resuming by data with another packet size.
#include <arpa/inet.h>
#include <fmt/format.h>
#include <grpcpp/generic/generic_stub.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <future>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/adapter/convert.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"
#include "model_sessions.h"
#include "sanitizer.h"
#include "server_process.h"
#include "service_client.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::string WriteConfig(const std::string& name, const std::string& text) {
  const std::string path = (TestTempDir() / name).string();
  std::ofstream(path) << text;
  return path;
}

// A raw TCP connection to the REST port, for what an HTTP library will not send.
class RawConnection {
 public:
  explicit RawConnection(int port) {
    fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<uint16_t>(port));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
    timeval tv{5, 0};
    setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  }
  ~RawConnection() {
    if (fd_ >= 0) close(fd_);
  }
  bool connected() const { return connected_; }
  bool Readable(std::chrono::milliseconds wait) {
    pollfd p{fd_, POLLIN, 0};
    return poll(&p, 1, static_cast<int>(wait.count())) > 0;
  }
  bool Send(const std::string& s) {
    return send(fd_, s.data(), s.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(s.size());
  }
  // Everything until the peer closes or 5 s pass without a byte.
  std::string ReadAll() {
    std::string out;
    char buf[4096];
    ssize_t n;
    while ((n = recv(fd_, buf, sizeof buf, 0)) > 0) out.append(buf, static_cast<size_t>(n));
    return out;
  }

 private:
  int fd_ = -1;
  bool connected_ = false;
};

// {"error": {"code": HTTP status, "status", "message", "details"}} with the status named.
void ExpectErrorBody(const std::string& body, const std::string& code, const std::string& what) {
  const json j = json::parse(body, nullptr, false);
  ASSERT_TRUE(j.is_object() && j.contains("error")) << what << ": " << body.substr(0, 300);
  EXPECT_EQ(j["error"].value("status", ""), code) << what << ": " << body.substr(0, 300);
  EXPECT_TRUE(j["error"]["code"].is_number_integer()) << what << ": " << body.substr(0, 300);
  EXPECT_TRUE(j["error"]["details"].is_array()) << what << ": " << body.substr(0, 300);
  EXPECT_FALSE(j["error"].value("message", "").empty()) << what;
}

TEST(HostileClients, EveryRestErrorHasItsJsonBody) {
  const std::string config = WriteConfig("small-body.json", R"({"limits": {"max_message_bytes": 1048576}})");
  ServerProcess server({.db = (TestTempDir() / "rest-errors.db").string(), .config = config});
  ASSERT_TRUE(server.ok()) << server.Log();
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(10, 0);
  const ScriptedSession s = MakeScriptedSession("REST-ERR-1", "rest-err", true, 1);
  v1::OpenSessionRequest open;
  *open.mutable_header() = s.header;
  open.set_session_key("rest-err-1");
  auto res = http.Post("/v1/sessions", ProtoJson(open), "application/json");
  ASSERT_EQ(res->status, 200) << res->body;
  const std::string id = json::parse(res->body)["session_id"];

  res = http.Get("/v1/nothing-here");
  EXPECT_EQ(res->status, 404);
  ExpectErrorBody(res->body, "NOT_FOUND", "unknown route");
  EXPECT_NE(res->body.find("POST /v1/sessions"), std::string::npos) << "the routes are named";

  res = http.Delete("/v1/sessions");
  EXPECT_EQ(res->status, 405);
  EXPECT_EQ(res->get_header_value("Allow"), "POST, GET");
  ExpectErrorBody(res->body, "UNIMPLEMENTED", "wrong method");
  res = http.Put("/v1/calibrations/X", "{}", "application/json");
  EXPECT_EQ(res->status, 405);
  EXPECT_EQ(res->get_header_value("Allow"), "GET");

  // A form content type on a JSON body, small or over 8 KB.
  for (const size_t n : {size_t{10}, size_t{20000}}) {
    res = http.Post("/v1/sessions", std::string(n, 'x'), "application/x-www-form-urlencoded");
    EXPECT_EQ(res->status, 415) << n;
    ExpectErrorBody(res->body, "INVALID_ARGUMENT", "form body");
  }
  // A bodiless finish is a finish (no data yet: too few increments, the core's INVALID_ARGUMENT, faithfully).
  res = http.Post("/v1/sessions/" + id + ":finish");
  EXPECT_EQ(res->status, 400) << res->body;
  ExpectErrorBody(res->body, "INVALID_ARGUMENT", "bodiless finish");
  EXPECT_NE(res->body.find("too few increments"), std::string::npos) << res->body;
  // The session of the body is the path's.
  v1::IngestRequest p = s.packets[0];
  p.set_session_id("s-someone-else");
  res = http.Post("/v1/sessions/" + id + ":ingest", ProtoJson(p), "application/json");
  EXPECT_EQ(res->status, 400);
  ExpectErrorBody(res->body, "INVALID_ARGUMENT", "session_id mismatch");
  // Bytes that are not UTF-8.
  res = http.Post("/v1/sessions", std::string("{\"session_key\": \"\xff\xfe\"}"), "application/json");
  EXPECT_EQ(res->status, 400);
  ExpectErrorBody(res->body, "INVALID_ARGUMENT", "invalid UTF-8");
  EXPECT_NE(res->body.find("not valid UTF-8 (byte 17)"), std::string::npos) << res->body;
  // A body over the limit, by Content-Length, and chunked (3 MiB against a 1 MiB limit).
  res = http.Post("/v1/sessions/" + id + ":ingest", std::string(2 << 20, ' '), "application/json");
  EXPECT_EQ(res->status, 413);
  ExpectErrorBody(res->body, "RESOURCE_EXHAUSTED", "Content-Length over the limit");
  {
    size_t sent = 0;
    httplib::Client chunked("127.0.0.1", server.http_port());
    res = chunked.Post(
        "/v1/sessions/" + id + ":ingest",
        [&](size_t, httplib::DataSink& sink) {
          if (sent >= (3u << 20)) {
            sink.done();
            return true;
          }
          const std::string chunk(64 << 10, ' ');
          sent += chunk.size();
          return sink.write(chunk.data(), chunk.size());
        },
        "application/json");
    ASSERT_TRUE(res) << "no answer to a chunked body over the limit";
    EXPECT_EQ(res->status, 413);
    ExpectErrorBody(res->body, "RESOURCE_EXHAUSTED", "chunked over the limit");
  }
  // A malformed request line, a URI too long.
  {
    RawConnection raw(server.http_port());
    ASSERT_TRUE(raw.Send("NONSENSE\r\n\r\n"));
    const std::string answer = raw.ReadAll();
    EXPECT_NE(answer.find("400"), std::string::npos) << answer;
    ExpectErrorBody(answer.substr(answer.find("\r\n\r\n") + 4), "INVALID_ARGUMENT", "bad request line");
  }
  res = http.Get("/v1/sessions/" + std::string(9000, 'a'));
  EXPECT_EQ(res->status, 414);
  ExpectErrorBody(res->body, "INVALID_ARGUMENT", "URI too long");
  // The session is as it was: nothing above was stored.
  const json session = json::parse(http.Get("/v1/sessions/" + id)->body);
  EXPECT_EQ(session["last_acknowledged_sequence"], "0");
  EXPECT_EQ(session["state"], "OPEN");
}

TEST(HostileClients, GrpcNeverAnswersWithoutAMessage) {
  ServerProcess server({.db = (TestTempDir() / "grpc-utf8.db").string()});
  ASSERT_TRUE(server.ok()) << server.Log();
  // An OpenSessionRequest whose session_key is not UTF-8 (the bytes patched after serializing).
  v1::OpenSessionRequest open;
  open.set_session_key("ABC");
  std::string bytes = open.SerializeAsString();
  bytes.replace(bytes.find("ABC"), 3, "\xff\xfe\xfd");
  auto channel = grpc::CreateChannel(server.grpc_address(), grpc::InsecureChannelCredentials());
  grpc::GenericStub stub(channel);
  grpc::Slice slice(bytes);
  grpc::ByteBuffer in(&slice, 1), out;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  std::promise<grpc::Status> done;
  stub.UnaryCall(&ctx, "/astrocal.v1.CalibrationService/OpenSession", grpc::StubOptions(), &in, &out,
                 [&](grpc::Status st) { done.set_value(st); });
  const grpc::Status st = done.get_future().get();
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(st.error_message().find("not a valid protobuf message"), std::string::npos) << st.error_message();
  EXPECT_NE(st.error_message().find("OpenSession"), std::string::npos) << st.error_message();
}

TEST(HostileClients, SlowAndManyConnectionsDoNotStopHealthz) {
  const std::string config =
      WriteConfig("slow.json", R"({"limits": {"http_request_timeout_s": 2.0, "max_http_connections": 96}})");
  ServerProcess server({.db = (TestTempDir() / "slow.db").string(), .config = config});
  ASSERT_TRUE(server.ok()) << server.Log();
  // 64 connections sending a request head one byte at a time, a byte every 0.5 s.
  std::atomic<int> cut_off{0}, timed_out_with_408{0};
  std::vector<std::thread> slow;
  for (int i = 0; i < 64; ++i)
    slow.emplace_back([&] {
      RawConnection c(server.http_port());
      const std::string head = "GET /healthz HTTP/1.1\r\nHost: x\r\nX-Padding: ";
      std::string answer;
      for (size_t b = 0; b < 40; ++b) {  // the server cuts it off after 2 s; 20 s bound the test
        if (!c.Send(std::string(1, head[b % head.size()]))) break;
        if (c.Readable(std::chrono::milliseconds(500))) {  // the server answered, or closed
          answer = c.ReadAll();
          break;
        }
      }
      ++cut_off;
      if (answer.find("408") != std::string::npos) ++timed_out_with_408;
    });
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  // Meanwhile /healthz answers within 1 s, every time.
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_connection_timeout(1, 0);
  http.set_read_timeout(1, 0);
  for (int i = 0; i < 10; ++i) {
    auto res = http.Get("/healthz");
    ASSERT_TRUE(res) << "/healthz did not answer within 1 s with 64 slow connections open";
    EXPECT_EQ(res->status, 200);
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  for (auto& t : slow) t.join();
  EXPECT_EQ(cut_off.load(), 64);
  EXPECT_EQ(timed_out_with_408.load(), 64) << "a client too slow is told 408";
}

TEST(HostileClients, OverTheConnectionLimitTheAnswerIs503AtOnce) {
  const std::string config = WriteConfig("few.json", R"({"limits": {"max_http_connections": 4}})");
  ServerProcess server({.db = (TestTempDir() / "few.db").string(), .config = config});
  ASSERT_TRUE(server.ok()) << server.Log();
  std::vector<std::unique_ptr<RawConnection>> held;
  for (int i = 0; i < 4; ++i) {
    held.push_back(std::make_unique<RawConnection>(server.http_port()));
    ASSERT_TRUE(held.back()->Send("G"));  // a request begun, never finished
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  RawConnection fifth(server.http_port());
  ASSERT_TRUE(fifth.Send("GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"));
  const std::string answer = fifth.ReadAll();
  EXPECT_NE(answer.find("503"), std::string::npos) << answer;
  ExpectErrorBody(answer.substr(answer.find("\r\n\r\n") + 4), "RESOURCE_EXHAUSTED",
                  "over the connection limit");
  held.clear();  // the held ones go: the port serves again
  httplib::Client http("127.0.0.1", server.http_port());
  int status = 0;
  for (int i = 0; i < 50 && status != 200; ++i) {
    auto res = http.Get("/healthz");
    status = res ? res->status : 0;
    if (status != 200) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_EQ(status, 200);
}

TEST(HostileClients, AFloodingStationDoesNotStarveAnother) {
  ServerProcess server({.db = (TestTempDir() / "flood.db").string()});
  ASSERT_TRUE(server.ok()) << server.Log();
  // The flood: 4 paper-size sessions streamed as fast as the server acknowledges, on 4 streams.
  std::vector<ScriptedSession> flood;
  for (int i = 0; i < 4; ++i)
    flood.push_back(MakeScriptedSession(fmt::format("FLOOD-{}", i), fmt::format("flood-{}", i), true,
                                        static_cast<unsigned>(20 + i), 20000, 2160.0));
  const ScriptedSession quiet = MakeScriptedSession("QUIET-1", "quiet", true, 30, 2000, 200.0);
  std::atomic<int> flood_done{0};
  std::atomic<int> flood_done_when_quiet_finished{-1};
  std::vector<std::thread> flooders;
  for (int i = 0; i < 4; ++i)
    flooders.emplace_back([&, i] {
      auto stub = server.Stub();
      v1::OpenSessionRequest req;
      *req.mutable_header() = flood[static_cast<size_t>(i)].header;
      req.set_session_key(flood[static_cast<size_t>(i)].key);
      v1::OpenSessionResponse r;
      if (OpenSession(*stub, req, &r).ok()) {
        int64_t acked = 0;
        const auto& packets = flood[static_cast<size_t>(i)].packets;
        (void)SendPackets(*stub, r.session_id(), packets, 0, packets.size(), &acked);
      }
      ++flood_done;
    });
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  // The other station: a short session, opened, streamed and finished while the flood goes on.
  auto stub = server.Stub();
  v1::OpenSessionRequest req;
  *req.mutable_header() = quiet.header;
  req.set_session_key(quiet.key);
  v1::OpenSessionResponse r;
  ASSERT_TRUE(OpenSession(*stub, req, &r).ok());
  int64_t acked = 0;
  ASSERT_TRUE(SendPackets(*stub, r.session_id(), quiet.packets, 0, quiet.packets.size(), &acked).ok());
  v1::Calibration cal;
  ASSERT_TRUE(Finish(*stub, r.session_id(), &cal).ok());
  flood_done_when_quiet_finished = flood_done.load();
  for (auto& t : flooders) t.join();
  EXPECT_EQ(acked, static_cast<int64_t>(quiet.packets.size()));
  EXPECT_EQ(flood_done_when_quiet_finished.load(), 0) << "the quiet station waited for the flood to end";
}

int64_t RssKb(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  return -1;
}

TEST(HostileClients, FinishedSessionsGiveTheirMemoryBack) {
  // AddressSanitizer keeps freed memory in its quarantine (256 MB) on purpose: the RSS then measures that,
  // not the server, and 20 paper sessions take 7 minutes. The release build runs this test.
  if (kUnderSanitizer)
    GTEST_SKIP() << "RSS is not the server's own under AddressSanitizer; measured in the release build";
  ServerProcess server({.db = (TestTempDir() / "memory.db").string()});
  ASSERT_TRUE(server.ok()) << server.Log();
  auto stub = server.Stub();
  int64_t rss_after_2 = 0;
  for (int i = 0; i < 20; ++i) {
    const ScriptedSession s = MakeScriptedSession("MEMORY-1", fmt::format("memory-{}", i), true,
                                                  static_cast<unsigned>(50 + i), 20000, 2160.0);
    v1::OpenSessionRequest req;
    *req.mutable_header() = s.header;
    req.set_session_key(s.key);
    v1::OpenSessionResponse r;
    ASSERT_TRUE(OpenSession(*stub, req, &r).ok());
    int64_t acked = 0;
    ASSERT_TRUE(SendPackets(*stub, r.session_id(), s.packets, 0, s.packets.size(), &acked).ok());
    v1::Calibration cal;
    ASSERT_TRUE(Finish(*stub, r.session_id(), &cal).ok());
    if (i == 1) rss_after_2 = RssKb(server.pid());
  }
  const int64_t rss_after_20 = RssKb(server.pid());
  fmt::print("server RSS after 2 finished 36-minute sessions: {:.1f} MB, after 20: {:.1f} MB\n",
             rss_after_2 / 1e3, rss_after_20 / 1e3);
  EXPECT_LE(rss_after_20 - rss_after_2, 10 * 1024);
}

TEST(HostileClients, SigtermWithWatchersEndsThemAndExitsPromptly) {
  ServerProcess server({.db = (TestTempDir() / "sigterm.db").string(), .log_level = "debug"});
  ASSERT_TRUE(server.ok()) << server.Log();
  const ScriptedSession s = MakeScriptedSession("TERM-1", "term", true, 9);
  auto stub = server.Stub();
  v1::OpenSessionRequest req;
  *req.mutable_header() = s.header;
  req.set_session_key("term-1");
  v1::OpenSessionResponse r;
  ASSERT_TRUE(OpenSession(*stub, req, &r).ok());
  std::atomic<int> events{0}, ended{0};
  std::vector<std::thread> watchers;
  for (int w = 0; w < 4; ++w)
    watchers.emplace_back([&] {
      auto wstub = server.Stub();
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
      v1::WatchSessionRequest wr;
      wr.set_session_id(r.session_id());
      auto reader = wstub->WatchSession(&ctx, wr);
      v1::Progress p;
      while (reader->Read(&p)) ++events;
      const grpc::Status st = reader->Finish();
      if (st.error_code() == grpc::StatusCode::UNAVAILABLE) ++ended;
    });
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));  // idle watches: no event is resent
  EXPECT_EQ(events.load(), 4) << "one event each, none repeated while nothing changed";
  // Within systemd's stop timeout (90 s), with room for a sanitizer build on a loaded machine: a guard
  // against a stop that waits for its watches, not a measured time.
  constexpr int kExitWithin_s = 60;
  const int code = server.Stop(SIGTERM, std::chrono::seconds(kExitWithin_s));
  for (auto& t : watchers) t.join();
  EXPECT_EQ(code, 0) << "the server did not exit within " << kExitWithin_s << " s of SIGTERM; its log:\n"
                     << server.Log();
  EXPECT_EQ(ended.load(), 4) << "each watch ends with UNAVAILABLE \"stopping\"";
  EXPECT_EQ(events.load(), 8) << "and a final event";
}

TEST(HostileClients, StreamResumesByDataWithAnotherPacketSizeAndSaysWhatItWaitsFor) {
  const int port = FreeLoopbackPort();
  const std::string db = (TestTempDir() / "resume-size.db").string();
  sim::SimulationOptions o;
  o.scenario = sim::Scenario::kShort;
  o.seed = 77;
  o.serial = "RESUME-SIZE";
  auto station = sim::Station::Create(o);
  const format::SessionFile file = format::ToSessionFile(*station->Simulate(sim::BuiltInSky()), o);
  const std::string path = (TestTempDir() / "resume-size.jsonl").string();
  ASSERT_TRUE(format::WriteSessionFile(file, path).ok());
  auto written = format::ReadSessionFile(path);
  ASSERT_TRUE(written.ok());
  auto cal = IncrementalCalibration::Create(written->device);
  ASSERT_TRUE(ReplaySession(written->epochs, written->imu, *cal).ok());
  const auto offline = cal->Solve();
  ASSERT_TRUE(offline.ok());
  ServerProcess server({.db = db, .grpc_port = port});
  ASSERT_TRUE(server.ok()) << server.Log();
  const std::string address = "127.0.0.1:" + std::to_string(port);
  std::string out;
  // Part of it with packets of 1000 samples at the station's pace (a packet each 5 s of samples), the station
  // killed once the server has acknowledged a packet (waited for, not timed: a loaded machine may take
  // seconds to start it), then the rest with 7000.
  auto stub = server.Stub();
  const std::string pid_file = (TestTempDir() / "resume-size.pid").string();
  std::thread first_station([&] {
    std::string ignored;
    RunCli(fmt::format("stream {} --server {} --samples-per-packet 1000 --rate 200", path, address), &ignored,
           "timeout -s KILL 300 sh -c 'echo $$ >" + pid_file + "; exec \"$0\" \"$@\"' ");
  });
  v1::ListSessionsResponse list;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);  // a guard, not a time
  while (std::chrono::steady_clock::now() < deadline) {
    grpc::ClientContext ctx;
    list.Clear();
    if (stub->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok() && list.sessions_size() == 1 &&
        list.sessions(0).last_acknowledged_sequence() >= 1)
      break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  pid_t station_pid = 0;
  std::ifstream(pid_file) >> station_pid;
  if (station_pid > 0) kill(station_pid, SIGKILL);
  first_station.join();  // on every path (a joinable thread at the end of scope would abort the test program)
  ASSERT_GT(station_pid, 0) << "the first station never started";
  grpc::ClientContext ctx;
  ASSERT_TRUE(stub->ListSessions(&ctx, v1::ListSessionsRequest(), &list).ok());
  ASSERT_EQ(list.sessions_size(), 1);
  const int64_t first_part = list.sessions(0).last_acknowledged_sequence();
  EXPECT_GE(first_part, 1);
  ASSERT_LT(first_part, 20) << "the first station was to stop well before the end of its session";
  ASSERT_EQ(
      RunCli(fmt::format("stream {} --server {} --samples-per-packet 7000 --json", path, address), &out), 0)
      << out;
  EXPECT_NE(
      out.find(fmt::format("resuming session {} after packet {}", list.sessions(0).session_id(), first_part)),
      std::string::npos)
      << out.substr(0, 2000);
  const json doc = json::parse(out.substr(out.find('{')));
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(doc["beta_rad"][static_cast<size_t>(i)].get<double>(), offline->estimate.beta_rad[i], 1e-10);
  // On a server that does not answer, the command says what it waits for.
  ASSERT_EQ(
      RunCli(fmt::format("stream {} --server 127.0.0.1:1 --retries 1 --connect-timeout-s 1", path), &out), 4);
  EXPECT_NE(out.find("connecting to 127.0.0.1:1 (attempt 1 of 2)"), std::string::npos) << out;
  EXPECT_NE(out.find("connecting to 127.0.0.1:1 (attempt 2 of 2)"), std::string::npos) << out;
}

// RFC 9112's framing (issue 23, item 9): what a proxy in front could read as another request than the server
// does is refused 400 (413 for an impossible length) before the body is read, and the connection closed.
TEST(HostileClients, FramingAProxyCouldReadOtherwiseIsRefusedAtOnceAndTheConnectionClosed) {
  // A generous request timeout: an answer that comes is one that did not wait for the body.
  const std::string config = WriteConfig("framing.json", R"({"limits": {"http_request_timeout_s": 60}})");
  ServerProcess server({.db = (TestTempDir() / "framing.db").string(), .config = config});
  ASSERT_TRUE(server.ok()) << server.Log();
  const std::string head = "POST /v1/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n";
  const struct {
    const char* what;
    std::string headers;
    int status;
    const char* says;
  } cases[] = {
      {"two Content-Length", "Content-Length: 5\r\nContent-Length: 50\r\n", 400,
       "Content-Length is given more"},
      {"the same Content-Length twice", "Content-Length: 5\r\nContent-Length: 5\r\n", 400, "more than once"},
      {"Content-Length and Transfer-Encoding", "Content-Length: 5\r\nTransfer-Encoding: chunked\r\n", 400,
       "both Content-Length and Transfer-Encoding"},
      {"a space before the colon", "Transfer-Encoding : chunked\r\n", 400, "is not a token"},
      {"a coding besides chunked", "Transfer-Encoding: gzip, chunked\r\n", 400, "is not \\\"chunked\\\""},
      {"two Transfer-Encoding", "Transfer-Encoding: chunked\r\nTransfer-Encoding: chunked\r\n", 400,
       "Transfer-Encoding is given more"},
      {"a negative Content-Length", "Content-Length: -5\r\n", 400, "is not a number of bytes"},
      {"a Content-Length that is not a number", "Content-Length: 5, 5\r\n", 400, "is not a number of bytes"},
      {"an impossible Content-Length", "Content-Length: 99999999999999\r\n", 413, "is over"},
      {"a header line ending in a bare LF", "X-Note: a\nTransfer-Encoding: chunked\r\n", 400, "bare"},
  };
  for (const auto& c : cases) {
    RawConnection raw(server.http_port());
    ASSERT_TRUE(raw.connected());
    ASSERT_TRUE(raw.Send(head + c.headers + "\r\n"));  // the body never comes
    const std::string answer = raw.ReadAll();
    ASSERT_FALSE(answer.empty()) << c.what << ": no answer before the body";
    EXPECT_EQ(answer.rfind(fmt::format("HTTP/1.1 {}", c.status), 0), 0u) << c.what << ": " << answer;
    const std::string body = answer.substr(answer.find("\r\n\r\n") + 4);
    ExpectErrorBody(body, c.status == 413 ? "RESOURCE_EXHAUSTED" : "INVALID_ARGUMENT", c.what);
    const std::string says = std::string(c.says) == "bare" ? "LF without CR" : c.says;
    EXPECT_NE(body.find(says), std::string::npos) << c.what << ": " << body;
    EXPECT_NE(answer.find("Connection: close"), std::string::npos) << c.what << ": " << answer;
  }
  // A request framed right still works on a new connection.
  httplib::Client http("127.0.0.1", server.http_port());
  EXPECT_EQ(http.Get("/healthz")->status, 200);
}

int64_t StatusKb(pid_t pid, const char* key) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind(key, 0) == 0) return std::stoll(line.substr(std::strlen(key)));
  return -1;
}

// The tester's burst (issue 23, item 2): 16 REST bodies of ≈ 16 MB at once, three rounds. Beyond the budget
// of bodies in flight (limits.max_inflight_body_bytes, 64 MiB) they are refused 503 at once with a retry
// hint; those taken are parsed without a tenfold expansion; the peak stays under 1 GiB and the memory comes
// back.
TEST(HostileClients, ABurstOfLargeBodiesStaysWithinItsBudgetAndTheMemoryComesBack) {
  if (kUnderSanitizer)
    GTEST_SKIP() << "RSS is not the server's own under AddressSanitizer; measured in the release build";
  signal(SIGPIPE, SIG_IGN);  // a client whose connection the server closes sees an error, not the end
  ServerProcess server({.db = (TestTempDir() / "burst.db").string()});
  ASSERT_TRUE(server.ok()) << server.Log();
  const ScriptedSession s = MakeScriptedSession("BURST-1", "burst", true, 11);
  v1::OpenSessionRequest open;
  *open.mutable_header() = s.header;
  open.set_session_key("burst-1");
  httplib::Client setup("127.0.0.1", server.http_port());
  auto opened = setup.Post("/v1/sessions", ProtoJson(open), "application/json");
  ASSERT_TRUE(opened && opened->status == 200);
  const std::string id = json::parse(opened->body)["session_id"];
  // A packet of ≈ 2.7 M numbers: valid JSON, refused after its parse (over limits.max_samples_per_packet).
  std::string body = R"({"sequence": 1, "imu": {"first_k": 0, "rho_rad": [)";
  while (body.size() < (16u << 20) - 64) body += "1e-05,";
  body += "1e-05]}}";
  ASSERT_LT(body.size(), 16u << 20);
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  const int64_t idle_kb = StatusKb(server.pid(), "VmRSS:");
  std::map<int, int> answers;
  std::mutex mutex;
  for (int round = 0; round < 3; ++round) {
    std::vector<std::thread> clients;
    for (int i = 0; i < 16; ++i)
      clients.emplace_back([&] {
        httplib::Client http("127.0.0.1", server.http_port());
        http.set_read_timeout(60, 0);
        http.set_write_timeout(60, 0);
        auto r = http.Post("/v1/sessions/" + id + ":ingest", body, "application/json");
        std::lock_guard<std::mutex> lock(mutex);
        ++answers[r ? r->status : -1];
        if (r && r->status == 503) {
          EXPECT_EQ(r->get_header_value_count("Retry-After"), 1u);
          EXPECT_EQ(r->get_header_value("Retry-After"), "1");
          // The body's code is the status line's (Google's JSON error format), its name the refusal's.
          const json e = json::parse(r->body, nullptr, false);
          EXPECT_TRUE(e.is_object() && e["error"].value("code", 0) == 503 &&
                      e["error"].value("status", "") == "RESOURCE_EXHAUSTED")
              << r->body.substr(0, 300);
        }
      });
    for (auto& t : clients) t.join();
  }
  // The same over gRPC: 16 streams at once, each with one packet of ≈ 16 MB (2 M samples).
  v1::IngestRequest big;
  big.set_session_id(id);
  big.set_sequence(1);
  for (int i = 0; i < 1'900'000; ++i) big.mutable_imu()->add_rho_rad(1e-5);
  std::map<int, int> grpc_codes;
  for (int round = 0; round < 4; ++round) {
    if (round == 3)  // and once more, each over limits.max_message_bytes (gRPC itself refuses them)
      for (int i = 0; i < 1'000'000; ++i) big.mutable_imu()->add_rho_rad(1e-5);
    std::vector<std::thread> stations;
    for (int i = 0; i < 16; ++i)
      stations.emplace_back([&] {
        auto stub = server.Stub();
        grpc::ClientContext ctx;
        ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
        auto stream = stub->Ingest(&ctx);
        v1::IngestResponse ack;
        if (stream->Write(big)) (void)stream->Read(&ack);
        stream->WritesDone();
        const grpc::Status st = stream->Finish();
        std::lock_guard<std::mutex> lock(mutex);
        ++grpc_codes[static_cast<int>(st.error_code())];
      });
    for (auto& t : stations) t.join();
  }
  std::this_thread::sleep_for(std::chrono::seconds(6));  // the server trims its arenas every 5 s
  const int64_t peak_kb = StatusKb(server.pid(), "VmHWM:"), after_kb = StatusKb(server.pid(), "VmRSS:");
  fmt::print("burst of 3 × 16 bodies of {:.1f} MB: answers", body.size() / 1e6);
  for (const auto& [status, n] : answers) fmt::print(" {}×{}", n, status);
  fmt::print("; 3 × 16 gRPC packets of 15.2 MB and 16 of {:.1f} MB: codes", big.ByteSizeLong() / 1e6);
  for (const auto& [code, n] : grpc_codes) fmt::print(" {}×{}", n, code);
  fmt::print("; server RSS idle {} MiB, peak {} MiB, after {} MiB\n", idle_kb >> 10, peak_kb >> 10,
             after_kb >> 10);
  EXPECT_EQ(answers[-1], 0) << "a request went unanswered";
  EXPECT_EQ(grpc_codes[static_cast<int>(grpc::StatusCode::RESOURCE_EXHAUSTED)], 64)
      << "every packet refused: over limits.max_samples_per_packet, or over the budget";
  EXPECT_GT(answers[413], 0) << "no body was taken and parsed";
  EXPECT_LT(peak_kb, 1 << 20) << "the peak passed 1 GiB";
  EXPECT_LT(after_kb - idle_kb, 100 << 10) << "more than 100 MiB kept after the burst";
  // Nothing of it was stored; the server serves on.
  EXPECT_EQ(json::parse(setup.Get("/v1/sessions/" + id)->body)["last_acknowledged_sequence"], "0");
}

}  // namespace
}  // namespace astrocal::testing
