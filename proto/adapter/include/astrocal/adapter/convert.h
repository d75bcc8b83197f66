// The one place where the service's messages (proto/) and the core's data meet (DESIGN.md). Conversions from
// the wire validate as they go: every error names the field and the index, like the session file's reader.
#pragma once

#include <span>
#include <string>

#include "astrocal/core/calibration.h"
#include "astrocal/core/type_check.h"
#include "astrocal/core/version_change.h"
#include "astrocal/v1/calibration.pb.h"

namespace astrocal::adapter {

// SessionHeader → DeviceDescription (units of §12 → SI), then ValidateDevice.
Result<DeviceDescription> FromProto(const v1::SessionHeader& header);
v1::SessionHeader ToProto(const DeviceDescription& device);

// Epoch → EpochMeasurement; `where` prefixes messages ("epochs[2]"). Camera ids are mapped to indices.
Result<EpochMeasurement> FromProto(const v1::Epoch& epoch, const DeviceDescription& device,
                                   const std::string& where);
v1::Epoch ToProto(const EpochMeasurement& epoch, const DeviceDescription& device);

// ImuBatch → consecutive samples; refuses a flat array whose length is not a multiple of 3.
Result<ImuBlock> FromProto(const v1::ImuBatch& batch);
void AppendToProto(int64_t first_k, const Vector3d* rho, size_t count, v1::ImuBatch* batch);

void ToProto(const ConditionReport& condition, v1::Condition* out);

// The whole calibration (SPEC §11), the one conversion behind every document of it (document_json.h): the
// header fields a stored one has (version, created_utc, session_id, estimator_version, stored_by, history)
// are the server's to fill; the per-epoch and per-increment artefacts only with_artefacts (the server stores
// them; `solve --json` leaves them out).
v1::Calibration ToProto(const Calibration& calibration, bool with_artefacts = false);
// The increments of a session: counts, the rejected ones and the dropped epochs.
void ToProto(std::span<const Increment> used, std::span<const RejectedIncrement> rejected,
             std::span<const DroppedEpoch> dropped, v1::IncrementCounts* out);
// SPEC §18: a version against the unit's one before.
void ToProto(const VersionChange& change, v1::VersionChange* out);
void ToProto(const TypeCheck& check, v1::TypeCheck* out);
// SPEC §17: the proto's number of a verdict.
v1::Verdict::Value ToProto(Verdict verdict);

// One test of the model check (SPEC §15), both ways: a stored summary's tests are the evidence of its IMU
// type.
void ToProto(const ModelCheckTest& test, v1::ModelCheckTest* out);
ModelCheckTest FromProto(const v1::ModelCheckTest& test);

}  // namespace astrocal::adapter
