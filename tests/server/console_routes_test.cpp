// The console's routes (issue 14) against a real server: the watches as Server-Sent Events, the reports as
// HTML, the page itself. The browser's view of them is tests/client/console_browser_test.cpp.
#include <google/protobuf/util/json_util.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

// Reads an event stream on its own thread: every event's data parsed, until the server ends the stream,
// `Stop()` is called or a minute passes (a guard against a hang, not a measured time).
class EventReader {
 public:
  EventReader(int port, std::string path, httplib::Headers headers = {})
      : http_("127.0.0.1", port), thread_([this, path = std::move(path), headers = std::move(headers)] {
          http_.set_read_timeout(60, 0);
          const auto until = Clock::now() + std::chrono::minutes(1);
          auto r = http_.Get(
              path, headers,
              [this](const httplib::Response& res) {
                std::lock_guard<std::mutex> lock(mutex_);
                status_ = res.status;
                content_type_ = res.get_header_value("Content-Type");
                return true;
              },
              [this, until](const char* data, size_t n) {
                std::lock_guard<std::mutex> lock(mutex_);
                buffer_.append(data, n);
                for (size_t end; (end = buffer_.find("\n\n")) != std::string::npos;) {
                  const std::string block = buffer_.substr(0, end);
                  buffer_.erase(0, end + 2);
                  raw_.push_back(block);
                  if (block.rfind("data: ", 0) == 0)
                    events_.push_back(
                        json::parse(block.substr(6), nullptr, false));  // discarded: a test fails
                }
                return !stop_ && Clock::now() < until;
              });
          std::lock_guard<std::mutex> lock(mutex_);
          ended_by_server_ = static_cast<bool>(r);
          done_ = true;
        }) {}
  ~EventReader() {
    Stop();
    if (thread_.joinable()) thread_.join();
  }
  // Closes the connection, as a browser tab that goes away.
  void Stop() {
    stop_ = true;
    http_.stop();
  }
  void Join() { thread_.join(); }
  // Waits (≤ 60 s) until `pred(events)` holds; whether it did.
  template <typename Pred>
  bool WaitFor(Pred pred) {
    const auto until = Clock::now() + std::chrono::seconds(60);
    while (Clock::now() < until) {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        if (pred(events_)) return true;
        if (done_) return false;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }
  // Waits (≤ 60 s) until the stream has ended; whether it did.
  bool WaitDone() {
    const auto until = Clock::now() + std::chrono::seconds(60);
    while (Clock::now() < until) {
      if (done()) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }
  std::vector<json> events() {
    std::lock_guard<std::mutex> lock(mutex_);
    return events_;
  }
  bool done() {
    std::lock_guard<std::mutex> lock(mutex_);
    return done_;
  }
  bool ended_by_server() {
    std::lock_guard<std::mutex> lock(mutex_);
    return ended_by_server_;
  }
  int status() {
    std::lock_guard<std::mutex> lock(mutex_);
    return status_;
  }
  std::string content_type() {
    std::lock_guard<std::mutex> lock(mutex_);
    return content_type_;
  }

 private:
  std::mutex mutex_;
  std::string buffer_, content_type_;
  std::vector<std::string> raw_;
  std::vector<json> events_;
  int status_ = 0;
  bool done_ = false, ended_by_server_ = false;
  std::atomic<bool> stop_{false};
  httplib::Client http_;
  std::thread thread_;
};

class ConsoleRoutes : public ::testing::Test {
 protected:
  void SetUp() override {
    server_ = std::make_unique<ServerProcess>(ServerOptions{.db = (TestTempDir() / "console.db").string()});
    ASSERT_TRUE(server_->ok());
    http_ = std::make_unique<httplib::Client>("127.0.0.1", server_->http_port());
    http_->set_read_timeout(60, 0);
  }
  // Opens a session of the short schedule over REST; its id.
  std::string Open(const Station& s, const std::string& key) {
    auto res = http_->Post("/v1/sessions", ProtoJson(OpenRequest(s, key)), "application/json");
    EXPECT_TRUE(res && res->status == 200) << (res ? res->body : "no answer");
    return res ? json::parse(res->body).value("session_id", "") : "";
  }
  void Ingest(const std::string& id, v1::IngestRequest p) {
    p.set_session_id(id);
    auto res = http_->Post("/v1/sessions/" + id + ":ingest", ProtoJson(p), "application/json");
    ASSERT_TRUE(res);
    ASSERT_EQ(res->status, 200) << res->body;
  }
  std::unique_ptr<ServerProcess> server_;
  std::unique_ptr<httplib::Client> http_;
};

int64_t Acked(const json& e) {
  return std::stoll(e.value("last_acknowledged_sequence", std::string("0")));
}

TEST_F(ConsoleRoutes, ASessionsWatchSendsEachChangeAndEndsWithTheCalibration) {
  const Station s = MakeStation(sim::Scenario::kShort, 5, "UNIT-SSE-1", 20000);
  const std::string id = Open(s, "sse-1");
  EventReader watch(server_->http_port(), "/v1/sessions/" + id + ":watch", {{"Accept", "text/event-stream"}});
  ASSERT_TRUE(watch.WaitFor([](const auto& e) { return !e.empty(); }));  // the first event at once
  EXPECT_EQ(watch.status(), 200);
  EXPECT_EQ(watch.content_type().rfind("text/event-stream", 0), 0u) << watch.content_type();
  EXPECT_EQ(watch.events()[0]["state"], "OPEN");
  EXPECT_EQ(Acked(watch.events()[0]), 0);
  for (const v1::IngestRequest& p : s.packets) {
    Ingest(id, p);
    // Each acknowledgement is seen before the next packet goes: one event per change, none lost.
    ASSERT_TRUE(watch.WaitFor([&](const auto& e) { return Acked(e.back()) == p.sequence(); }))
        << p.sequence();
  }
  auto fin = http_->Post("/v1/sessions/" + id + ":finish", "", "application/json");
  ASSERT_TRUE(fin && fin->status == 200);
  ASSERT_TRUE(watch.WaitFor([](const auto& e) { return e.back()["state"] == "CALIBRATED"; }));
  ASSERT_TRUE(watch.WaitDone());
  EXPECT_TRUE(watch.ended_by_server()) << "the watch of a finished session ends by itself";
  const auto events = watch.events();
  for (size_t i = 1; i < events.size(); ++i) EXPECT_GE(Acked(events[i]), Acked(events[i - 1])) << i;
  // The last event's estimate is the stored calibration's β.
  const json stored = json::parse(http_->Get("/v1/calibrations/UNIT-SSE-1")->body);
  const json& beta = events.back()["estimate"]["beta_deg"];
  ASSERT_EQ(beta.size(), 3u);
  for (int i = 0; i < 3; ++i) EXPECT_DOUBLE_EQ(beta[i].get<double>(), stored["beta_deg"][i].get<double>());
  EXPECT_TRUE(events.back()["condition"]["holds"].get<bool>());
  EXPECT_DOUBLE_EQ(events.back()["condition"]["min_eigenvalue_ratio"].get<double>(), 1e-3);
}

TEST_F(ConsoleRoutes, TheWatchOfEverySessionSeesNewSessionsAndTheirEnds) {
  EventReader all(server_->http_port(), "/v1/sessions:watch");
  const Station a = MakeStation(sim::Scenario::kShort, 6, "UNIT-SSE-A", 50000);
  const Station b = MakeStation(sim::Scenario::kShort, 7, "UNIT-SSE-B", 50000);
  const std::string ia = Open(a, "all-a"), ib = Open(b, "all-b");
  for (const auto& p : a.packets) Ingest(ia, p);
  Ingest(ib, b.packets[0]);
  ASSERT_TRUE(http_->Post("/v1/sessions/" + ia + ":finish", "", "application/json")->status == 200);
  ASSERT_TRUE(
      http_->Post("/v1/sessions/" + ib + ":cancel", R"({"reason": "stand fault"})", "application/json")
          ->status == 200);
  const auto last_of = [](const std::vector<json>& events, const std::string& id) {
    json last;
    for (const json& e : events)
      if (e["session_id"] == id) last = e;
    return last;
  };
  ASSERT_TRUE(all.WaitFor([&](const auto& e) {
    return last_of(e, ia).value("state", "") == "CALIBRATED" &&
           last_of(e, ib).value("state", "") == "CANCELLED";
  }));
  EXPECT_EQ(last_of(all.events(), ib)["state_reason"], "stand fault");
  EXPECT_EQ(Acked(last_of(all.events(), ia)), static_cast<int64_t>(a.packets.size()));
  EXPECT_FALSE(all.done()) << "the watch of every session lasts";
  // A watcher that comes later gets every session at once (oldest first; these two opened in one second),
  // each as it is now.
  EventReader later(server_->http_port(), "/v1/sessions:watch");
  ASSERT_TRUE(later.WaitFor([](const auto& e) { return e.size() >= 2; }));
  const auto now = later.events();
  EXPECT_EQ(last_of(now, ia)["state"], "CALIBRATED");
  EXPECT_EQ(last_of(now, ib)["state"], "CANCELLED");
}

TEST_F(ConsoleRoutes, AWatchSaysWhatIsWrongInsteadOfStreaming) {
  const Station s = MakeStation(sim::Scenario::kShort, 8, "UNIT-SSE-2", 50000);
  const std::string id = Open(s, "sse-2");
  auto res = http_->Get("/v1/sessions/" + id + ":watch", {{"Accept", "application/json"}});
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 406);
  EXPECT_NE(res->body.find("Accept: text/event-stream"), std::string::npos) << res->body;
  res = http_->Get("/v1/sessions/s-nobody:watch");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 404);
  EXPECT_NE(res->body.find("s-nobody"), std::string::npos) << res->body;
  res = http_->Post("/v1/sessions:watch", "", "application/json");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 405);
  EXPECT_EQ(res->get_header_value("Allow"), "GET");
}

