// The order of a session's data in a stream (SPEC §12), written once: every epoch comes before the IMU sample
// that closes its interval — the first sample k whose time t_k is after the epoch's — and the samples come in
// index order. The session file writer, the replay of a session and the packets a station sends all visit a
// session through ForEachInStreamOrder, so they cannot disagree.
#pragma once

#include <cstddef>
#include <functional>
#include <limits>
#include <span>

#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"

namespace astrocal {

struct StreamVisitor {
  // The epoch epochs[index].
  std::function<Status(size_t index)> on_epoch;
  // Samples imu[block].rho_rad[first … first + count − 1], consecutive; a run never crosses an epoch, the end
  // of its block, or max_run samples.
  std::function<Status(size_t block, size_t first, size_t count)> on_samples;
};

// Visits the session in stream order; stops at the first error a callback returns.
Status ForEachInStreamOrder(std::span<const EpochMeasurement> epochs, std::span<const ImuBlock> imu,
                            const ImuSpec& spec, const StreamVisitor& visit,
                            size_t max_run = std::numeric_limits<size_t>::max());

// The index of the first sample k ≥ from whose time is after t_s (the sample that closes an interval at t_s):
// the comparison the integrator makes (t_s < SampleTime(k)). kNoSample when t_s is past every index.
inline constexpr int64_t kNoSample = std::numeric_limits<int64_t>::max();
int64_t FirstSampleAfter(const ImuSpec& spec, double t_s, int64_t from);

}  // namespace astrocal
