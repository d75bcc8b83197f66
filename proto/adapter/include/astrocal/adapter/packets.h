// A session as the packets a station sends (issue 4): in stream order (core/stream_order.h), each epoch in
// the packet before the IMU sample that closes its interval, at most samples_per_packet samples a packet, a
// new packet where an IMU block starts, sequence numbers from `from.next_sequence`.
#pragma once

#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include "astrocal/core/session_data.h"
#include "astrocal/v1/calibration.pb.h"

namespace astrocal::adapter {

// Where a session's stored data end (OpenSession answers it): the packets to send next start after them.
struct ResumePoint {
  std::optional<int64_t> after_sample_k;  // samples k ≤ this are stored
  std::optional<int64_t> after_epoch_n;   // epochs n ≤ this are stored
  int64_t next_sequence = 1;
};

std::vector<v1::IngestRequest> BuildPackets(const DeviceDescription& device,
                                            std::span<const EpochMeasurement> epochs,
                                            std::span<const ImuBlock> imu, int samples_per_packet,
                                            const ResumePoint& from = {});
// The session time of a packet's last datum (its last IMU sample, or its last epoch).
double PacketTime(const DeviceDescription& device, const v1::IngestRequest& packet);

}  // namespace astrocal::adapter
