// The unit the fuzz targets stream: a small synthetic two-axis session (tests/support/synthetic_session.h) at
// 10 Hz, six epochs of six stars over 24 s, turns about MF z, x and y between them. The targets open their
// session with its header and the seed generator (fuzz_make_corpus) writes its packets, so that the seeds
// are data of the very unit the targets expect: the fuzzer starts deep, with increments and the §6
// condition holding, instead of at "unknown camera".
#pragma once

#include <string>

#include "astrocal/v1/calibration.pb.h"
#include "synthetic_session.h"

namespace astrocal::fuzz {

const testing::SyntheticSession& FuzzSession();
// FuzzSession's device as the proto header a station opens its session with.
const v1::SessionHeader& FuzzHeader();
// The session id a REST path names in the targets (any id: the body must agree with it).
inline constexpr const char* kPathSessionId = "s-00000000000000f0";

// Stops the run with a message: a property of the service that does not hold is a finding like a crash.
[[noreturn]] void Fail(const std::string& target, const std::string& what);

}  // namespace astrocal::fuzz
