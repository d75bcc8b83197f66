// The REST routes, declared once (issue 26): the service's are the google.api.http annotations on the RPCs of
// proto/astrocal/v1/calibration.proto, read from the descriptors when the server starts; the console's, the
// reports', /healthz and /metrics are declared beside them in the same form (rest_gateway.cpp,
// rest_console.cpp). From that one list the HTTP server's handlers are registered, a wrong method is answered
// 405 with Allow, and a 404 lists the routes.
#pragma once

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>

#include <map>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "astrocal/core/status.h"

namespace astrocal::server {

// The cookie a report route (and only it: RestRoute::takes_report_cookie) takes a token from when the
// request has no Authorization header: a report opened by its route in a new tab goes without the console's
// header. The console sets it for the one report it links, for ten minutes (Path= the report's route,
// Max-Age=600, SameSite=Strict); the report is read-only, so a cookie can do no more than read it.
inline constexpr char kReportTokenCookie[] = "astrocal_report_token";

struct RestRoute {
  std::string method;  // GET, POST, PUT, PATCH or DELETE
  std::string path;    // a path template of google.api.http: "/v1/sessions/{session_id}:ingest"
  // The RPC it answers; nullptr for a route beside the proto.
  const google::protobuf::MethodDescriptor* rpc = nullptr;
  std::string body;                 // the rule's body: "*" (the request message) or "" (none)
  std::vector<std::string> fields;  // the template's variables, in order
  // What the answer is, for the OpenAPI description (openapi.h): its media type, and the name of its schema
  // when it is not the RPC's response message ("" for an annotated route: the RPC's output type).
  std::string media_type = "application/json";
  std::string answer_schema;
  // A route beside the proto: its one-line summary and operationId, and whether it takes a caller (an
  // annotated route always does).
  std::string summary;
  std::string operation_id;
  bool needs_caller = true;
  // Answers beside 200 and the errors, with the same schema: /healthz's 503 (NOT_SERVING).
  std::vector<std::pair<int, std::string>> other_answers;  // {HTTP status, what it means}
  bool takes_report_cookie = false;  // the token may come as the report cookie (rest_support.h)
};

// astrocal.v1.CalibrationService, as calibration.proto declares it.
const google::protobuf::ServiceDescriptor& CalibrationServiceDescriptor();

// The bindings of `service`'s google.api.http options (each rule, then its additional_bindings), in the
// proto's order. INVALID_ARGUMENT naming the RPC for a rule this server cannot route: no pattern or a custom
// one, a variable with a sub-path ({name=shelves/*}), a variable that is not a string or integer field of the
// request, a body other than "*" or "".
Result<std::vector<RestRoute>> AnnotatedRoutes(const google::protobuf::ServiceDescriptor& service);

// The routes beside the proto, declared here once (rest_routes.cpp): the console's page (/), /healthz,
// /metrics, /openapi.json, the watch of every session and the calibration reports, each with its summary and
// media type. Their handlers are in rest_gateway.cpp and rest_console.cpp, each found by BesideRoute.
const std::vector<RestRoute>& BesideRoutes();
// The route of BesideRoutes with this method and template; a route with an empty summary when there is none
// (InstallRoutes refuses to start with it).
RestRoute BesideRoute(std::string method, std::string path);
// Whether an RPC's answer is rendered as a calibration document (adapter/document_json.h) rather than by the
// proto3 JSON mapping: a Calibration (FinishSession, GetCalibration) or a list of them (ListCalibrations).
bool AnsweredAsDocument(const google::protobuf::Descriptor& answer);
// Every route the REST port answers, in the order it registers them: the annotated routes (their answers
// described: a server stream as Server-Sent Events), then
// BesideRoutes().
Result<std::vector<RestRoute>> ServedRoutes();
// Whether a field can be given in a path or as a query parameter: a string, an integer or an enum, not
// repeated.
bool UrlBindable(const google::protobuf::FieldDescriptor& f);

// cpp-httplib's regular expression for a template: each {field} one path segment without ':' (the separator
// of a custom verb such as ":ingest"; ids, serials and versions have none), the rest literal.
std::string RoutePattern(std::string_view path_template);
// Whether `path` matches the template as RoutePattern's expression would.
bool MatchesTemplate(std::string_view path, std::string_view path_template);

// The request of an annotated route: the body's fields (already parsed into `request`, for a route with a
// body), then the path's values (in the order of route.fields: a value the body gives too must be the
// path's), then, for a route without a body, the query's parameters (each a string, integer or enum field of
// the request by its proto name, given once). INVALID_ARGUMENT naming the parameter and what is wrong.
Status BindRequest(const RestRoute& route, const std::vector<std::string>& path_values,
                   const std::multimap<std::string, std::string>& query, google::protobuf::Message* request);

}  // namespace astrocal::server
