// A session file as the packets a station sends (issue 4): in time order, each epoch in the packet before the
// IMU sample that closes its interval, at most samples_per_packet samples a packet, sequence numbers 1, 2, …
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "astrocal/format/session_file.h"
#include "astrocal/v1/calibration.pb.h"

namespace astrocal::cli {

// Where a session's stored data end (OpenSession answers it): the packets to send next start after them.
struct ResumePoint {
  std::optional<int64_t> after_sample_k;  // samples k ≤ this are stored
  std::optional<int64_t> after_epoch_n;   // epochs n ≤ this are stored
  int64_t next_sequence = 1;
};

std::vector<v1::IngestRequest> BuildPackets(const format::SessionFile& file, int samples_per_packet,
                                            const ResumePoint& from = {});
// The session time of a packet's last datum (its last IMU sample, or its last epoch).
double PacketTime(const DeviceDescription& device, const v1::IngestRequest& packet);
// "<serial>-<16 hex digits of a hash of the session's content>": the same file gives the same key.
std::string DefaultSessionKey(const format::SessionFile& file);

}  // namespace astrocal::cli
