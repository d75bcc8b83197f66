// JSON of a calibration: the keys of `astrocal solve --json`, which the service's REST answers reuse.
// Units are in the key names (SPEC §1); angles of β in degrees, σ in arcseconds, covariances in rad².
#pragma once

#include <nlohmann/json.hpp>

#include "astrocal/core/calibration.h"

namespace astrocal::session {

nlohmann::ordered_json ConditionToJson(const ConditionReport& condition);
nlohmann::ordered_json IncrementsToJson(std::span<const Increment> used,
                                        std::span<const RejectedIncrement> rejected,
                                        std::span<const DroppedEpoch> dropped);
nlohmann::ordered_json CalibrationToJson(const Calibration& calibration);

}  // namespace astrocal::session
