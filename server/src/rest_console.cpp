// The operator's console and what it reads beyond the JSON routes (issue 14):
// - GET /                      the console page (server/web/console.html, built into the binary);
// - GET /v1/sessions/{id}:watch  (WatchSession's annotated route) Server-Sent Events, one `data: <Progress
// JSON>` per change of the session,
//                              the first at once, the last when it leaves OPEN (then the stream ends);
// - GET /v1/sessions:watch     the same for every session the caller may see: at first each one's progress,
//                              then each change; it lasts until the client goes or the server stops;
// - GET /v1/calibrations/{serial}/report, …/versions/{v}/report   the calibration report as HTML, the page
//                              `astrocal report SERIAL` writes.
// A watch holds a connection: at most limits.max_event_streams at once (and never more than half of
// limits.max_http_connections), one more is answered 503. A comment line goes every 10 s while nothing
// changes, so that a client gone away is found and its connection freed.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <nlohmann/json.hpp>

#include "astrocal/report/report.h"
#include "rest_support.h"
#include "status_map.h"
#include "storage.h"

namespace astrocal::server {

std::string_view ConsolePage();  // console_page.cpp, generated

namespace {

using Clock = std::chrono::steady_clock;
constexpr auto kWaitSlice =
    std::chrono::milliseconds(500);  // a watch looks at the server stopping this often
constexpr auto kKeepAlive = std::chrono::seconds(10);

// What a watch may answer: text/event-stream (asked for, or anything).
bool AcceptsEventStream(const httplib::Request& req, httplib::Response& res) {
  if (!req.has_header("Accept")) return true;
  const std::string accept = req.get_header_value("Accept");
  if (accept.find("text/event-stream") != std::string::npos || accept.find("*/*") != std::string::npos ||
      accept.find("text/*") != std::string::npos)
    return true;
  SendError(res, 406, "INVALID_ARGUMENT",
            fmt::format("a watch answers Server-Sent Events and the request accepts only {}: send Accept: "
                        "text/event-stream (or read the session once with GET without :watch)",
                        Quoted(accept, 128)));
  return false;
}

// The watches open at once, against their limit.
class StreamSlots {
 public:
  explicit StreamSlots(int limit) : limit_(limit) {}
  bool Take() {
    if (++open_ <= limit_) return true;
    --open_;
    return false;
  }
  void Give() { --open_; }
  int limit() const { return limit_; }