TEST(ConsoleRoutesLimits, WatchesBeyondTheLimitAre503AndAStoppingServerEndsThem) {
  const auto dir = TestTempDir();
  const std::string config = (dir / "watch-limit.json").string();
  std::ofstream(config) << R"({"limits": {"max_event_streams": 2}})";
  ServerProcess server({.db = (dir / "watch-limit.db").string(), .config = config});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  const Station s = MakeStation(sim::Scenario::kShort, 9, "UNIT-SSE-3", 50000);
  auto open = http.Post("/v1/sessions", ProtoJson(OpenRequest(s, "limit")), "application/json");
  ASSERT_TRUE(open && open->status == 200);
  const std::string id = json::parse(open->body)["session_id"];
  EventReader one(server.http_port(), "/v1/sessions:watch");
  EventReader two(server.http_port(), "/v1/sessions/" + id + ":watch");
  ASSERT_TRUE(one.WaitFor([](const auto& e) { return !e.empty(); }));
  ASSERT_TRUE(two.WaitFor([](const auto& e) { return !e.empty(); }));
  auto third = http.Get("/v1/sessions:watch");
  ASSERT_TRUE(third);
  EXPECT_EQ(third->status, 503);
  EXPECT_NE(third->body.find("limits.max_event_streams"), std::string::npos) << third->body;
  EXPECT_EQ(third->get_header_value("Retry-After"), "5");
  // A watch that ends gives its place back.
  one.Stop();
  one.Join();
  bool freed = false;
  for (int i = 0; i < 200 && !freed; ++i) {  // the server notices at its next write (≤ 10 s)
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    httplib::Client probe("127.0.0.1", server.http_port());
    std::string first;
    (void)probe.Get("/v1/sessions:watch", [&](const char* d, size_t n) {
      first.append(d, n);
      return false;
    });
    freed = first.rfind("data: ", 0) == 0;
  }
  EXPECT_TRUE(freed) << "the place of a closed watch was not given back";
  // SIGTERM: the open session's watch gets its final event and ends; the server does not wait for it.
  EXPECT_EQ(server.Stop(SIGTERM), 0);
  ASSERT_TRUE(two.WaitDone());
  EXPECT_EQ(two.events().back()["session_id"], id);
}

