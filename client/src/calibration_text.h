// How the server commands print a stored calibration: its summary in words, or its document as is (--json).
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "astrocal/v1/calibration.pb.h"

namespace astrocal::cli {

// The summary (β with σ and σ total, the paper's estimate, P_β, P_β,total, P_clb) and who stored it; with
// `json`, the stored document (calibration_json) as it is.
void PrintCalibration(const v1::Calibration& calibration, bool json);

// Who stored a calibration, from its document's "stored_by" (issue 12): "stored by: NAME (SUBJECT)" for the
// finish, then "opened by: …" and "fed by: …, …" when they differ from it. Empty when the document has no
// "stored_by" (calibrations stored before issue 12). Every line ends with a newline; names are printed with
// their control characters escaped.
std::string StoredByText(const nlohmann::json& document);

// SPEC §17: "ACCEPTED_WIDENED — why" (the verdict's name, a contract, and its reason), "none" for a
// calibration stored before verdicts by an older server.
std::string VerdictText(v1::Verdict::Value verdict, const std::string& reason);
// "σ total ψ ≤ 10″, …; a widened σ may pass".
std::string AcceptanceText(const v1::Acceptance& acceptance);

// The model check of SPEC §15 (issue 17): one line for the verdict, one per test, the advice.
std::string ModelCheckText(const v1::ModelCheck& check);

}  // namespace astrocal::cli
