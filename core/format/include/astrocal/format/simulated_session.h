// A simulated session as a session file (SPEC §12): the station's data plus a `truth` record (β, C_VF^MF,
// the cameras' true α, the gyro's M_G and Δb, the turn times and every epoch's true attitude).
#pragma once

#include "astrocal/format/session_file.h"
#include "astrocal/sim/station.h"

namespace astrocal::format {

SessionFile ToSessionFile(const sim::SimulatedSession& simulated, const sim::SimulationOptions& options);

}  // namespace astrocal::format
