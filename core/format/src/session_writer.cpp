// Writer of SPEC §12 session files.
#include <fmt/format.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "astrocal/core/so3.h"
#include "astrocal/core/stream_order.h"
#include "astrocal/core/utc.h"
#include "astrocal/format/session_file.h"

namespace astrocal::format {

namespace {

using so3::kArcsecToRad;
using so3::kRadToDeg;

// {} formats a double with the shortest text that reads back to the same value.
void AppendVec3(std::string& out, const Vector3d& v) {
  fmt::format_to(std::back_inserter(out), "[{},{},{}]", v.x(), v.y(), v.z());
}

void AppendMat3(std::string& out, const Matrix3d& m) {
  out += '[';
  for (int r = 0; r < 3; ++r) {
    if (r) out += ',';
    AppendVec3(out, m.row(r).transpose());
  }
  out += ']';
}

std::string JsonString(std::string_view s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      out += fmt::format("\\u{:04x}", static_cast<int>(c));
    } else {
      out += c;
    }
  }
  return out + "\"";
}

void AppendHeader(std::string& out, const DeviceDescription& d) {
  const double arcsec2 = kArcsecToRad * kArcsecToRad;
  fmt::format_to(
      std::back_inserter(out),
      "{{\"type\":\"header\",\"format\":\"astrocal-session\",\"version\":1,\"serial\":{},{}\"t0_utc\":\"{}\","
      "\"site\":{{\"latitude_deg\":{},\"longitude_deg\":{},\"height_m\":{}",
      JsonString(d.serial),
      d.unit_type.empty() ? std::string() : "\"unit_type\":" + JsonString(d.unit_type) + ",",
      FormatUtc(d.t0_utc), d.site.latitude_rad * kRadToDeg, d.site.longitude_rad * kRadToDeg,
      d.site.height_m);
  if (d.site.refractive_index)
    fmt::format_to(std::back_inserter(out), ",\"refractive_index\":{}", *d.site.refractive_index);
  fmt::format_to(std::back_inserter(out),
                 "}},\"imu\":{{\"period_s\":{},\"t_imu0_s\":{},\"sigma_misalignment_arcsec\":{},\"sigma_"
                 "scale_factor\":{},"
                 "\"arw_deg_per_sqrt_h\":{},\"sigma_bias_deg_per_h\":{}}},\"cameras\":[",
                 d.imu.period_s, d.imu.t_imu0_s, d.imu.sigma_misalignment_rad / kArcsecToRad,
                 d.imu.sigma_scale_factor, d.imu.arw_rad_per_sqrt_s * kRadToDeg * 60.0,
                 d.imu.sigma_bias_rad_per_s * kRadToDeg * 3600.0);
  for (size_t i = 0; i < d.cameras.size(); ++i) {
    const CameraSpec& c = d.cameras[i];
    if (i) out += ',';
    fmt::format_to(std::back_inserter(out), "{{\"id\":{},\"alpha_deg\":", c.id);
    AppendVec3(out, c.alpha_rad * kRadToDeg);
    out += ",\"alpha_cov_arcsec2\":";
    AppendMat3(out, c.P_alpha_rad2 / arcsec2);
    fmt::format_to(std::back_inserter(out), ",\"sigma_star_arcsec\":{}}}", c.sigma_star_rad / kArcsecToRad);
  }
  out += ']';
  if (d.stand) {
    const StandSpec& s = *d.stand;
    fmt::format_to(std::back_inserter(out),
                   ",\"stand\":{{\"tilt_limits_deg\":[{},{}],\"max_rate_deg_per_s\":{},\"settle_s\":{},"
                   "\"mount_deg\":",
                   s.tilt_min_rad * kRadToDeg, s.tilt_max_rad * kRadToDeg, s.max_rate_rad_per_s * kRadToDeg,
                   s.settle_s);
    AppendVec3(out, s.mount_rad * kRadToDeg);
    out += '}';
  }
  out += "}\n";
}

