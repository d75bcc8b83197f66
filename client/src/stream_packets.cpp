#include "stream_packets.h"

#include <fmt/format.h>

#include <cstring>

#include "astrocal/adapter/convert.h"

namespace astrocal::cli {

std::vector<v1::IngestRequest> BuildPackets(const format::SessionFile& f, int samples_per_packet,
                                            const ResumePoint& from) {
  std::vector<v1::IngestRequest> out;
  const ImuSpec& imu = f.device.imu;
  size_t next_epoch = 0;
  if (from.after_epoch_n)
    while (next_epoch < f.epochs.size() && f.epochs[next_epoch].n <= *from.after_epoch_n) ++next_epoch;
  v1::IngestRequest current;
  int in_packet = 0;
  const auto flush = [&] {
    if (current.epochs_size() == 0 && current.imu().rho_rad_size() == 0) return;
    current.set_sequence(from.next_sequence + static_cast<int64_t>(out.size()));
    out.push_back(std::move(current));
    current = v1::IngestRequest();
    in_packet = 0;
  };
  for (const ImuBlock& b : f.imu) {
    if (in_packet > 0) flush();  // a new block starts a new packet (its first_k jumps)
    for (size_t i = 0; i < b.rho_rad.size(); ++i) {
      const int64_t k = b.first_k + static_cast<int64_t>(i);
      if (from.after_sample_k && k <= *from.after_sample_k) continue;  // stored already
      if (next_epoch < f.epochs.size() && f.epochs[next_epoch].t_s < imu.SampleTime(k)) {
        if (in_packet > 0) flush();
        while (next_epoch < f.epochs.size() && f.epochs[next_epoch].t_s < imu.SampleTime(k))
          *current.add_epochs() = adapter::ToProto(f.epochs[next_epoch++], f.device);
      }
      if (in_packet >= samples_per_packet) flush();
      adapter::AppendToProto(k, &b.rho_rad[i], 1, current.mutable_imu());
      ++in_packet;
    }
  }
  flush();
  while (next_epoch < f.epochs.size())
    *current.add_epochs() = adapter::ToProto(f.epochs[next_epoch++], f.device);
  flush();
  return out;
}

double PacketTime(const DeviceDescription& device, const v1::IngestRequest& p) {
  if (p.imu().rho_rad_size() >= 3)
    return device.imu.SampleTime(p.imu().first_k() + p.imu().rho_rad_size() / 3 - 1);
  return p.epochs_size() > 0 ? p.epochs(p.epochs_size() - 1).t_s() : 0.0;
}

std::string DefaultSessionKey(const format::SessionFile& f) {
  // FNV-1a over the numbers that make the session.
  uint64_t h = 1469598103934665603ull;
  const auto mix = [&](const void* p, size_t n) {
    const auto* c = static_cast<const unsigned char*>(p);
    for (size_t i = 0; i < n; ++i) h = (h ^ c[i]) * 1099511628211ull;
  };
  mix(f.device.serial.data(), f.device.serial.size());
  for (const EpochMeasurement& e : f.epochs) {
    mix(&e.t_s, sizeof e.t_s);
    for (const StarObservation& s : e.stars) mix(s.b_cf.data(), sizeof(double) * 3);
  }
  for (const ImuBlock& b : f.imu) {
    mix(&b.first_k, sizeof b.first_k);
    mix(b.rho_rad.data(), b.rho_rad.size() * sizeof(Vector3d));
  }
  return fmt::format("{}-{:016x}", f.device.serial, h);
}

}  // namespace astrocal::cli
