#include "astrocal/adapter/grpc_runtime.h"

#include <absl/synchronization/mutex.h>

namespace astrocal::adapter {

void PrepareGrpcRuntime() {
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
}

}  // namespace astrocal::adapter
