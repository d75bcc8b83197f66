// The star catalogue of the station simulator and an index of the sky that finds the stars inside a camera's
// field quickly (declination bands of 1°, each sorted by right ascension).
#pragma once

#include <Eigen/Dense>
#include <cstdint>
#include <string_view>
#include <vector>

#include "astrocal/core/status.h"

namespace astrocal::sim {

using Eigen::Vector3d;

struct CatalogStar {
  int64_t hip = 0;
  Vector3d r_gcrs = Vector3d::UnitZ();  // unit vector, ICRS/GCRS, J2000 (aberration not applied)
  double vmag = 0.0;
};

// Parses the CSV "hip,ra_deg,dec_deg,vmag,bv" (a header line first). Errors name the line.
Result<std::vector<CatalogStar>> ParseCatalogCsv(std::string_view text);

// The Hipparcos catalogue to V = 8 built into the program (sim/data/hipparcos_v8.csv, 41 411 stars;
// data © ESA 1997 via d3-celestial, BSD 3-Clause, see sim/data/README.md).
std::string_view EmbeddedHipparcosCsv();

class SkyIndex {
 public:
  explicit SkyIndex(std::vector<CatalogStar> stars);
  // Stars within radius_rad of the unit vector `center` and no fainter than max_vmag, appended to *out.
  void Query(const Vector3d& center, double radius_rad, double max_vmag,
             std::vector<const CatalogStar*>* out) const;
  size_t size() const { return stars_.size(); }

 private:
  struct Entry {
    double ra_rad;
    const CatalogStar* star;
  };
  static constexpr int kBands = 180;  // 1° of declination each
  std::vector<CatalogStar> stars_;
  std::vector<std::vector<Entry>> bands_;
};

// The sky of the built-in catalogue (EmbeddedHipparcosCsv), parsed once per process on first use and shared
// by every thread.
const SkyIndex& BuiltInSky();

}  // namespace astrocal::sim
