// libFuzzer target: the text of a session file (SPEC §12, as a station or `astrocal simulate` writes it) →
// format::ParseSession, the reader of `astrocal solve`. When it parses, what solve does before its estimate:
// the unit's calibration fed in stream order (under both gap policies), and the paper's solve when the §6
// condition holds (the batch estimator is too slow for thousands of inputs a second). And the session written
// back by FormatSession must read back with the same unit, epochs, stars and samples.
#include <cstdint>
#include <string>
#include <string_view>

#include "astrocal/core/calibration.h"
#include "astrocal/format/session_file.h"
#include "fuzz_session.h"

namespace {

using namespace astrocal;

void Fail(const std::string& what) {
  fuzz::Fail("fuzz_session_file", what);
}

void Calibrate(const format::SessionFile& file, GapPolicy gaps) {
  CalibrationOptions options;
  options.gaps = gaps;
  options.estimator.kind = EstimatorKind::kPaper;
  Result<IncrementalCalibration> cal = IncrementalCalibration::Create(file.device, options);
  if (!cal.ok()) Fail("a device the reader accepted was refused: " + cal.status().message());
  if (!ReplaySession(file.epochs, file.imu, *cal).ok()) return;
  if (cal->condition().holds) (void)cal->Solve();
}

void ExpectSameSession(const format::SessionFile& a, const format::SessionFile& b) {
  if (a.device.serial != b.device.serial || a.device.cameras.size() != b.device.cameras.size())
    Fail("the session written back names another unit");
  if (a.epochs.size() != b.epochs.size())
    Fail("the session written back has " + std::to_string(b.epochs.size()) + " epochs instead of " +
         std::to_string(a.epochs.size()));
  for (size_t i = 0; i < a.epochs.size(); ++i)
    if (a.epochs[i].n != b.epochs[i].n || a.epochs[i].stars.size() != b.epochs[i].stars.size())
      Fail("epoch " + std::to_string(a.epochs[i].n) + " reads back otherwise");
  if (a.sample_count() != b.sample_count()) Fail("the session written back has other IMU samples");
  if (a.truth.has_value() != b.truth.has_value()) Fail("the truth record was lost or made up");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const Result<format::SessionFile> file = format::ParseSession(text);
  if (!file.ok()) return 0;
  Calibrate(*file, GapPolicy::kRefuse);
  Calibrate(*file, GapPolicy::kRejectIncrements);
  const std::string written = format::FormatSession(*file, 7);  // short IMU records: more record breaks
  const Result<format::SessionFile> again = format::ParseSession(written);
  if (!again.ok()) Fail("the session written back does not read back: " + again.status().message());
  ExpectSameSession(*file, *again);
  return 0;
}
