#include "rest_gateway.h"

#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>

#include <charconv>
#include <cstdlib>
#include <nlohmann/json.hpp>

#include "astrocal/adapter/document_json.h"
#include "openapi.h"
#include "rest_json.h"
#include "rest_routes.h"
#include "rest_support.h"
#include "status_map.h"

namespace astrocal::server {

std::string ToJson(const google::protobuf::Message& message) {
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  options.always_print_primitive_fields = true;
  std::string out;
  (void)google::protobuf::util::MessageToJsonString(message, &out, options);
  return out;
}

void SendError(httplib::Response& res, const Status& st, int http_status) {
  res.status = http_status > 0 ? http_status : HttpStatus(st.code());
  if (const std::string after = RetryAfterHeader(st); !after.empty()) res.set_header("Retry-After", after);
  res.set_content(ErrorBody(st, res.status), "application/json");
}

void SendError(httplib::Response& res, int http_status, const std::string& code, const std::string& message) {
  res.status = http_status;
  res.set_content(ErrorBody(http_status, code, message), "application/json");
}

Result<int> ParseVersion(const std::string& text) {
  int version = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), version);
  if (ec != std::errc() || end != text.data() + text.size() || version < 1)
    return InvalidArgument("version " + Quoted(text) + " is not a version number (1, 2, …)")
        .WithField("version");
  return version;
}

std::vector<std::string> CookieValues(std::string_view header, std::string_view name) {
  std::vector<std::string> values;
  const auto trim = [](std::string_view v) {
    while (!v.empty() && (v.front() == ' ' || v.front() == '\t')) v.remove_prefix(1);
    while (!v.empty() && (v.back() == ' ' || v.back() == '\t')) v.remove_suffix(1);
    return v;
  };
  while (!header.empty()) {  // RFC 6265 §5.4: name=value pairs separated by "; "
    const size_t end = std::min(header.find(';'), header.size());
    const std::string_view pair = trim(header.substr(0, end));
    header.remove_prefix(end == header.size() ? end : end + 1);
    const size_t eq = pair.find('=');
    if (eq == std::string_view::npos || trim(pair.substr(0, eq)) != name) continue;
    std::string_view value = trim(pair.substr(eq + 1));
    if (value.size() >= 2 && value.front() == '"' && value.back() == '"')
      value = value.substr(1, value.size() - 2);
    if (!value.empty()) values.emplace_back(value);
  }
  return values;
}

namespace {

// The connection closes after a 401: a body is not read for an unknown caller.
bool EnterWith(const Authenticator& auth, std::optional<std::string> value, httplib::Response& res,
               Caller* caller, std::shared_ptr<StreamCaller>* stream_caller) {
  std::optional<std::string_view> authorization;
  if (value) authorization = *value;
  auto who = auth.Authenticate(authorization, HttpServer::PeerCertificateSubject());
  if (who.ok() && stream_caller)
    *stream_caller = std::make_shared<StreamCaller>(auth, value, HttpServer::PeerCertificateSubject(), *who);
  if (!who.ok()) {
    HttpServer::CloseConnectionAfterResponse();
    res.set_header("WWW-Authenticate", "Bearer");
    SendError(res, who.status());
    return false;
  }
  *caller = std::move(who).value();
  return true;
}

}  // namespace

bool Enter(const Authenticator& auth, const httplib::Request& req, httplib::Response& res, Caller* caller,
           std::shared_ptr<StreamCaller>* stream_caller) {
  std::optional<std::string> value;
  if (req.has_header("Authorization")) value = req.get_header_value("Authorization");
  return EnterWith(auth, std::move(value), res, caller, stream_caller);
}

bool EnterReport(const Authenticator& auth, const httplib::Request& req, httplib::Response& res,
                 Caller* caller) {
  if (req.has_header("Authorization") || !req.has_header("Cookie")) return Enter(auth, req, res, caller);
  // Every value of the cookie in every Cookie header, in turn: the first that names a caller (a browser may
  // send the cookies of several paths under one name, the most specific first).
  std::vector<std::string> tokens;
  for (size_t i = 0, n = req.get_header_value_count("Cookie"); i < n; ++i)
    for (std::string& t : CookieValues(req.get_header_value("Cookie", i), kReportTokenCookie))
      tokens.push_back("Bearer " + t);
  for (const std::string& t : tokens)
    if (auth.Authenticate(t, HttpServer::PeerCertificateSubject()).ok())
      return EnterWith(auth, t, res, caller, nullptr);
  return EnterWith(auth, tokens.empty() ? std::nullopt : std::optional<std::string>(tokens.front()), res,
                   caller, nullptr);
}

