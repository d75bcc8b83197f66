// Small sessions for the service's model-based and crash tests, and the in-process oracle that says what
// the server must answer for them: the same core, fed the same packets in the same order, so a stored β is
// compared bit for bit.
#pragma once

#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/core/calibration.h"
#include "astrocal/v1/calibration.pb.h"

namespace astrocal::testing {

struct ScriptedSession {
  std::string serial;
  std::string key;
  DeviceDescription device;
  v1::SessionHeader header;
  std::vector<v1::IngestRequest> packets;  // sequence 1, 2, …
  bool two_axis = true;
};

// A session of `duration_s` at 100 Hz with an epoch every 20 s: turns about MF z, x and y (two_axis) or about
// z only. seed varies the stars' noise and β.
ScriptedSession MakeScriptedSession(const std::string& serial, const std::string& key, bool two_axis,
                                    unsigned seed, int samples_per_packet = 2000, double duration_s = 200.0);

// What the core computes from the first `prefix` packets of a session.
struct PrefixResult {
  int64_t epochs = 0;
  int64_t samples = 0;
  int increments_used = 0;
  bool condition_holds = false;
  Status solve_status;  // of Solve() with the server's default estimator
  std::optional<Calibration> calibration;
};

class Oracle {
 public:
  // The result for the first prefix packets of session `index` (cached).
  const PrefixResult& At(const std::vector<ScriptedSession>& sessions, size_t index, int64_t prefix);

 private:
  std::map<std::pair<size_t, int64_t>, std::unique_ptr<PrefixResult>> cache_;
};

// Where a stored calibration document (its JSON) differs from the core's calibration in β or P_β,total, bit
// for bit; empty when it does not.
std::string BitsDiffer(const nlohmann::json& doc, const Calibration& truth);

// Feeds packets to a calibration as the server does (epochs first, then the IMU batch).
Status FeedPacket(const v1::IngestRequest& packet, IncrementalCalibration& job);

}  // namespace astrocal::testing
