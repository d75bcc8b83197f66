// REST on its own port: the Protobuf JSON mapping of the same messages, proto field names kept; the routes
// are declared once, as google.api.http annotations in the proto, and call the same SessionManager functions
// as the gRPC handlers. Every error answers {"error": {"code",
// "message"}}: the routes' own, and those of the HTTP layer (unknown route 404, wrong method 405 with Allow,
// a body over limits.max_message_bytes 413 whatever its transfer encoding, a content type that is not JSON
// 415, a body that is not UTF-8 400, a request too slow 408, too many connections 503).
#pragma once

#include "body_budget.h"
#include "http_server.h"
#include "metrics.h"
#include "session_manager.h"

namespace astrocal::server {

// Each route but /healthz finds its caller (Authorization: Bearer, the client certificate) first: 401 without
// one, and the session layer answers 403 for what the caller's role may not do.
// A body's share of `budget` (limits.max_inflight_body_bytes) is taken before it is read: over it, 503 at
// once.
// The routes are the RPCs' google.api.http annotations (rest_routes.h) and those beside them; INTERNAL when
// an annotated RPC has no handler here (a proto changed without the server).
Status InstallRoutes(HttpServer& http, SessionManager& manager, Metrics& metrics, const Authenticator& auth,
                     BodyBudget& budget);

}  // namespace astrocal::server
