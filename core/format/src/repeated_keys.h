// A key appears once in an object of a session file (SPEC §12, §14 "Bounds of the input"). simdjson's DOM
// lookup (at_key, operator[]) takes the first of two equal keys, other JSON readers the last: a record that
// says two things of one field would be two sessions, so it is refused.
#pragma once

#include <simdjson.h>

#include "astrocal/core/status.h"

namespace astrocal::format::internal {

// Ok, or InvalidArgument naming the record ("header", "epoch 14", "imu k=0", …), the way to the object that
// repeats a key (": camera 1", ": star 3", ": site", "[2]") and the key, e.g.
// `epoch 14: star 3: "sigma_arcsec" is given twice; …`. Every object of the record is looked at, at any
// depth.
Status NoRepeatedKeys(simdjson::dom::element record);

}  // namespace astrocal::format::internal
