// The REST port's OpenAPI description (issue 26), made from the same routes the port registers
// (ServedRoutes, rest_routes.h) and from the proto: each annotated route's parameters, body and answer are
// its RPC's messages in the proto3 JSON mapping the port speaks (field names as in the proto, 64-bit integers
// as strings, enums by name), and the descriptions are the proto's own comments (calibration.proto compiled
// with its source info at build time and built into the server). `astrocal-server --openapi` prints it (the
// build writes build/<preset>/openapi.json with it) and the server answers it at GET /openapi.json.
#pragma once

#include <string>
#include <vector>

#include "rest_routes.h"

namespace astrocal::server {

// The description (OpenAPI 3.0.3) of `routes`, as JSON text. INTERNAL when a route's message or an answer's
// schema is unknown (a route added without its description: the server does not start with it).
Result<std::string> OpenApiJson(const std::vector<RestRoute>& routes);

}  // namespace astrocal::server