void AppendEpoch(std::string& out, const DeviceDescription& d, const EpochMeasurement& e) {
  fmt::format_to(std::back_inserter(out), "{{\"type\":\"epoch\",\"n\":{},\"t_s\":{}", e.n, e.t_s);
  if (e.enu_rad) {
    out += ",\"enu_deg\":";
    AppendVec3(out, *e.enu_rad * kRadToDeg);
  }
  if (e.stand_rad)
    fmt::format_to(std::back_inserter(out), ",\"stand_deg\":[{},{}]", (*e.stand_rad)[0] * kRadToDeg,
                   (*e.stand_rad)[1] * kRadToDeg);
  out += ",\"stars\":[";
  for (size_t j = 0; j < e.stars.size(); ++j) {
    const StarObservation& s = e.stars[j];
    if (j) out += ',';
    fmt::format_to(std::back_inserter(out), "{{\"camera\":{},\"b\":", d.cameras[s.camera_index].id);
    AppendVec3(out, s.b_cf);
    out += ",\"r\":";
    AppendVec3(out, s.r_gcrs);
    fmt::format_to(std::back_inserter(out), ",\"sigma_arcsec\":{}", s.sigma_rad / kArcsecToRad);
    if (s.hip != 0) fmt::format_to(std::back_inserter(out), ",\"hip\":{}", s.hip);
    out += '}';
  }
  out += "]}\n";
}

void AppendImu(std::string& out, int64_t first_k, const Vector3d* rho, size_t count) {
  fmt::format_to(std::back_inserter(out), "{{\"type\":\"imu\",\"k\":{},\"rho_rad\":[", first_k);
  for (size_t i = 0; i < count; ++i) {
    if (i) out += ',';
    AppendVec3(out, rho[i]);
  }
  out += "]}\n";
}

}  // namespace

std::string FormatSession(const SessionFile& s, int samples_per_record) {
  const size_t per_record = static_cast<size_t>(std::max(samples_per_record, 1));
  std::string out;
  out.reserve(static_cast<size_t>(s.sample_count()) * 75 + s.epochs.size() * 4096 + 4096);
  AppendHeader(out, s.device);
  StreamVisitor visit;
  visit.on_epoch = [&](size_t e) {
    AppendEpoch(out, s.device, s.epochs[e]);
    return Status::Ok();
  };
  visit.on_samples = [&](size_t b, size_t first, size_t count) {
    const ImuBlock& block = s.imu[b];
    AppendImu(out, block.first_k + static_cast<int64_t>(first), block.rho_rad.data() + first, count);
    return Status::Ok();
  };
  (void)ForEachInStreamOrder(s.epochs, s.imu, s.device.imu, visit, per_record);
  if (s.truth) {
    out += s.truth->json;
    out += '\n';
  }
  out += "{\"type\":\"end\"}\n";
  return out;
}

Status WriteSessionFile(const SessionFile& s, const std::string& path, int samples_per_record) {
  const std::string text = FormatSession(s, samples_per_record);
  const bool gzip = path.size() > 3 && path.compare(path.size() - 3, 3, ".gz") == 0;
  if (gzip) {
    // Header without a time stamp or name (gzopen writes neither), so equal sessions give equal bytes.
    // Level 1: a paper-size session compresses to 14 MB in ≈ 1 s (level 6: 12.4 MB in ≈ 3 s).
    gzFile gz = gzopen(path.c_str(), "wb1");
    if (gz == nullptr)
      return InvalidArgument(fmt::format("{}: cannot create the file: {}", path, std::strerror(errno)));
    size_t done = 0;
    while (done < text.size()) {
      const unsigned chunk = static_cast<unsigned>(std::min<size_t>(text.size() - done, 1u << 30));
      if (gzwrite(gz, text.data() + done, chunk) != static_cast<int>(chunk)) {
        int err = 0;
        const std::string msg = gzerror(gz, &err);
        gzclose(gz);
        return InvalidArgument(fmt::format("{}: write failed: {}", path, msg));
      }
      done += chunk;
    }
    if (gzclose(gz) != Z_OK) return InvalidArgument(fmt::format("{}: write failed on close", path));
    return Status::Ok();
  }
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr)
    return InvalidArgument(fmt::format("{}: cannot create the file: {}", path, std::strerror(errno)));
  const bool ok = std::fwrite(text.data(), 1, text.size(), f) == text.size();
  if (std::fclose(f) != 0 || !ok)
    return InvalidArgument(fmt::format("{}: write failed: {}", path, std::strerror(errno)));
  return Status::Ok();
}

}  // namespace astrocal::format