namespace {

// The proto3 JSON mapping, or a calibration's document (AnsweredAsDocument: the keys of `astrocal solve
// --json`, the header keys of a stored one, matrices 3×3), the one rendering the gRPC answer carries too.
template <typename M>
void Send(httplib::Response& res, const Result<M>& r) {
  if (!r.ok()) return SendError(res, r.status());
  if (!AnsweredAsDocument(*M::descriptor())) return res.set_content(ToJson(*r), "application/json");
  if constexpr (std::is_same_v<M, v1::Calibration>)
    if (!r->calibration_json().empty()) return res.set_content(r->calibration_json(), "application/json");
  res.set_content(adapter::DocumentJson(*r), "application/json");
}

// The errors cpp-httplib answers itself (no route, a malformed request, a body too large, a URI too long)
// get the same JSON body as the routes' own; a path of a route asked with another method is 405 with Allow.
httplib::Server::HandlerResponse OnError(const std::vector<RestRoute>& routes, const httplib::Request& req,
                                         httplib::Response& res) {
  if (!res.body.empty()) return httplib::Server::HandlerResponse::Unhandled;  // a route's own error
  if (res.status == 404) {
    std::string allow;
    for (const RestRoute& r : routes)
      if (MatchesTemplate(req.path, r.path) && allow.find(r.method) == std::string::npos)
        allow += (allow.empty() ? "" : ", ") + r.method;
    if (!allow.empty()) {
      res.set_header("Allow", allow);
      SendError(res, 405, "UNIMPLEMENTED",
                fmt::format("{} is not a method of {}: use {}", Quoted(req.method, 16), Quoted(req.path, 128),
                            allow));
      return httplib::Server::HandlerResponse::Handled;
    }
    std::string list;
    for (const RestRoute& r : routes) list += (list.empty() ? "" : ", ") + r.method + " " + r.path;
    SendError(res, 404, "NOT_FOUND",
              fmt::format("no route {} {}; the routes are {}", Quoted(req.method, 16), Quoted(req.path, 128),
                          list));
    return httplib::Server::HandlerResponse::Handled;
  }
  const int status = res.status;
  HttpServer::CloseConnectionAfterResponse();  // what follows a malformed request cannot be trusted
  std::string message;
  std::string code = "INVALID_ARGUMENT";
  switch (status) {
    case 400:
      message = "the request is not valid HTTP/1.1 (its request line or a header)";
      break;
    case 411:
      message = "a POST with a body needs Content-Length or Transfer-Encoding: chunked";
      break;
    case 413:
      code = "RESOURCE_EXHAUSTED";
      message = "the request body is over the limit (limits.max_message_bytes)";
      break;
    case 414:
      message = "the request URI is too long";
      break;
    default:
      code = status >= 500 ? "INTERNAL" : "INVALID_ARGUMENT";
      message =
          fmt::format("HTTP {} while answering {} {}", status, Quoted(req.method, 16), Quoted(req.path, 128));
  }
  SendError(res, status, code, message);
  return httplib::Server::HandlerResponse::Handled;
}

// The body of a POST, read with the limit whatever its transfer encoding; false (and the answer set) when it
// cannot be taken. A POST without a body is an empty body.
bool ReadBody(const httplib::Request& req, httplib::Response& res, const httplib::ContentReader& reader,
              size_t limit, BodyBudget& budget, BodyBudget::Share* share, std::string* body) {
  const bool chunked = req.get_header_value("Transfer-Encoding").find("chunked") != std::string::npos;
  if (!req.has_header("Content-Length") && !chunked) return true;
  const std::string type = req.get_header_value("Content-Type");
  const std::string media = type.substr(0, type.find(';'));
  const bool has_body = chunked || req.get_header_value("Content-Length") != "0";
  if (has_body && !media.empty() && media != "application/json") {
    HttpServer::CloseConnectionAfterResponse();
    SendError(res, 415, "INVALID_ARGUMENT",
              fmt::format("the body is {}: send JSON with Content-Type: application/json", Quoted(type, 64)));
    return false;
  }
  const auto over_budget = [&] {
    // A moment's refusal, not a body too large: 503 (its Retry-After from the status's hint).
    SendError(res,
              Status(StatusCode::kResourceExhausted,
                     fmt::format("the server is reading {} MiB of request bodies already, its budget "
                                 "(limits.max_inflight_body_bytes): send this request again in a moment",
                                 budget.limit() >> 20))
                  .WithReason(reason::kOverloaded, 1.0),
              503);
    return false;
  };
  *share = budget.Open();
  if (req.has_header("Content-Length") && !chunked) {
    // Its share is taken before a byte of it is read, and the body is read into one buffer of its size.
    // Digits only, within the limit: HttpServer::CheckFraming saw to it before the route ran.
    const uint64_t length = std::strtoull(req.get_header_value("Content-Length").c_str(), nullptr, 10);
    if (length <= limit) {
      if (!share->Grow(static_cast<int64_t>(length))) {
        // Read and dropped (no memory kept), so that the client reads the answer rather than a broken pipe.
        if (!reader([](const char*, size_t) { return true; })) HttpServer::CloseConnectionAfterResponse();
        return over_budget();
      }
      body->reserve(length);
    }
  }
  bool too_big = false, over = false;
  const bool read = reader([&](const char* data, size_t n) {
    if (body->size() + n > limit) {
      too_big = true;
      return false;
    }
    if (chunked && !share->Grow(static_cast<int64_t>(n))) {
      over = true;
      return false;
    }
    body->append(data, n);
    return true;
  });
  if (over) {
    HttpServer::CloseConnectionAfterResponse();  // a chunked body cut off: the rest of it cannot be trusted
    return over_budget();
  }
  if (too_big || res.status == 413) {
    HttpServer::CloseConnectionAfterResponse();
    SendError(res, 413, "RESOURCE_EXHAUSTED",
              fmt::format("the request body is over {} bytes (limits.max_message_bytes)", limit));
    return false;
  }
  if (!read) {
    HttpServer::CloseConnectionAfterResponse();
    if (HttpServer::RequestTimedOut())
      SendError(res, 408, "DEADLINE_EXCEEDED",
                "the request body did not arrive within limits.http_request_timeout_s: send it at once");
    else
      SendError(res, 400, "INVALID_ARGUMENT",
                "the request body could not be read (cut off, or malformed chunks)");
    return false;
  }
  return true;
}

// The request of a call, as the RPC's own message type.
template <typename M>
const M& RequestOf(const RpcCall& c) {
  return static_cast<const M&>(c.request);
}

}  // namespace

