// REST on its own port (cpp-httplib): the Protobuf JSON mapping of the same messages, proto field names kept;
// the routes call the same SessionManager functions as the gRPC handlers.
#pragma once

// The session layer (and Eigen) first: httplib.h pulls in system headers whose macros break Eigen's.
#include "metrics.h"
#include "session_manager.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::server {

int HttpStatus(Code code);
void InstallRoutes(httplib::Server& http, SessionManager& manager, Metrics& metrics);

}  // namespace astrocal::server