TEST_F(ConsoleRoutes, TheReportOfAStoredCalibrationIsThePageOfTheCommandLine) {
  const Station s = MakeStation(sim::Scenario::kShort, 10, "UNIT-REPORT", 50000);
  const std::string id = Open(s, "report-1");
  for (const auto& p : s.packets) Ingest(id, p);
  ASSERT_EQ(http_->Post("/v1/sessions/" + id + ":finish", "", "application/json")->status, 200);
  auto latest = http_->Get("/v1/calibrations/UNIT-REPORT/report");
  auto v1 = http_->Get("/v1/calibrations/UNIT-REPORT/versions/1/report");
  ASSERT_TRUE(latest && v1);
  ASSERT_EQ(latest->status, 200) << latest->body;
  ASSERT_EQ(v1->status, 200);
  EXPECT_EQ(latest->get_header_value("Content-Type"), "text/html; charset=utf-8");
  EXPECT_NE(latest->get_header_value("Content-Security-Policy").find("default-src 'none'"),
            std::string::npos);
  for (const std::string& page : {latest->body, v1->body}) {
    EXPECT_NE(page.find("Calibration report — unit UNIT-REPORT"), std::string::npos);
    EXPECT_NE(page.find("unit UNIT-REPORT version 1 (session " + id + ")"), std::string::npos);
    EXPECT_NE(page.find("<svg"), std::string::npos);
    EXPECT_EQ(page.find("src=\"http"), std::string::npos) << "the report loads nothing from elsewhere";
  }
  // β in the header as the document has it (the report prints degrees with six decimals).
  const json doc = json::parse(http_->Get("/v1/calibrations/UNIT-REPORT")->body);
  char psi[32];
  std::snprintf(psi, sizeof psi, "%.6f", doc["beta_deg"][0].get<double>());
  EXPECT_NE(latest->body.find(psi), std::string::npos) << psi;
  EXPECT_EQ(http_->Get("/v1/calibrations/UNIT-REPORT/versions/2/report")->status, 404);
  EXPECT_EQ(http_->Get("/v1/calibrations/UNIT-REPORT/versions/x/report")->status, 400);
  EXPECT_EQ(http_->Get("/v1/calibrations/NOBODY/report")->status, 404);
}

