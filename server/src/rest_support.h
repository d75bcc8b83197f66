// What the REST routes share (rest_gateway.cpp, rest_console.cpp): the caller of a request, the error body,
// the JSON of a message.
#pragma once

#include <google/protobuf/message.h>

#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "auth.h"
#include "http_server.h"
#include "rest_routes.h"
#include "session_manager.h"

namespace astrocal::server {

// The caller of a request, from its Authorization header and the connection's client certificate; false
// (and 401 set, the connection to close: a body is not read for an unknown caller) when there is none.
// A watch also gets the caller as it is checked again at every wake-up (stream_caller).
bool Enter(const Authenticator& auth, const httplib::Request& req, httplib::Response& res, Caller* caller,
           std::shared_ptr<StreamCaller>* stream_caller = nullptr);
// Enter for a report route: the Authorization header, else the first value of kReportTokenCookie that names a
// caller.
bool EnterReport(const Authenticator& auth, const httplib::Request& req, httplib::Response& res,
                 Caller* caller);
// The non-empty values of cookie `name` in one Cookie header's text, in order (spaces and tabs around names
// and values trimmed, a value's double quotes taken off: RFC 6265 §5.4 and §4.1.1).
std::vector<std::string> CookieValues(std::string_view header, std::string_view name);
// {"error": {"code", "message"}} with the HTTP status of the code.
// The answer's HTTP status is HttpStatus(st.code()), or http_status when given (the body's `code` says the
// same).
void SendError(httplib::Response& res, const Status& st, int http_status = 0);
void SendError(httplib::Response& res, int http_status, const std::string& code, const std::string& message);
// The Protobuf JSON mapping, proto field names kept, every field printed, on one line.
std::string ToJson(const google::protobuf::Message& message);
// A calibration version in a path ("1", "2", …).
Result<int> ParseVersion(const std::string& text);

// One REST call of an RPC (an annotated route, rest_routes.h): its caller found, its request bound from the
// body, the path and the query.
struct RpcCall {
  const httplib::Request& req;
  httplib::Response& res;
  const RestRoute& route;
  const std::vector<std::string>& path_values;  // in the order of route.fields
  const Caller& caller;
  std::shared_ptr<StreamCaller> stream_caller;  // a server-streaming RPC's: its token checked at each wake-up
  const google::protobuf::Message& request;     // the RPC's request message
};
using RpcHandler = std::function<void(RpcCall&)>;
// A route beside the proto and what answers it.
struct BesideHandler {
  RestRoute route;
  httplib::Server::Handler handler;
};

// The operator's console (rest_console.cpp, issue 14): WatchSession over REST as Server-Sent Events, and the
// routes beside the proto: the page at /, the watch of every session, the calibration reports as HTML.
struct ConsoleHandlers {
  RpcHandler watch_session;
  std::vector<BesideHandler> routes;
};
ConsoleHandlers MakeConsoleHandlers(HttpServer& http, SessionManager& manager, const Authenticator& auth);

}  // namespace astrocal::server
