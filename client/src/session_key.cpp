#include "session_key.h"

#include <fmt/format.h>

#include <cstring>

namespace astrocal::cli {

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
