// Reader of SPEC §12 session files. Units of the file (deg, arcsec, deg/h, deg/√h) become SI here, once.
#include <fmt/format.h>
#include <simdjson.h>
#include <zlib.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <memory>

#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/utc.h"
#include "astrocal/format/session_file.h"
#include "repeated_keys.h"

namespace astrocal::format {

using simdjson::dom::array;
using simdjson::dom::element;
using simdjson::dom::object;
using so3::kArcsecToRad;
using so3::kDegToRad;

int64_t SessionFile::sample_count() const {
  int64_t n = 0;
  for (const ImuBlock& b : imu) n += static_cast<int64_t>(b.rho_rad.size());
  return n;
}

namespace {

// Field access with messages that name the field; `where` is the record context ("header", "epoch 14: star
// 3").
class Fields {
 public:
  Fields(object obj, std::string where) : obj_(obj), where_(std::move(where)) {}

  Status Error(std::string_view key, std::string_view what) const {
    return InvalidArgument(fmt::format("{}: \"{}\" {}", where_, key, what));
  }
  bool Has(std::string_view key) const { return !obj_.at_key(key).error(); }

  Status Number(std::string_view key, double* out) const {
    element e;
    if (obj_.at_key(key).get(e)) return Error(key, "is missing");
    if (e.get_double().get(*out)) return Error(key, "must be a number");
    if (!std::isfinite(*out)) return Error(key, "is not finite");
    return Status::Ok();
  }
  Status Integer(std::string_view key, int64_t* out) const {
    element e;
    if (obj_.at_key(key).get(e)) return Error(key, "is missing");
    if (e.get_int64().get(*out)) return Error(key, "must be an integer");
    return Status::Ok();
  }
  Status String(std::string_view key, std::string_view* out) const {
    element e;
    if (obj_.at_key(key).get(e)) return Error(key, "is missing");
    if (e.get_string().get(*out)) return Error(key, "must be a string");
    return Status::Ok();
  }
  Status Object(std::string_view key, object* out) const {
    element e;
    if (obj_.at_key(key).get(e)) return Error(key, "is missing");
    if (e.get_object().get(*out)) return Error(key, "must be an object");
    return Status::Ok();
  }
  Status Array(std::string_view key, array* out) const {
    element e;
    if (obj_.at_key(key).get(e)) return Error(key, "is missing");
    if (e.get_array().get(*out)) return Error(key, "must be an array");
    return Status::Ok();
  }
  Status Vec3(std::string_view key, Vector3d* out) const {
    element e;
    if (obj_.at_key(key).get(e)) return Error(key, "is missing");
    return ToVec3(e, key, out);
  }
  Status ToVec3(element e, std::string_view key, Vector3d* out) const {
    array a;
    if (e.get_array().get(a) || a.size() != 3) return Error(key, "must be an array of 3 numbers");
    int i = 0;
    for (element x : a) {
      if (x.get_double().get((*out)[i])) return Error(key, "must be an array of 3 numbers");
      if (!std::isfinite((*out)[i])) return Error(key, "is not finite");
      ++i;
    }
    return Status::Ok();
  }
  Status Vec2(std::string_view key, Eigen::Vector2d* out) const {
    array a;
    if (Status s = Array(key, &a); !s.ok()) return s;
    if (a.size() != 2) return Error(key, "must be an array of 2 numbers");
    int i = 0;
    for (element x : a) {
      if (x.get_double().get((*out)[i])) return Error(key, "must be an array of 2 numbers");
      if (!std::isfinite((*out)[i])) return Error(key, "is not finite");
      ++i;
    }
    return Status::Ok();
  }
  Status Mat3(std::string_view key, Matrix3d* out) const {
    array rows;
    if (Status s = Array(key, &rows); !s.ok()) return s;
    if (rows.size() != 3) return Error(key, "must be a 3×3 array of numbers");
    int r = 0;
    for (element row : rows) {
      Vector3d v;
      if (Status s = ToVec3(row, key, &v); !s.ok()) return Error(key, "must be a 3×3 array of numbers");
      out->row(r++) = v;
    }
    return Status::Ok();
  }
  const std::string& where() const { return where_; }