TEST_F(ConsoleRoutes, TheConsoleIsOnePageThatLoadsNothingFromElsewhere) {
  auto page = http_->Get("/");
  ASSERT_TRUE(page);
  ASSERT_EQ(page->status, 200);
  EXPECT_EQ(page->get_header_value("Content-Type"), "text/html; charset=utf-8");
  const std::string csp = page->get_header_value("Content-Security-Policy");
  EXPECT_NE(csp.find("default-src 'none'"), std::string::npos) << csp;
  EXPECT_NE(csp.find("connect-src 'self'"), std::string::npos) << csp;
  // No address of another place, no external script, style or image.
  EXPECT_EQ(page->body.find("http://"), std::string::npos) << "an absolute URL in the page";
  EXPECT_EQ(page->body.find("https://"), std::string::npos) << "an absolute URL in the page";
  for (const std::string tag : {"<script", "<link", "<img"})
    for (size_t at = page->body.find(tag); at != std::string::npos; at = page->body.find(tag, at + 1)) {
      const std::string element = page->body.substr(at, page->body.find('>', at) - at);
      EXPECT_EQ(element.find("src="), std::string::npos) << element;
      EXPECT_EQ(element.find("href="), std::string::npos) << element;
    }
  for (const char* route : {"/v1/sessions:watch", ":watch", "/versions", "/report"})
    EXPECT_NE(page->body.find(route), std::string::npos) << route;
}

}  // namespace
}  // namespace astrocal::testing
