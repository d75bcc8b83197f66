#include "rest_gateway.h"

#include <google/protobuf/util/json_util.h>

#include <charconv>
#include <nlohmann/json.hpp>

namespace astrocal::server {

namespace {

using google::protobuf::util::JsonParseOptions;
using google::protobuf::util::JsonPrintOptions;

void SendError(httplib::Response& res, const Outcome& o) {
  res.status = HttpStatus(o.code);
  res.set_content(nlohmann::json({{"error", {{"code", CodeName(o.code)}, {"message", o.message}}}}).dump(),
                  "application/json");
}

template <typename M>
bool Parse(const httplib::Request& req, httplib::Response& res, M* message) {
  JsonParseOptions options;
  options.ignore_unknown_fields = false;
  const auto st = google::protobuf::util::JsonStringToMessage(req.body, message, options);
  if (!st.ok()) {
    SendError(res, {Code::kInvalidArgument, "the request body is not a valid " + message->GetTypeName() +
                                                " in JSON: " + std::string(st.message())});
    return false;
  }
  return true;
}

template <typename M>
void Send(httplib::Response& res, const Answer<M>& a) {
  if (!a.outcome.ok()) return SendError(res, a.outcome);
  JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  options.always_print_primitive_fields = true;
  std::string out;
  (void)google::protobuf::util::MessageToJsonString(a.value, &out, options);
  res.set_content(out, "application/json");
}

// A calibration is answered with its stored document: the keys of `astrocal solve --json` plus serial,
// version, created_utc and session_id.
void SendCalibration(httplib::Response& res, const Answer<v1::Calibration>& a) {
  if (!a.outcome.ok()) return SendError(res, a.outcome);
  res.set_content(a.value.calibration_json(), "application/json");
}

}  // namespace

int HttpStatus(Code code) {
  switch (code) {
    case Code::kOk:
      return 200;
    case Code::kInvalidArgument:
      return 400;
    case Code::kFailedPrecondition:
      return 412;
    case Code::kNotFound:
      return 404;
    case Code::kAlreadyExists:
      return 409;
    case Code::kResourceExhausted:
      return 413;
    case Code::kUnavailable:
      return 503;
    case Code::kInternal:
      return 500;
  }
  return 500;
}

void InstallRoutes(httplib::Server& http, SessionManager& m, Metrics& metrics) {
  http.set_payload_max_length(static_cast<size_t>(m.limits().max_message_bytes));
  http.Post("/v1/sessions", [&](const httplib::Request& req, httplib::Response& res) {
    v1::OpenSessionRequest r;
    if (Parse(req, res, &r)) Send(res, m.Open(r));
  });
  http.Post(R"(/v1/sessions/([^/:]+):ingest)", [&](const httplib::Request& req, httplib::Response& res) {
    v1::IngestRequest r;
    if (!Parse(req, res, &r)) return;
    r.set_session_id(req.matches[1]);
    Send(res, m.Ingest(r));
  });
  http.Post(R"(/v1/sessions/([^/:]+):finish)", [&](const httplib::Request& req, httplib::Response& res) {
    SendCalibration(res, m.Finish(req.matches[1]));
  });
  http.Get(R"(/v1/sessions/([^/:]+))",
           [&](const httplib::Request& req, httplib::Response& res) { Send(res, m.Get(req.matches[1])); });
  http.Get("/v1/sessions", [&](const httplib::Request&, httplib::Response& res) { Send(res, m.List()); });
  http.Get(R"(/v1/calibrations/([^/]+)/versions/([^/]+))",
           [&](const httplib::Request& req, httplib::Response& res) {
             int version = 0;
             const std::string text = req.matches[2];
             const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), version);
             if (ec != std::errc() || end != text.data() + text.size() || version < 1)
               return SendError(res, {Code::kInvalidArgument,
                                      "version \"" + text + "\" is not a version number (1, 2, …)"});
             SendCalibration(res, m.GetCalibration(req.matches[1], version));
           });
  http.Get(R"(/v1/calibrations/([^/]+)/versions)", [&](const httplib::Request& req, httplib::Response& res) {
    Send(res, m.ListCalibrations(req.matches[1]));
  });
  http.Get(R"(/v1/calibrations/([^/]+))", [&](const httplib::Request& req, httplib::Response& res) {
    SendCalibration(res, m.GetCalibration(req.matches[1], 0));
  });
  // The same as the gRPC health service: NOT_SERVING (503) with the reason when the database cannot be
  // written.
  http.Get("/healthz", [&](const httplib::Request&, httplib::Response& res) {
    const StorageHealth h = m.Health();
    nlohmann::json body = {{"status", h.writable ? "SERVING" : "NOT_SERVING"}};
    if (!h.writable) body["reason"] = h.reason;
    res.status = h.writable ? 200 : 503;
    res.set_content(body.dump(), "application/json");
  });
  http.Get("/metrics", [&](const httplib::Request&, httplib::Response& res) {
    res.set_content(metrics.Render(), "text/plain; version=0.0.4");
  });
}

}  // namespace astrocal::server
