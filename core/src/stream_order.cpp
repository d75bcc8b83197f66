#include "astrocal/core/stream_order.h"

#include <algorithm>
#include <cmath>

namespace astrocal {

int64_t FirstSampleAfter(const ImuSpec& spec, double t_s, int64_t from) {
  const double steps = std::floor((t_s - spec.t_imu0_s) / spec.period_s) + 1.0;
  // An epoch later than every sample index can name (at 200 Hz: t_s beyond 4.5e16 s) is closed by no sample.
  // It was clamped to k = 9e18 here, and the loop below counted k up towards the epoch's time for ever.
  if (!(steps < 9.0e18)) return kNoSample;
  int64_t k = static_cast<int64_t>(std::max(steps, 0.0));
  // Settle rounding at the boundary with the integrator's own comparison.
  while (k > from && spec.SampleTime(k - 1) > t_s) --k;
  while (spec.SampleTime(k) <= t_s) ++k;
  return std::max(k, from);
}

Status ForEachInStreamOrder(std::span<const EpochMeasurement> epochs, std::span<const ImuBlock> imu,
                            const ImuSpec& spec, const StreamVisitor& visit, size_t max_run) {
  max_run = std::max<size_t>(max_run, 1);
  size_t next_epoch = 0;
  for (size_t b = 0; b < imu.size(); ++b) {
    const ImuBlock& block = imu[b];
    const size_t count = block.rho_rad.size();
    size_t i = 0;
    while (i < count) {
      // Every epoch that sample i closes comes first.
      const int64_t k = block.first_k + static_cast<int64_t>(i);
      while (next_epoch < epochs.size() && epochs[next_epoch].t_s < spec.SampleTime(k))
        if (Status s = visit.on_epoch(next_epoch++); !s.ok()) return s;
      // Then the samples up to (not including) the one that closes the next epoch.
      size_t end = count;
      if (next_epoch < epochs.size()) {
        const int64_t closer = FirstSampleAfter(spec, epochs[next_epoch].t_s, k + 1);
        end = std::min<size_t>(count, static_cast<size_t>(closer - block.first_k));
      }
      if (end - i > max_run) end = i + max_run;  // (i + max_run could wrap)
      if (Status s = visit.on_samples(b, i, end - i); !s.ok()) return s;
      i = end;
    }
  }
  while (next_epoch < epochs.size())
    if (Status s = visit.on_epoch(next_epoch++); !s.ok()) return s;
  return Status::Ok();
}

}  // namespace astrocal
