#include "astrocal/sim/catalog.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <string>
#include <utility>
#include <vector>

#include "astrocal/core/so3.h"

namespace astrocal::sim {

using so3::kDegToRad;
using so3::kPi;

Result<std::vector<CatalogStar>> ParseCatalogCsv(std::string_view text) {
  std::vector<CatalogStar> out;
  size_t pos = 0;
  int64_t line = 0;
  while (pos < text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    std::string_view row = text.substr(pos, end - pos);
    pos = end + 1;
    ++line;
    if (!row.empty() && row.back() == '\r') row.remove_suffix(1);
    if (row.empty()) continue;
    if (line == 1) {
      if (row.substr(0, 3) != "hip")
        return InvalidArgument("catalogue line 1: expected the header hip,ra_deg,dec_deg,...");
      continue;
    }
    double fields[4] = {0, 0, 0, 0};
    size_t start = 0;
    for (int f = 0; f < 4; ++f) {
      const size_t comma = row.find(',', start);
      const std::string_view cell =
          row.substr(start, comma == std::string_view::npos ? row.size() - start : comma - start);
      const auto [p, ec] = std::from_chars(cell.data(), cell.data() + cell.size(), fields[f]);
      if (ec != std::errc() || p != cell.data() + cell.size() || !std::isfinite(fields[f]))
        return InvalidArgument("catalogue line " + std::to_string(line) + ": field " + std::to_string(f + 1) +
                               " is not a number");
      if (comma == std::string_view::npos && f < 3)
        return InvalidArgument("catalogue line " + std::to_string(line) + ": expected 5 fields");
      start = comma + 1;
    }
    const double ra = fields[1] * kDegToRad, dec = fields[2] * kDegToRad;
    if (std::abs(dec) > 0.5 * kPi + 1e-12)
      return InvalidArgument("catalogue line " + std::to_string(line) + ": declination out of range");
    CatalogStar s;
    s.hip = static_cast<int64_t>(fields[0]);
    s.r_gcrs = Vector3d(std::cos(dec) * std::cos(ra), std::cos(dec) * std::sin(ra), std::sin(dec));
    s.vmag = fields[3];
    out.push_back(s);
  }
  if (out.empty()) return InvalidArgument("the catalogue has no stars");
  return out;
}

SkyIndex::SkyIndex(std::vector<CatalogStar> stars) : stars_(std::move(stars)), bands_(kBands) {
  for (const CatalogStar& s : stars_) {
    const double dec = std::asin(std::clamp(s.r_gcrs.z(), -1.0, 1.0));
    const int band = std::clamp(static_cast<int>(std::floor((dec + 0.5 * kPi) / kDegToRad)), 0, kBands - 1);
    double ra = std::atan2(s.r_gcrs.y(), s.r_gcrs.x());
    if (ra < 0) ra += 2 * kPi;
    bands_[band].push_back({ra, &s});
  }
  for (auto& b : bands_)
    std::sort(b.begin(), b.end(), [](const Entry& a, const Entry& c) { return a.ra_rad < c.ra_rad; });
}

void SkyIndex::Query(const Vector3d& center, double radius, double max_vmag,
                     std::vector<const CatalogStar*>* out) const {
  const double dec0 = std::asin(std::clamp(center.z(), -1.0, 1.0));
  double ra0 = std::atan2(center.y(), center.x());
  if (ra0 < 0) ra0 += 2 * kPi;
  const double cos_radius = std::cos(radius);
  const int lo = std::max(0, static_cast<int>(std::floor((dec0 - radius + 0.5 * kPi) / kDegToRad)));
  const int hi = std::min(kBands - 1, static_cast<int>(std::floor((dec0 + radius + 0.5 * kPi) / kDegToRad)));
  // Half-width in right ascension of the cone at its widest; the whole circle near a pole.
  const double max_abs_dec = std::min(0.5 * kPi, std::abs(dec0) + radius);
  const double half_ra =
      (max_abs_dec >= 0.5 * kPi - 1e-9)
          ? kPi
          : std::min(kPi, std::asin(std::min(1.0, std::sin(radius) / std::cos(max_abs_dec))));
  const auto take = [&](const std::vector<Entry>& band, double from, double to) {
    auto it = std::lower_bound(band.begin(), band.end(), from,
                               [](const Entry& e, double v) { return e.ra_rad < v; });
    for (; it != band.end() && it->ra_rad <= to; ++it) {
      const CatalogStar* s = it->star;
      if (s->vmag <= max_vmag && s->r_gcrs.dot(center) >= cos_radius) out->push_back(s);
    }
  };
  for (int b = lo; b <= hi; ++b) {
    const auto& band = bands_[b];
    if (half_ra >= kPi) {
      take(band, 0.0, 2 * kPi);
      continue;
    }
    const double from = ra0 - half_ra, to = ra0 + half_ra;
    if (from < 0) {
      take(band, from + 2 * kPi, 2 * kPi);
      take(band, 0.0, to);
    } else if (to > 2 * kPi) {
      take(band, from, 2 * kPi);
      take(band, 0.0, to - 2 * kPi);
    } else {
      take(band, from, to);
    }
  }
}

const SkyIndex& BuiltInSky() {
  static const SkyIndex sky = [] {
    auto stars = ParseCatalogCsv(EmbeddedHipparcosCsv());
    return SkyIndex(stars.ok() ? std::move(stars).value() : std::vector<CatalogStar>{});
  }();
  return sky;
}

}  // namespace astrocal::sim