 private:
  object obj_;
  std::string where_;
};

#define ASTROCAL_RETURN_IF_ERROR(expr)                       \
  do {                                                       \
    if (::astrocal::Status _s = (expr); !_s.ok()) return _s; \
  } while (0)

Status ParseHeader(object obj, DeviceDescription* d) {
  const Fields h(obj, "header");
  std::string_view format, serial, t0;
  ASTROCAL_RETURN_IF_ERROR(h.String("format", &format));
  if (format != "astrocal-session") return h.Error("format", "must be \"astrocal-session\"");
  int64_t version = 0;
  ASTROCAL_RETURN_IF_ERROR(h.Integer("version", &version));
  if (version != 1) return h.Error("version", fmt::format("is {}; this reader knows version 1", version));
  ASTROCAL_RETURN_IF_ERROR(h.String("serial", &serial));
  d->serial = std::string(serial);
  if (h.Has("unit_type")) {  // optional (issue 28)
    std::string_view unit_type;
    ASTROCAL_RETURN_IF_ERROR(h.String("unit_type", &unit_type));
    d->unit_type = std::string(unit_type);
  }
  ASTROCAL_RETURN_IF_ERROR(h.String("t0_utc", &t0));
  Result<UtcInstant> utc = ParseUtc(t0);
  if (!utc.ok()) return h.Error("t0_utc", "is not valid: " + utc.status().message());
  d->t0_utc = *utc;

  object site_obj, imu_obj;
  ASTROCAL_RETURN_IF_ERROR(h.Object("site", &site_obj));
  const Fields site(site_obj, "header: site");
  double lat_deg = 0, lon_deg = 0;
  ASTROCAL_RETURN_IF_ERROR(site.Number("latitude_deg", &lat_deg));
  ASTROCAL_RETURN_IF_ERROR(site.Number("longitude_deg", &lon_deg));
  ASTROCAL_RETURN_IF_ERROR(site.Number("height_m", &d->site.height_m));
  d->site.latitude_rad = lat_deg * kDegToRad;
  d->site.longitude_rad = lon_deg * kDegToRad;
  if (site.Has("refractive_index")) {
    double n = 0;
    ASTROCAL_RETURN_IF_ERROR(site.Number("refractive_index", &n));
    d->site.refractive_index = n;
  }

  ASTROCAL_RETURN_IF_ERROR(h.Object("imu", &imu_obj));
  const Fields imu(imu_obj, "header: imu");
  double mis_arcsec = 0, arw_deg_sqrt_h = 0, bias_deg_h = 0;
  ASTROCAL_RETURN_IF_ERROR(imu.Number("period_s", &d->imu.period_s));
  ASTROCAL_RETURN_IF_ERROR(imu.Number("t_imu0_s", &d->imu.t_imu0_s));
  ASTROCAL_RETURN_IF_ERROR(imu.Number("sigma_misalignment_arcsec", &mis_arcsec));
  ASTROCAL_RETURN_IF_ERROR(imu.Number("sigma_scale_factor", &d->imu.sigma_scale_factor));
  ASTROCAL_RETURN_IF_ERROR(imu.Number("arw_deg_per_sqrt_h", &arw_deg_sqrt_h));
  ASTROCAL_RETURN_IF_ERROR(imu.Number("sigma_bias_deg_per_h", &bias_deg_h));
  d->imu.sigma_misalignment_rad = mis_arcsec * kArcsecToRad;
  d->imu.arw_rad_per_sqrt_s = arw_deg_sqrt_h * kDegToRad / 60.0;  // 1/√h = 1/(60 √s)
  d->imu.sigma_bias_rad_per_s = bias_deg_h * kDegToRad / 3600.0;

  array cams;
  ASTROCAL_RETURN_IF_ERROR(h.Array("cameras", &cams));
  int i = 0;
  for (element ce : cams) {
    object co;
    if (ce.get_object().get(co)) return h.Error("cameras", fmt::format("[{}] must be an object", i));
    const Fields c(co, fmt::format("header: camera {}", i));
    CameraSpec cam;
    int64_t id = 0;
    double sigma_arcsec = 0;
    Vector3d alpha_deg;
    Matrix3d cov;
    ASTROCAL_RETURN_IF_ERROR(c.Integer("id", &id));
    // The service's camera ids are int32; a larger id wrapped here, and stars then met another camera.
    if (id < std::numeric_limits<int32_t>::min() || id > std::numeric_limits<int32_t>::max())
      return c.Error("id", fmt::format("is {}: a camera id is a 32-bit integer", id));
    ASTROCAL_RETURN_IF_ERROR(c.Vec3("alpha_deg", &alpha_deg));
    ASTROCAL_RETURN_IF_ERROR(c.Mat3("alpha_cov_arcsec2", &cov));
    ASTROCAL_RETURN_IF_ERROR(c.Number("sigma_star_arcsec", &sigma_arcsec));
    cam.id = static_cast<int>(id);
    cam.alpha_rad = alpha_deg * kDegToRad;
    cam.P_alpha_rad2 = cov * (kArcsecToRad * kArcsecToRad);
    cam.sigma_star_rad = sigma_arcsec * kArcsecToRad;
    d->cameras.push_back(cam);
    ++i;
  }
  if (h.Has("stand")) {
    object stand_obj;
    ASTROCAL_RETURN_IF_ERROR(h.Object("stand", &stand_obj));
    const Fields st(stand_obj, "header: stand");
    StandSpec s;  // what the header leaves out keeps its default (session_data.h)
    if (st.Has("tilt_limits_deg")) {
      Eigen::Vector2d limits_deg;
      ASTROCAL_RETURN_IF_ERROR(st.Vec2("tilt_limits_deg", &limits_deg));
      s.tilt_min_rad = limits_deg[0] * kDegToRad;
      s.tilt_max_rad = limits_deg[1] * kDegToRad;
    }
    if (st.Has("max_rate_deg_per_s")) {
      ASTROCAL_RETURN_IF_ERROR(st.Number("max_rate_deg_per_s", &s.max_rate_rad_per_s));
      s.max_rate_rad_per_s *= kDegToRad;
    }
    if (st.Has("settle_s")) ASTROCAL_RETURN_IF_ERROR(st.Number("settle_s", &s.settle_s));
    if (st.Has("mount_deg")) {
      ASTROCAL_RETURN_IF_ERROR(st.Vec3("mount_deg", &s.mount_rad));
      s.mount_rad *= kDegToRad;
    }
    d->stand = s;
  }
  return ValidateDevice(*d, kSessionFileFields);
}

Status ParseEpoch(object obj, const DeviceDescription& d, EpochMeasurement* e, const ReadLimits& limits) {
  const Fields f(obj, "epoch");
  ASTROCAL_RETURN_IF_ERROR(f.Integer("n", &e->n));
  const Fields ef(obj, fmt::format("epoch {}", e->n));
  ASTROCAL_RETURN_IF_ERROR(ef.Number("t_s", &e->t_s));
  if (ef.Has("enu_deg")) {
    Vector3d enu_deg;
    ASTROCAL_RETURN_IF_ERROR(ef.Vec3("enu_deg", &enu_deg));
    e->enu_rad = enu_deg * kDegToRad;
  }
  if (ef.Has("stand_deg")) {
    Eigen::Vector2d stand_deg;
    ASTROCAL_RETURN_IF_ERROR(ef.Vec2("stand_deg", &stand_deg));
    e->stand_rad = stand_deg * kDegToRad;
  }
  array stars;
  ASTROCAL_RETURN_IF_ERROR(ef.Array("stars", &stars));
  if (stars.size() > limits.max_stars_per_epoch)
    return ef.Error("stars",
                    fmt::format("has {} stars; the limit is {}", stars.size(), limits.max_stars_per_epoch));
  e->stars.reserve(stars.size());
  int j = 0;
  for (element se : stars) {
    object so;
    const std::string where = fmt::format("epoch {}: star {}", e->n, j);
    if (se.get_object().get(so)) return InvalidArgument(where + ": must be an object");
    const Fields s(so, where);
    StarObservation star;
    int64_t camera_id = 0;
    ASTROCAL_RETURN_IF_ERROR(s.Integer("camera", &camera_id));
    star.camera_index = -1;
    for (size_t c = 0; c < d.cameras.size(); ++c)
      if (d.cameras[c].id == camera_id) star.camera_index = static_cast<int>(c);
    if (star.camera_index < 0)
      return s.Error("camera", fmt::format("{} is not a camera of the header", camera_id));
    ASTROCAL_RETURN_IF_ERROR(s.Vec3("b", &star.b_cf));
    ASTROCAL_RETURN_IF_ERROR(s.Vec3("r", &star.r_gcrs));
    if (s.Has("sigma_arcsec")) {
      double sigma_arcsec = 0;
      ASTROCAL_RETURN_IF_ERROR(s.Number("sigma_arcsec", &sigma_arcsec));
      star.sigma_rad = sigma_arcsec * kArcsecToRad;
    } else {
      star.sigma_rad = d.cameras[star.camera_index].sigma_star_rad;
    }
    if (s.Has("hip")) ASTROCAL_RETURN_IF_ERROR(s.Integer("hip", &star.hip));
    e->stars.push_back(star);
    ++j;
  }
  return ValidateEpoch(d, *e, kSessionFileFields);
}

Status ParseImu(object obj, ImuBlock* block, const ReadLimits& limits) {
  const Fields f(obj, "imu");
  ASTROCAL_RETURN_IF_ERROR(f.Integer("k", &block->first_k));
  if (block->first_k < 0) return f.Error("k", "must not be negative");
  if (block->first_k > (int64_t{1} << 50))
    return f.Error("k", "is too large to be a sample index (above 2^50)");
  array rows;
  const Fields fk(obj, fmt::format("imu k={}", block->first_k));
  ASTROCAL_RETURN_IF_ERROR(fk.Array("rho_rad", &rows));
  if (rows.size() > limits.max_samples_per_record)
    return fk.Error("rho_rad", fmt::format("has {} samples; the limit is {}", rows.size(),
                                           limits.max_samples_per_record));
  block->rho_rad.resize(rows.size());
  size_t i = 0;
  for (element row : rows) {
    array a;
    Vector3d& v = block->rho_rad[i];
    bool ok = !row.get_array().get(a) && a.size() == 3;
    if (ok) {
      int c = 0;
      for (element x : a) ok = ok && !x.get_double().get(v[c++]);
    }
    const int64_t k = block->first_k + static_cast<int64_t>(i);
    if (!ok)
      return InvalidArgument(
          fmt::format("imu k={}: sample k={}: \"rho_rad\" must be an array of 3 numbers", block->first_k, k));
    if (!v.allFinite())
      return InvalidArgument(
          fmt::format("imu k={}: sample k={}: \"rho_rad\" is not finite", block->first_k, k));
    ++i;
  }
  return Status::Ok();
}

}  // namespace

Result<SessionFile> ParseSession(std::string_view text_in, const ReadLimits& limits) {
  // simdjson needs SIMDJSON_PADDING readable bytes after the text it parses.
  std::string text;
  text.reserve(text_in.size() + simdjson::SIMDJSON_PADDING);
  text.assign(text_in);
  const size_t size = text.size();
  text.resize(size + simdjson::SIMDJSON_PADDING, ' ');
  text.resize(size);
  const char* data = text.data();

  simdjson::dom::parser parser;
  SessionFile out;
  bool have_header = false, have_end = false;
  int64_t line = 0;
  int64_t last_epoch_line = 0;
  size_t pos = 0;
  const auto at = [&](const Status& s) {
    return InvalidArgument(fmt::format("line {}: {}", line, s.message()));
  };
  while (pos < size) {
    const char* nl = static_cast<const char*>(std::memchr(data + pos, '\n', size - pos));
    const size_t end = nl ? static_cast<size_t>(nl - data) : size;
    ++line;
    std::string_view raw(data + pos, end - pos);
    const size_t start = pos;
    pos = end + 1;
    if (raw.find_first_not_of(" \t\r") == std::string_view::npos) continue;  // blank lines are allowed
    if (raw.size() > limits.max_line_bytes)
      return at(InvalidArgument(
          fmt::format("the line has {} bytes; the limit is {}", raw.size(), limits.max_line_bytes)));
    if (have_end) return at(InvalidArgument("a record follows the \"end\" record"));
    element doc;
    if (auto err = parser.parse(data + start, raw.size(), false).get(doc); err) {
      const bool at_eof = nl == nullptr;
      return at(InvalidArgument(
          fmt::format("{} ({}){}", at_eof ? "the last line is cut off or not valid JSON" : "not valid JSON",
                      simdjson::error_message(err), " — NaN and Infinity are not JSON numbers")));
    }
    object obj;
    if (doc.get_object().get(obj)) return at(InvalidArgument("a record must be a JSON object"));
    if (Status s = internal::NoRepeatedKeys(doc); !s.ok()) return at(s);
    std::string_view type;
    if (obj["type"].get_string().get(type)) return at(InvalidArgument("the record has no string \"type\""));
    if (!have_header) {
      if (type != "header")
        return at(InvalidArgument(fmt::format("the first record must be the header, got \"{}\"", type)));
      if (Status s = ParseHeader(obj, &out.device); !s.ok()) return at(s);
      have_header = true;
      continue;
    }
    if (type == "imu") {
      ImuBlock block;
      if (Status s = ParseImu(obj, &block, limits); !s.ok()) return at(s);
      if (block.rho_rad.empty()) continue;
      if (!out.imu.empty()) {
        const ImuBlock& last = out.imu.back();
        const int64_t next = last.first_k + static_cast<int64_t>(last.rho_rad.size());
        if (block.first_k < next) {
          return at(InvalidArgument(
              fmt::format("imu k={}: sample indices go back: the previous record ended at k={}",
                          block.first_k, next - 1)));
        }
        if (block.first_k == next) {
          ImuBlock& merged = out.imu.back();
          merged.rho_rad.insert(merged.rho_rad.end(), block.rho_rad.begin(), block.rho_rad.end());
          continue;
        }
      }
      out.imu.push_back(std::move(block));
    } else if (type == "epoch") {
      EpochMeasurement e;
      if (Status s = ParseEpoch(obj, out.device, &e, limits); !s.ok()) return at(s);
      if (!out.epochs.empty()) {
        const EpochMeasurement& prev = out.epochs.back();
        if (e.n <= prev.n)
          return at(InvalidArgument(
              fmt::format("epoch {}: \"n\" does not follow epoch {} (line {}): epochs out of order", e.n,
                          prev.n, last_epoch_line)));
        if (e.t_s <= prev.t_s)
          return at(InvalidArgument(fmt::format(
              "epoch {}: \"t_s\" = {} s is not after epoch {} at {} s (line {}): epochs out of order", e.n,
              e.t_s, prev.n, prev.t_s, last_epoch_line)));
      }
      last_epoch_line = line;
      out.epochs.push_back(std::move(e));
    } else if (type == "truth") {
      SessionTruth truth;
      truth.json = std::string(raw);
      const Fields t(obj, "truth");
      if (t.Has("beta_deg")) {
        Vector3d beta_deg;
        if (Status s = t.Vec3("beta_deg", &beta_deg); !s.ok()) return at(s);
        truth.beta_rad = beta_deg * kDegToRad;
      }
      if (t.Has("C_vf_mf")) {
        Matrix3d C;
        if (Status s = t.Mat3("C_vf_mf", &C); !s.ok()) return at(s);
        truth.C_vf_to_mf = C;
      }
      out.truth = std::move(truth);
    } else if (type == "end") {
      have_end = true;
    } else if (type == "header") {
      return at(InvalidArgument("a second header record"));
    } else {
      return at(InvalidArgument(
          fmt::format("unknown record type \"{}\" (known: header, imu, epoch, truth, end)", type)));
    }
  }
  out.lines = line;
  if (!have_header) return InvalidArgument("the session is empty: no header record");
  if (!have_end)
    return InvalidArgument(
        fmt::format("line {}: the session has no \"end\" record: the file is truncated", line));
  return out;
}

Result<SessionFile> ReadSessionFile(const std::string& path, const ReadLimits& limits) {
  gzFile gz = gzopen(path.c_str(), "rb");
  if (gz == nullptr)
    return InvalidArgument(fmt::format("{}: cannot open the file: {}", path, std::strerror(errno)));
  std::unique_ptr<gzFile_s, int (*)(gzFile)> closer(gz, gzclose);
  gzbuffer(gz, 1 << 20);
  std::string text;
  constexpr size_t kChunk = size_t{1} << 22;
  while (true) {
    const size_t old = text.size();
    if (old > limits.max_file_bytes)
      return InvalidArgument(
          fmt::format("{}: the session is larger than {} bytes", path, limits.max_file_bytes));
    text.resize(old + kChunk);
    const int got = gzread(gz, text.data() + old, static_cast<unsigned>(kChunk));
    if (got < 0) {
      int errnum = 0;
      const char* msg = gzerror(gz, &errnum);
      return InvalidArgument(fmt::format("{}: cannot read the file: {}", path, msg));
    }
    text.resize(old + static_cast<size_t>(got));
    if (static_cast<size_t>(got) < kChunk) break;
  }
  int errnum = 0;
  const char* msg = gzerror(gz, &errnum);
  if (errnum != Z_OK && errnum != Z_STREAM_END)
    return InvalidArgument(fmt::format("{}: the compressed file is damaged or truncated: {}", path, msg));
  Result<SessionFile> parsed = ParseSession(text, limits);
  if (!parsed.ok()) return InvalidArgument(fmt::format("{}: {}", path, parsed.status().message()));
  return parsed;
}

}  // namespace astrocal::format
