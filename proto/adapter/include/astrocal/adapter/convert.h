// The one place where the service's messages (proto/) and the core's data meet (DESIGN.md). Conversions from
// the wire validate as they go: every error names the field and the index, like the session file's reader.
#pragma once

#include <string>

#include "astrocal/core/calibration.h"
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

// The typed summary of a calibration (β, σ, P_β, P_clb, the totals, the paper's estimate, the estimator);
// the header fields (serial, version, created, session) and the document are the server's to fill.
v1::Calibration ToProto(const Calibration& calibration);
// SPEC §17: the proto's number of a verdict.
v1::Verdict::Value ToProto(Verdict verdict);

// One test of the model check (SPEC §15), both ways: a stored summary's tests are the evidence of its IMU
// type.
void ToProto(const ModelCheckTest& test, v1::ModelCheckTest* out);
ModelCheckTest FromProto(const v1::ModelCheckTest& test);

}  // namespace astrocal::adapter
