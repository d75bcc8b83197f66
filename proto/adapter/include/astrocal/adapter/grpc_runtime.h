// What every program of the project that runs gRPC sets first (the server, the operator's client, the load
// generator).
#pragma once

namespace astrocal::adapter {

// Debian's abseil is built without NDEBUG, so absl::Mutex (every lock inside gRPC) keeps a global graph of
// which lock was taken while holding which, and aborts the process on a cycle it believes it saw. Measured
// at 1 000 stations that bookkeeping was ≈ 3 % of the server's CPU (docs/PERFORMANCE.md); the project's own
// locks have their order written down (docs/DESIGN.md "Threads and locks") and checked under ThreadSanitizer.
void PrepareGrpcRuntime();

}  // namespace astrocal::adapter
