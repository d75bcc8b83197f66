// A simulated session as a session file: the station's data plus a `truth` record (SPEC §12).
#pragma once

#include "astrocal/format/session_file.h"
#include "astrocal/sim/station.h"

namespace astrocal::cli {

format::SessionFile ToSessionFile(const sim::SimulatedSession& simulated,
                                   const sim::SimulationOptions& options);

// The sky of the built-in catalogue, parsed once per process.
const sim::SkyIndex& BuiltInSky();

}  // namespace astrocal::cli
