#include "fuzz_session.h"

#include <cstdio>
#include <cstdlib>

#include "astrocal/adapter/convert.h"

namespace astrocal::fuzz {

const testing::SyntheticSession& FuzzSession() {
  static const testing::SyntheticSession session = [] {
    testing::SyntheticOptions o;
    o.period_s = 0.1;
    o.t_imu0_s = 0.023;
    o.duration_s = 24.0;
    o.epoch_times_s = {1.7, 5.3, 9.15, 13.6, 17.25, 21.9};
    o.turns = {{2.5, 2.0, Vector3d::UnitZ(), 0.25},
               {10.0, 2.0, Vector3d::UnitX(), 0.20},
               {14.5, 2.0, Vector3d::UnitY(), -0.22},
               {18.5, 2.0, Vector3d(1, 1, 0).normalized(), 0.18}};
    o.stars_per_camera = 2;
    o.star_sigma_rad = 2e-5;
    o.gyro_white_rad = 1e-7;
    o.refractive_index = 1.00027;
    return testing::SyntheticStation(o).Generate();
  }();
  return session;
}

const v1::SessionHeader& FuzzHeader() {
  static const v1::SessionHeader header = adapter::ToProto(FuzzSession().file.device);
  return header;
}

void Fail(const std::string& target, const std::string& what) {
  std::fprintf(stderr, "%s: %s\n", target.c_str(), what.c_str());
  std::fflush(stderr);
  std::abort();
}

}  // namespace astrocal::fuzz
