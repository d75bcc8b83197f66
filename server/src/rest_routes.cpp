#include "rest_routes.h"

#include <fmt/format.h>

#include <algorithm>
#include <charconv>
#include <set>

#include "astrocal/v1/calibration.pb.h"
#include "google/api/annotations.pb.h"

namespace astrocal::server {

namespace {

using google::protobuf::FieldDescriptor;

// The method and path of one rule; false when it has no pattern this server routes.
bool PatternOf(const google::api::HttpRule& rule, std::string* method, std::string* path) {
  switch (rule.pattern_case()) {
    case google::api::HttpRule::kGet:
      *method = "GET", *path = rule.get();
      return true;
    case google::api::HttpRule::kPost:
      *method = "POST", *path = rule.post();
      return true;
    case google::api::HttpRule::kPut:
      *method = "PUT", *path = rule.put();
      return true;
    case google::api::HttpRule::kPatch:
      *method = "PATCH", *path = rule.patch();
      return true;
    case google::api::HttpRule::kDelete:
      *method = "DELETE", *path = rule.delete_();
      return true;
    default:
      return false;  // none, or a custom method
  }
}

}  // namespace

bool UrlBindable(const FieldDescriptor& f) {
  if (f.is_repeated()) return false;
  switch (f.cpp_type()) {
    case FieldDescriptor::CPPTYPE_STRING:
    case FieldDescriptor::CPPTYPE_INT32:
    case FieldDescriptor::CPPTYPE_INT64:
    case FieldDescriptor::CPPTYPE_UINT32:
    case FieldDescriptor::CPPTYPE_UINT64:
    case FieldDescriptor::CPPTYPE_ENUM:
      return true;
    default:
      return false;
  }
}

namespace {

// A template's variables; INVALID_ARGUMENT for a sub-path or an unclosed brace.
Result<std::vector<std::string>> TemplateFields(std::string_view path) {
  std::vector<std::string> fields;
  for (size_t open = path.find('{'); open != std::string_view::npos; open = path.find('{', open + 1)) {
    const size_t close = path.find('}', open);
    if (close == std::string_view::npos)
      return InvalidArgument(fmt::format("the path {} has a '{{' without its '}}'", Quoted(path, 128)));
    const std::string_view name = path.substr(open + 1, close - open - 1);
    if (name.empty() || name.find_first_of("=*/{") != std::string_view::npos)
      return InvalidArgument(
          fmt::format("the path {} has the variable {}: only {{field}}, one segment, is routed",
                      Quoted(path, 128), Quoted(name)));
    if (std::find(fields.begin(), fields.end(), name) != fields.end())
      return InvalidArgument(
          fmt::format("the path {} has the variable {} twice", Quoted(path, 128), Quoted(name)));
    fields.emplace_back(name);
  }
  return fields;
}

Result<RestRoute> RouteOf(const google::protobuf::MethodDescriptor& rpc, const google::api::HttpRule& rule) {
  RestRoute route;
  route.rpc = &rpc;
  const auto refuse = [&](const std::string& what) {
    return InvalidArgument(fmt::format("the REST rule of {}: {}", rpc.full_name(), what));
  };
  if (!PatternOf(rule, &route.method, &route.path)) return refuse("no GET, POST, PUT, PATCH or DELETE path");
  if (route.path.empty() || route.path.front() != '/') return refuse("the path does not start with '/'");
  if (rule.body() != "*" && !rule.body().empty())
    return refuse(
        fmt::format("the body is {}: only \"*\" (the request) or none is routed", Quoted(rule.body())));
  route.body = rule.body();
  if (!rule.response_body().empty())
    return refuse(fmt::format("the response body is {}: only the whole response is served",
                              Quoted(rule.response_body())));
  auto fields = TemplateFields(route.path);
  if (!fields.ok()) return refuse(fields.status().message());
  route.fields = *std::move(fields);
  for (const std::string& name : route.fields) {
    const FieldDescriptor* f = rpc.input_type()->FindFieldByName(name);
    if (f == nullptr || !UrlBindable(*f))
      return refuse(fmt::format("{} of the path is not a string or integer field of {}", Quoted(name),
                                rpc.input_type()->full_name()));
  }
  return route;
}

// The text of a path or query value into field `f` of `m`; INVALID_ARGUMENT naming `where` ("version in the
// path", "the query parameter page_size").
Status SetField(const FieldDescriptor& f, const std::string& value, const std::string& where,
                google::protobuf::Message* m) {
  const google::protobuf::Reflection* r = m->GetReflection();
  // A whole number of the field's type (n's), set by Reflection's `set`; the refusal when the text is not
  // one.
  const auto set_whole = [&](auto n, auto set) {
    const auto [end, ec] = std::from_chars(value.data(), value.data() + value.size(), n);
    if (ec != std::errc() || end != value.data() + value.size())
      return InvalidArgument(fmt::format("{} is {}: not a whole number", where, Quoted(value)));
    (r->*set)(m, &f, n);
    return Status::Ok();
  };
  using R = google::protobuf::Reflection;
  switch (f.cpp_type()) {
    case FieldDescriptor::CPPTYPE_STRING:
      r->SetString(m, &f, value);
      return Status::Ok();
    case FieldDescriptor::CPPTYPE_INT32:
      return set_whole(int32_t{0}, &R::SetInt32);
    case FieldDescriptor::CPPTYPE_INT64:
      return set_whole(int64_t{0}, &R::SetInt64);
    case FieldDescriptor::CPPTYPE_UINT32:
      return set_whole(uint32_t{0}, &R::SetUInt32);
    case FieldDescriptor::CPPTYPE_UINT64:
      return set_whole(uint64_t{0}, &R::SetUInt64);
    case FieldDescriptor::CPPTYPE_ENUM: {
      const google::protobuf::EnumValueDescriptor* e = f.enum_type()->FindValueByName(value);
      if (e == nullptr || e->number() == 0) {
        std::string names;
        for (int i = 0; i < f.enum_type()->value_count(); ++i)
          if (f.enum_type()->value(i)->number() != 0)
            names += (names.empty() ? "" : ", ") + f.enum_type()->value(i)->name();
        return InvalidArgument(fmt::format("{} is {}: not one of {}", where, Quoted(value), names));
      }
      r->SetEnum(m, &f, e);
      return Status::Ok();
    }
    default:
      return InvalidArgument(fmt::format("{} cannot be given in a URL", where));
  }
}

// The field's value as text, to compare a body's with a path's.
std::string TextOf(const FieldDescriptor& f, const google::protobuf::Message& m) {
  const google::protobuf::Reflection* r = m.GetReflection();
  switch (f.cpp_type()) {
    case FieldDescriptor::CPPTYPE_STRING:
      return r->GetString(m, &f);
    case FieldDescriptor::CPPTYPE_INT32:
      return std::to_string(r->GetInt32(m, &f));
    case FieldDescriptor::CPPTYPE_INT64:
      return std::to_string(r->GetInt64(m, &f));
    case FieldDescriptor::CPPTYPE_UINT32:
      return std::to_string(r->GetUInt32(m, &f));
    case FieldDescriptor::CPPTYPE_UINT64:
      return std::to_string(r->GetUInt64(m, &f));
    case FieldDescriptor::CPPTYPE_ENUM:
      return r->GetEnum(m, &f)->name();
    default:
      return "";
  }
}

}  // namespace

const google::protobuf::ServiceDescriptor& CalibrationServiceDescriptor() {
  return *v1::OpenSessionRequest::descriptor()->file()->FindServiceByName("CalibrationService");
}

Result<std::vector<RestRoute>> AnnotatedRoutes(const google::protobuf::ServiceDescriptor& service) {
  std::vector<RestRoute> routes;
  std::set<std::pair<std::string, std::string>> seen;
  for (int i = 0; i < service.method_count(); ++i) {
    const google::protobuf::MethodDescriptor& rpc = *service.method(i);
    if (!rpc.options().HasExtension(google::api::http)) continue;  // gRPC only
    const google::api::HttpRule& rule = rpc.options().GetExtension(google::api::http);
    std::vector<const google::api::HttpRule*> rules = {&rule};
    for (const google::api::HttpRule& more : rule.additional_bindings()) rules.push_back(&more);
    for (const google::api::HttpRule* r : rules) {
      auto route = RouteOf(rpc, *r);
      if (!route.ok()) return route.status();
      if (!seen.emplace(route->method, RoutePattern(route->path)).second)
        return InvalidArgument(fmt::format("the REST rule of {}: {} {} is a route of this service already",
                                           rpc.full_name(), route->method, route->path));
      routes.push_back(*std::move(route));
    }
  }
  return routes;
}

namespace {

RestRoute Beside(std::string method, std::string path, std::string operation_id, std::string summary,
                 std::string media_type, bool needs_caller, std::string answer_schema = "") {
  RestRoute route;
  route.method = std::move(method);
  route.path = std::move(path);
  if (auto fields = TemplateFields(route.path); fields.ok()) route.fields = *std::move(fields);
  route.operation_id = std::move(operation_id);
  route.summary = std::move(summary);
  route.media_type = std::move(media_type);
  route.needs_caller = needs_caller;
  route.answer_schema = std::move(answer_schema);
  return route;
}

RestRoute AlsoAnswering(RestRoute route, int status, std::string meaning) {
  route.other_answers.emplace_back(status, std::move(meaning));
  return route;
}

RestRoute TakingTheReportCookie(RestRoute route) {
  route.takes_report_cookie = true;
  return route;
}

}  // namespace

const std::vector<RestRoute>& BesideRoutes() {
  static const std::vector<RestRoute> routes = {
      AlsoAnswering(
          Beside(
              "GET", "/healthz", "Health",
              "Whether the server can take sessions: SERVING, or NOT_SERVING (503) with the reason when its "
              "database cannot be written (the gRPC health service's state).",
              "application/json", false, "Health"),
          503, "The database cannot be written"),
      Beside("GET", "/metrics", "Metrics",
             "The server's metrics in Prometheus' text format (README \"Metrics\"); needs the read_metrics "
             "permission.",
             "text/plain", true),
      Beside("GET", "/openapi.json", "OpenApi", "This description (OpenAPI 3.0), generated from the proto.",
             "application/json", false),
      Beside(
          "GET", "/", "Console",
          "The operator's console: one HTML page that watches the sessions and opens the reports (each read "
          "it makes asks for the caller's token).",
          "text/html", false),
      Beside("GET", "/v1/sessions:watch", "WatchSessions",
             "Every session's progress at each change, as Server-Sent Events (each event's data a Progress); "
             "needs the list_sessions permission.",
             "text/event-stream", true, "astrocal.v1.Progress"),
      TakingTheReportCookie(Beside("GET", "/v1/calibrations/{serial}/versions/{version}/report",
                                   "CalibrationVersionReport",
                                   "The report of one stored version of a unit's calibration, as HTML (the "
                                   "token may come as the astrocal_report_token cookie).",
                                   "text/html", true)),
      TakingTheReportCookie(Beside("GET", "/v1/calibrations/{serial}/report", "CalibrationReport",
                                   "The report of a unit's latest calibration, as HTML (the token may come "
                                   "as the astrocal_report_token cookie).",
                                   "text/html", true)),
  };
  return routes;
}

RestRoute BesideRoute(std::string method, std::string path) {
  for (const RestRoute& r : BesideRoutes())
    if (r.method == method && r.path == path) return r;
  RestRoute undeclared;
  undeclared.method = std::move(method);
  undeclared.path = std::move(path);
  return undeclared;
}

bool AnsweredAsDocument(const google::protobuf::Descriptor& answer) {
  if (&answer == v1::Calibration::descriptor()) return true;
  for (int i = 0; i < answer.field_count(); ++i)
    if (answer.field(i)->message_type() == v1::Calibration::descriptor()) return true;
  return false;
}

Result<std::vector<RestRoute>> ServedRoutes() {
  auto routes = AnnotatedRoutes(CalibrationServiceDescriptor());
  if (!routes.ok()) return routes.status();
  for (RestRoute& r : *routes) {
    if (r.rpc->server_streaming() && !r.rpc->client_streaming()) r.media_type = "text/event-stream";
  }
  for (const RestRoute& r : BesideRoutes()) routes->push_back(r);
  return routes;
}

std::string RoutePattern(std::string_view path_template) {
  std::string out;
  for (size_t i = 0; i < path_template.size(); ++i) {
    const char c = path_template[i];
    if (c == '{') {
      out += "([^/:]+)";
      i = path_template.find('}', i);
      if (i == std::string_view::npos) break;
    } else {
      if (std::string_view(R"(\^$.|?*+()[]{})").find(c) != std::string_view::npos) out += '\\';
      out += c;
    }
  }
  return out;
}

bool MatchesTemplate(std::string_view path, std::string_view path_template) {
  size_t p = 0, q = 0;
  while (q < path_template.size()) {
    if (path_template[q] == '{') {
      const size_t close = path_template.find('}', q);
      if (close == std::string_view::npos) return false;
      const size_t start = p;
      while (p < path.size() && path[p] != '/' && path[p] != ':') ++p;
      if (p == start) return false;
      q = close + 1;
    } else {
      if (p >= path.size() || path[p] != path_template[q]) return false;
      ++p;
      ++q;
    }
  }
  return p == path.size();
}

Status BindRequest(const RestRoute& route, const std::vector<std::string>& path_values,
                   const std::multimap<std::string, std::string>& query, google::protobuf::Message* request) {
  const google::protobuf::Descriptor* d = request->GetDescriptor();
  for (size_t i = 0; i < route.fields.size() && i < path_values.size(); ++i) {
    const FieldDescriptor* f = d->FindFieldByName(route.fields[i]);
    if (f == nullptr)
      return InvalidArgument(fmt::format("{} is not a field of {}", route.fields[i], d->name()))
          .WithField(route.fields[i]);
    // What the body gave (proto3: a field is present when it is not its default), to agree with the path.
    const bool given = request->GetReflection()->HasField(*request, f);
    const std::string body_value = TextOf(*f, *request);
    if (Status st = SetField(*f, path_values[i], fmt::format("{} in the path", f->name()), request); !st.ok())
      return std::move(st).WithField(f->name());
    if (given && body_value != TextOf(*f, *request))
      return InvalidArgument(fmt::format("{} {} in the body is not the path's ({})", f->name(),
                                         Quoted(body_value), Quoted(path_values[i])))
          .WithField(f->name());
  }
  if (!route.body.empty()) return Status::Ok();  // a route with a body takes no query parameters
  for (const auto& [name, value] : query) {
    const std::string where = fmt::format("the query parameter {}", name);
    if (query.count(name) > 1)
      return InvalidArgument(fmt::format("{} is given more than once", where)).WithField(name.substr(0, 128));
    const FieldDescriptor* f = d->FindFieldByName(name);
    const bool in_path = std::find(route.fields.begin(), route.fields.end(), name) != route.fields.end();
    if (f == nullptr || !UrlBindable(*f) || in_path) {
      std::string names;  // the ones it takes
      for (int i = 0; i < d->field_count(); ++i) {
        const FieldDescriptor* g = d->field(i);
        if (UrlBindable(*g) &&
            std::find(route.fields.begin(), route.fields.end(), g->name()) == route.fields.end())
          names += (names.empty() ? "" : ", ") + g->name();
      }
      return InvalidArgument(fmt::format("{} is not a query parameter of {} {} ({})", Quoted(name),
                                         route.method, route.path, names.empty() ? "it takes none" : names))
          .WithField(name.substr(0, 128));  // a client's name: bounded
    }
    if (Status st = SetField(*f, value, where, request); !st.ok()) return std::move(st).WithField(name);
  }
  return Status::Ok();
}

}  // namespace astrocal::server