Status InstallRoutes(HttpServer& http, SessionManager& m, Metrics& metrics, const Authenticator& auth,
                     BodyBudget& budget) {
  const size_t limit = static_cast<size_t>(m.config().limits.max_message_bytes);
  auto served = ServedRoutes();
  if (!served.ok()) return served.status();
  // The description of every route this port answers, made once: a route without one stops the start.
  auto description = OpenApiJson(*served);
  if (!description.ok()) return description.status();
  ConsoleHandlers console = MakeConsoleHandlers(http, m, auth);

  // What answers each RPC over REST, once its request is bound (BindRequest) and its caller found.
  std::map<std::string, RpcHandler> rpcs = {
      {"OpenSession",
       [&m](RpcCall& c) { Send(c.res, m.Open(c.caller, RequestOf<v1::OpenSessionRequest>(c))); }},
      {"Ingest", [&m](RpcCall& c) { Send(c.res, m.Ingest(c.caller, RequestOf<v1::IngestRequest>(c))); }},
      {"FinishSession",
       [&m](RpcCall& c) {
         Send(c.res, m.Finish(c.caller, RequestOf<v1::FinishSessionRequest>(c).session_id()));
       }},
      {"CancelSession",
       [&m](RpcCall& c) {
         const auto& r = RequestOf<v1::CancelSessionRequest>(c);
         Send(c.res, m.Cancel(c.caller, r.session_id(), r.reason()));
       }},
      {"GetSession",
       [&m](RpcCall& c) { Send(c.res, m.Get(c.caller, RequestOf<v1::GetSessionRequest>(c).session_id())); }},
      {"GetSessionHistory",
       [&m](RpcCall& c) {
         Send(c.res, m.History(c.caller, RequestOf<v1::GetSessionHistoryRequest>(c).session_id()));
       }},
      {"ListSessions",
       [&m](RpcCall& c) { Send(c.res, m.List(c.caller, RequestOf<v1::ListSessionsRequest>(c))); }},
      {"GetCalibration",
       [&m](RpcCall& c) {
         const auto& r = RequestOf<v1::GetCalibrationRequest>(c);
         // A version (in the path, or ?version=) is 1, 2, …; none (0), the latest.
         if (r.version() != 0)
           if (auto v = ParseVersion(std::to_string(r.version())); !v.ok())
             return SendError(c.res, v.status());
         Send(c.res, m.GetCalibration(c.caller, r.serial(), r.version()));
       }},
      {"ListCalibrations",
       [&m](RpcCall& c) {
         Send(c.res, m.ListCalibrations(c.caller, RequestOf<v1::ListCalibrationsRequest>(c).serial()));
       }},
      {"GetTypeStatistics",
       [&m](RpcCall& c) {
         Send(c.res, m.GetTypeStatistics(c.caller, RequestOf<v1::GetTypeStatisticsRequest>(c)));
       }},
      {"WatchSession", console.watch_session},
  };

  // The routes beside the proto (BesideRoutes, rest_routes.cpp): /healthz (the gRPC health service's state:
  // NOT_SERVING, 503, with the reason when the database cannot be written), /metrics, and the console's.
  std::vector<BesideHandler> beside = {
      {BesideRoute("GET", "/healthz"),
       [&m](const httplib::Request&, httplib::Response& res) {
         const StorageHealth h = m.Health();
         nlohmann::json body = {{"status", h.writable ? "SERVING" : "NOT_SERVING"}};
         if (!h.writable) body["reason"] = h.reason;
         res.status = h.writable ? 200 : 503;
         res.set_content(body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace),
                         "application/json");
       }},
      {BesideRoute("GET", "/metrics"),
       [&m, &auth, &metrics](const httplib::Request& req, httplib::Response& res) {
         Caller caller;
         if (!Enter(auth, req, res, &caller)) return;
         if (Status st = m.Check(caller, Action::kReadMetrics, nullptr, "metrics"); !st.ok())
           return SendError(res, st);
         res.set_content(metrics.Render(), "text/plain; version=0.0.4");
       }},
      {BesideRoute("GET", "/openapi.json"),
       [description = std::make_shared<const std::string>(*std::move(description))](const httplib::Request&,
                                                                                    httplib::Response& res) {
         res.set_header("Cache-Control", "no-cache");
         res.set_content(*description, "application/json");
       }},
  };
  for (BesideHandler& b : console.routes) beside.push_back(std::move(b));

  auto routes = std::make_shared<std::vector<RestRoute>>();
  for (const RestRoute& r : *served) {
    if (r.rpc == nullptr) continue;  // beside the proto: below
    routes->push_back(r);
    const auto found = rpcs.find(r.rpc->name());
    if (found == rpcs.end() || !found->second)
      return Status(StatusCode::kInternal,
                    fmt::format("the REST route {} {} of {} has no handler in astrocal-server", r.method,
                                r.path, r.rpc->full_name()));
    const RpcHandler handler = found->second;
    // A watch's caller is checked again at each wake-up (a revoked token ends it); an Ingest over REST is one
    // body and one answer.
    const bool streaming = r.rpc->server_streaming() && !r.rpc->client_streaming();
    // The caller first (no body is read for an unknown one), then the body (when the route has one), the
    // path's checks, the request bound from body, path and query, and the RPC's handler.
    const auto call = [&auth, &budget, limit, r, handler, streaming](const httplib::Request& req,
                                                                     httplib::Response& res,
                                                                     const httplib::ContentReader* reader) {
      Caller caller;
      std::shared_ptr<StreamCaller> who;
      if (!Enter(auth, req, res, &caller, streaming ? &who : nullptr)) return;
      std::unique_ptr<google::protobuf::Message> request(
          google::protobuf::MessageFactory::generated_factory()->GetPrototype(r.rpc->input_type())->New());
      std::string body;
      BodyBudget::Share share;  // the body's share of the budget, until the answer is made
      if (reader != nullptr) {
        if (!ReadBody(req, res, *reader, limit, budget, &share, &body)) return;
        if (Status st = ParseRequestBody(body, request.get()); !st.ok()) return SendError(res, st);
      }
      const std::vector<std::string> values(req.matches.begin() + 1, req.matches.end());
      for (size_t i = 0; i < r.fields.size() && i < values.size(); ++i)
        if (r.fields[i] == "version")  // a calibration's version in a path: 1, 2, … (the report's words too)
          if (auto v = ParseVersion(values[i]); !v.ok()) return SendError(res, v.status());
      if (Status st = BindRequest(r, values, req.params, request.get()); !st.ok()) return SendError(res, st);
      RpcCall c{req, res, r, values, caller, who, *request};
      handler(c);
    };
    const std::string pattern = RoutePattern(r.path);
    if (r.body == "*" && (r.method == "POST" || r.method == "PUT" || r.method == "PATCH")) {
      const auto with_body = [call](const httplib::Request& req, httplib::Response& res,
                                    const httplib::ContentReader& reader) { call(req, res, &reader); };
      if (r.method == "POST") http.Post(pattern, with_body);
      if (r.method == "PUT") http.Put(pattern, with_body);
      if (r.method == "PATCH") http.Patch(pattern, with_body);
    } else if (r.body.empty() && (r.method == "GET" || r.method == "DELETE")) {
      const auto without_body = [call](const httplib::Request& req, httplib::Response& res) {
        call(req, res, nullptr);
      };
      if (r.method == "GET") http.Get(pattern, without_body);
      if (r.method == "DELETE") http.Delete(pattern, without_body);
    } else {
      return Status(StatusCode::kInternal,
                    fmt::format("the REST route {} {} of {}: {} with body {} is not served", r.method, r.path,
                                r.rpc->full_name(), r.method, Quoted(r.body)));
    }
  }
  // Each route beside the proto declared (BesideRoutes) and answered, once.
  for (const RestRoute& declared : BesideRoutes()) {
    const auto n = std::count_if(beside.begin(), beside.end(), [&](const BesideHandler& b) {
      return b.route.method == declared.method && b.route.path == declared.path;
    });
    if (n != 1)
      return Status(StatusCode::kInternal, fmt::format("the route {} {} beside the proto has {} handlers",
                                                       declared.method, declared.path, n));
  }
  for (BesideHandler& b : beside) {
    if (b.route.summary.empty())
      return Status(StatusCode::kInternal, fmt::format("the route {} {} beside the proto is not declared in "
                                                       "BesideRoutes (rest_routes.cpp)",
                                                       b.route.method, b.route.path));
    for (const RestRoute& r : *routes)
      if (r.method == b.route.method && RoutePattern(r.path) == RoutePattern(b.route.path))
        return Status(StatusCode::kInternal, fmt::format("the route {} {} beside the proto is {} {} too",
                                                         b.route.method, b.route.path, r.method, r.path));
    if (b.route.method != "GET")
      return Status(StatusCode::kInternal, "a route beside the proto is a GET: " + b.route.path);
    http.Get(RoutePattern(b.route.path), std::move(b.handler));
    routes->push_back(b.route);
  }

  http.set_error_handler(httplib::Server::HandlerWithResponse(
      [routes](const httplib::Request& req, httplib::Response& res) { return OnError(*routes, req, res); }));
  http.set_exception_handler([](const httplib::Request& req, httplib::Response& res, std::exception_ptr ep) {
    std::string what = "an unknown exception";
    try {
      if (ep) std::rethrow_exception(ep);
    } catch (const std::exception& e) {
      what = e.what();
    } catch (...) {
    }
    SendError(res, 500, "INTERNAL",
              fmt::format("{} {} failed: {} (a bug of astrocal-server: please report it)",
                          Quoted(req.method, 16), Quoted(req.path, 128), Quoted(what, 200)));
  });
  return Status::Ok();
}

}  // namespace astrocal::server