 private:
  const int limit_;
  std::atomic<int> open_{0};
};

void RefuseStream(httplib::Response& res, const StreamSlots& slots) {
  res.set_header("Retry-After", "5");
  SendError(res, 503, "RESOURCE_EXHAUSTED",
            fmt::format("{} watches are open, the limit (limits.max_event_streams): close a console tab or "
                        "try again in a moment",
                        slots.limit()));
}

bool Write(httplib::DataSink& sink, const std::string& text) {
  return sink.write(text.data(), text.size());
}

std::string Event(const v1::Progress& p) {
  return "data: " + ToJson(p) + "\n\n";
}

// The response is an event stream whose provider writes what `step` returns each time it is called (an empty
// string: nothing yet); `step` sets *last when the stream is to end after what it returned.
template <typename Step>
void StartEventStream(httplib::Response& res, const HttpServer& http, std::shared_ptr<StreamSlots> slots,
                      Step step) {
  res.set_header("Cache-Control", "no-store");
  res.set_header("X-Accel-Buffering", "no");  // a proxy in front must not hold the events back
  auto quiet_since = std::make_shared<Clock::time_point>(Clock::now());
  res.set_chunked_content_provider(
      "text/event-stream",
      [&http, quiet_since, step](size_t, httplib::DataSink& sink) mutable {
        bool last = false;
        const std::string events = step(&last);
        if (last && events.rfind("event: error", 0) == 0) http.CountErrorEvent();
        if (!events.empty()) {
          if (!Write(sink, events)) return false;
          *quiet_since = Clock::now();
        } else if (http.stopping()) {
          last = true;
        } else if (Clock::now() - *quiet_since >= kKeepAlive) {
          if (!Write(sink, ": nothing new\n\n")) return false;  // a client gone away fails here
          *quiet_since = Clock::now();
        }
        if (last) sink.done();
        return true;
      },
      [slots](bool) { slots->Give(); });
}

std::string ErrorEvent(const Status& st) {
  return "event: error\ndata: " + ErrorBody(st) + "\n\n";
}

void SendReport(httplib::Response& res, const Result<v1::Calibration>& c) {
  if (!c.ok()) return SendError(res, c.status());
  const nlohmann::json doc = nlohmann::json::parse(c->calibration_json(), nullptr, false);
  if (doc.is_discarded() || !doc.is_object())
    return SendError(res,
                     Status(StatusCode::kInternal,
                            fmt::format("the stored document of unit {} version {} is not a JSON object: "
                                        "the database may be damaged",
                                        Quoted(c->serial(), 64), c->version())));
  report::ReportContext context;
  context.generated_utc = NowUtc();
  context.source = fmt::format("astrocal-server: unit {} version {} (session {})", c->serial(), c->version(),
                               c->session_id());
  res.set_header(
      "Content-Security-Policy",
      "default-src 'none'; style-src 'unsafe-inline'; img-src data:; base-uri 'none'; form-action 'none'; "
      "frame-ancestors 'self'");
  res.set_header("X-Content-Type-Options", "nosniff");
  res.set_header("Cache-Control", "no-store");  // a unit's report is read again, never from a cache
  res.set_content(report::RenderReportHtml(doc, context), "text/html; charset=utf-8");
}

}  // namespace

ConsoleHandlers MakeConsoleHandlers(HttpServer& http, SessionManager& m, const Authenticator& auth) {
  auto slots = std::make_shared<StreamSlots>(m.config().limits.event_streams_allowed());
  ConsoleHandlers out;

  // WatchSession: GET /v1/sessions/{session_id}:watch, the route of its annotation.
  out.watch_session = [&m, &http, slots](RpcCall& c) {
    if (!AcceptsEventStream(c.req, c.res)) return;
    const std::string id = static_cast<const v1::WatchSessionRequest&>(c.request).session_id();
    // An unknown session, or one the caller may not see, is an error answer, not a stream.
    if (auto first = m.Get(c.caller, id); !first.ok()) return SendError(c.res, first.status());
    if (!slots->Take()) return RefuseStream(c.res, *slots);
    auto seen = std::make_shared<uint64_t>(0);
    StartEventStream(c.res, http, slots, [&m, who = c.stream_caller, id, seen](bool* last) -> std::string {
      v1::Progress p;
      auto current = who->Current();  // a revoked token's watch ends within kWaitSlice
      if (!current.ok()) {
        *last = true;
        return ErrorEvent(current.status());
      }
      auto r = m.WaitForProgress(*current, id, seen.get(), kWaitSlice, &p);
      if (!r.ok()) {
        *last = true;
        return ErrorEvent(r.status());
      }
      if (*r == SessionManager::WaitResult::kTimeout) return {};
      *last = *r == SessionManager::WaitResult::kStopping || p.state() != v1::OPEN;
      return Event(p);
    });
  };

  // The page holds no data (each read it makes asks for the caller), so it is served to anyone.
  out.routes.push_back({BesideRoute("GET", "/"), [](const httplib::Request&, httplib::Response& res) {
                          res.set_header(
                              "Content-Security-Policy",
                              "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
                              "connect-src 'self'; img-src 'self' data: blob:; frame-src blob: data:; "
                              "base-uri 'none'; form-action 'none'; frame-ancestors 'none'");
                          res.set_header("X-Content-Type-Options", "nosniff");
                          res.set_header("Cache-Control", "no-cache");
                          const std::string_view page = ConsolePage();
                          res.set_content(page.data(), page.size(), "text/html; charset=utf-8");
                        }});

  out.routes.push_back(
      {BesideRoute("GET", "/v1/sessions:watch"),
       [&m, &auth, &http, slots](const httplib::Request& req, httplib::Response& res) {
         Caller caller;
         std::shared_ptr<StreamCaller> who;
         if (!Enter(auth, req, res, &caller, &who) || !AcceptsEventStream(req, res)) return;
         if (Status st = m.Check(caller, Action::kListSessions, nullptr, "watch of every session"); !st.ok())
           return SendError(res, st);
         if (!slots->Take()) return RefuseStream(res, *slots);
         auto cursor = std::make_shared<SessionManager::WatchCursor>();
         StartEventStream(res, http, slots, [&m, who, cursor](bool* last) -> std::string {
           std::vector<v1::Progress> changed;
           auto current = who->Current();
           if (!current.ok()) {
             *last = true;
             return ErrorEvent(current.status());
           }
           auto r = m.WaitForAnyProgress(*current, cursor.get(), kWaitSlice, &changed);
           if (!r.ok()) {
             *last = true;
             return ErrorEvent(r.status());
           }
           *last = *r == SessionManager::WaitResult::kStopping;
           std::string events;
           for (const v1::Progress& p : changed) events += Event(p);
           return events;
         });
       }});

  out.routes.push_back({BesideRoute("GET", "/v1/calibrations/{serial}/versions/{version}/report"),
                        [&m, &auth](const httplib::Request& req, httplib::Response& res) {
                          Caller caller;
                          if (!EnterReport(auth, req, res, &caller)) return;
                          auto version = ParseVersion(req.matches[2]);
                          if (!version.ok()) return SendError(res, version.status());
                          SendReport(res, m.GetCalibration(caller, req.matches[1], *version));
                        }});
  out.routes.push_back({BesideRoute("GET", "/v1/calibrations/{serial}/report"),
                        [&m, &auth](const httplib::Request& req, httplib::Response& res) {
                          Caller caller;
                          if (EnterReport(auth, req, res, &caller))
                            SendReport(res, m.GetCalibration(caller, req.matches[1], 0));
                        }});
  return out;
}

}  // namespace astrocal::server
