#include "astrocal/adapter/packets.h"

#include <algorithm>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/stream_order.h"

namespace astrocal::adapter {

std::vector<v1::IngestRequest> BuildPackets(const DeviceDescription& device,
                                            std::span<const EpochMeasurement> epochs,
                                            std::span<const ImuBlock> imu, int samples_per_packet,
                                            const ResumePoint& from) {
  const size_t per_packet = static_cast<size_t>(std::max(samples_per_packet, 1));
  std::vector<v1::IngestRequest> out;
  v1::IngestRequest current;
  size_t in_packet = 0;
  std::optional<size_t> current_block;
  const auto flush = [&] {
    if (current.epochs_size() == 0 && current.imu().rho_rad_size() == 0) return;
    current.set_sequence(from.next_sequence + static_cast<int64_t>(out.size()));
    out.push_back(std::move(current));
    current = v1::IngestRequest();
    in_packet = 0;
  };
  StreamVisitor visit;
  visit.on_epoch = [&](size_t e) {
    if (from.after_epoch_n && epochs[e].n <= *from.after_epoch_n) return Status::Ok();  // stored already
    if (in_packet > 0) flush();  // an epoch goes before the samples that follow it
    *current.add_epochs() = ToProto(epochs[e], device);
    return Status::Ok();
  };
  visit.on_samples = [&](size_t b, size_t first, size_t count) {
    const ImuBlock& block = imu[b];
    if (current_block != b && in_packet > 0) flush();  // a new block starts a new packet (its first_k jumps)
    current_block = b;
    for (size_t i = first; i < first + count; ++i) {
      const int64_t k = block.first_k + static_cast<int64_t>(i);
      if (from.after_sample_k && k <= *from.after_sample_k) continue;  // stored already
      if (in_packet >= per_packet) flush();
      AppendToProto(k, &block.rho_rad[i], 1, current.mutable_imu());
      ++in_packet;
    }
    return Status::Ok();
  };
  (void)ForEachInStreamOrder(epochs, imu, device.imu, visit);
  flush();
  return out;
}

double PacketTime(const DeviceDescription& device, const v1::IngestRequest& p) {
  if (p.imu().rho_rad_size() >= 3)
    return device.imu.SampleTime(p.imu().first_k() + p.imu().rho_rad_size() / 3 - 1);
  return p.epochs_size() > 0 ? p.epochs(p.epochs_size() - 1).t_s() : 0.0;
}

}  // namespace astrocal::adapter
