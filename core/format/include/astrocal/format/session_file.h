// The session interchange file of SPEC §12 (JSON Lines, version 1), plain or gzip. This is the one place
// where the format is read and written; the client and the server both use it (DESIGN.md).
//
// Reading is strict: every error names the line, the record and the field, e.g.
//   line 812: epoch 14: star 3: "b" is not a unit vector (|b| = 0.71)
// (stars are counted from 0, as positions in the record's "stars" array). Records may come in any order
// after the header; epochs must increase in n and t_s, IMU records must not go back in k. A gap between IMU
// records is kept (it is data: the core rejects the increments across it). A "truth" record is kept apart in
// SessionFile::truth and never reaches an estimator.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "astrocal/core/session_data.h"
#include "astrocal/core/status.h"

namespace astrocal::format {

// What a simulated session knows to be true. Only tests, `montecarlo` and reports look at it.
struct SessionTruth {
  std::optional<Vector3d> beta_rad;
  std::optional<Matrix3d> C_vf_to_mf;
  std::string json;  // the whole record as it was written
};

struct SessionFile {
  DeviceDescription device;
  std::vector<EpochMeasurement> epochs;  // in increasing n and t_s
  std::vector<ImuBlock> imu;             // in increasing k; consecutive records are merged
  std::optional<SessionTruth> truth;
  int64_t lines = 0;

  int64_t sample_count() const;
};

struct ReadLimits {
  size_t max_file_bytes = size_t{4} << 30;  // uncompressed; a larger file is refused, not read
  size_t max_line_bytes = size_t{64} << 20;
  size_t max_stars_per_epoch = 100000;
  size_t max_samples_per_record = 10'000'000;
};

// Reads FILE (gzip when it starts with the gzip magic, whatever its name).
Result<SessionFile> ReadSessionFile(const std::string& path, const ReadLimits& limits = {});
// Parses the text of a whole session; `source` names it in messages.
Result<SessionFile> ParseSession(std::string_view text, const ReadLimits& limits = {});

// Writes SPEC §12 JSON Lines in stream order: the header, then IMU records (≤ samples_per_record samples)
// broken so that every epoch comes right before the IMU sample that closes it, the truth record if any, and
// the end record. Gzip when path ends in ".gz". Numbers are written with the shortest text that reads back
// to the same double, so a written session reads back bit for bit.
Status WriteSessionFile(const SessionFile& session, const std::string& path, int samples_per_record = 200);
std::string FormatSession(const SessionFile& session, int samples_per_record = 200);

}  // namespace astrocal::format
