// A stored calibration, one schema (issue 26): the core's Calibration → its v1::Calibration
// (adapter::ToProto, the artefacts, who stored it and the session's history included) → its bytes in storage,
// which assigns the version → a reader gets the message back with the storage's columns set again, and its
// document rendered from it (adapter/document_json.h): nothing is composed from two representations.
#pragma once

#include <optional>
#include <string>

#include "astrocal/core/calibration.h"
#include "astrocal/core/type_check.h"
#include "astrocal/v1/calibration.pb.h"
#include "storage.h"

namespace astrocal::server {

// The record to store for a calibration (its version is assigned by the storage). solve_time_s goes into
// its summary.time_s; stored_by (who opened, fed and finished the session) into stored_by; history
// (GetSessionHistory's answer, without session_id), when it has estimates or a note, into history; the
// comparison with the unit's version before, when there is one, into version_change.
CalibrationRecord MakeCalibrationRecord(const Calibration& calibration, const std::string& session_id,
                                        const std::string& created_utc, const std::string& estimator_version,
                                        double solve_time_s, const v1::Audit& stored_by,
                                        const v1::SessionHistory& history = {},
                                        const std::optional<v1::VersionChange>& version_change = std::nullopt,
                                        const std::optional<v1::TypeCheck>& type_check = std::nullopt);

// The β (degrees) and P_β,total (rad², 9 numbers row by row) of a stored calibration's bytes, read without
// the rest of the message (its artefacts are most of its ≈ 65 KB): what the type check (SPEC §19) needs of
// each other unit. P is empty for a calibration stored before σ_total was kept; an unreadable message is an
// error.
struct StoredBeta {
  std::vector<double> beta_deg;
  std::vector<double> P_beta_total_rad2;
};
Result<StoredBeta> ReadStoredBeta(const std::string& calibration);
// The same as one unit of its type (SPEC §19): β in radians, P_β,total NaN when none was kept; a calibration
// without a β (three angles) is an error that says so.
Result<TypeUnit> ReadTypeUnit(const std::string& calibration);

// The stored calibration as the API answers it; calibration_json (its document) only when with_document.
Result<v1::Calibration> ToApi(const CalibrationRecord& record, bool with_document);

// A document stored by schemas 1–6 (the whole document of schema 1, the body without its header keys of
// 2–6) → the serialized v1::Calibration of today (a storage::DocumentConverter). Keys since retired are
// skipped (and logged); a document that is not a calibration is refused with the key at fault.
Status ConvertStoredDocument(const std::string& document, std::string* calibration);

}  // namespace astrocal::server
