// A stored calibration, one way (issue 13): the core's Calibration → its typed summary (adapter) and its body
// (the JSON of session/, rendered once, without the header keys) → storage, which assigns the version → a
// reader gets the summary back as v1::Calibration and the document composed as header keys + body, with no
// JSON parse on any read.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "astrocal/core/calibration.h"
#include "astrocal/v1/calibration.pb.h"
#include "storage.h"

namespace astrocal::server {

// The record to store for a calibration (its version is assigned by the storage). solve_time_s goes into
// the document's summary.time_s; stored_by (who opened, fed and finished the session) into its "stored_by"
// and the summary's.
// history (GetSessionHistory's answer as JSON, without session_id), when not null, goes into "history".
CalibrationRecord MakeCalibrationRecord(const Calibration& calibration, const std::string& session_id,
                                        const std::string& created_utc, const std::string& estimator_version,
                                        double solve_time_s, const v1::Audit& stored_by,
                                        const nlohmann::ordered_json& history = nullptr);

// {"opened_by": {"token", "certificate_subject"}, "fed_by": [...], "finished_by": {...}, "cancelled_by"}: the
// actors that are set, certificate_subject only when there was one.
nlohmann::ordered_json AuditToJson(const v1::Audit& audit);

// The whole document: {"serial", "version", "created_utc", "session_id", "estimator_version", …body}.
std::string ComposeDocument(const CalibrationRecord& record);

// The stored calibration as the API answers it; calibration_json only when with_document.
Result<v1::Calibration> ToApi(const CalibrationRecord& record, bool with_document);

// Schema 1 stored the whole document: its body (the header keys removed) and its summary (from its keys).
Status ConvertSchema1Document(const std::string& document, std::string* body, std::string* summary);

}  // namespace astrocal::server
