// A PostgreSQL cluster of the tests' own (issue 15): initdb and pg_ctl from Debian's postgresql in a fresh
// folder under /tmp, listening on 127.0.0.1 only, on a free port, with trust authentication for the user
// "astrocal"; stopped (immediate) and removed when the test process ends. PostgreSQL refuses to run as root,
// so under root the cluster runs as the unprivileged user "nobody" (runuser).
#pragma once

#include <string>

namespace astrocal::testing {

// libpq's URL of a new, empty database `name` in the process's cluster (started on first use); empty with
// *error when PostgreSQL cannot be started here.
std::string FreshPostgresDatabase(const std::string& name, std::string* error);

}  // namespace astrocal::testing
