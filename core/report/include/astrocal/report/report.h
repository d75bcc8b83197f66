// The calibration report (issues 5 and 14): one self-contained HTML page (inline SVG and CSS, nothing loaded
// from elsewhere) that an engineer can sign: a header saying what made it, when and from what; β with its σ,
// P_β and P_clb; the §6 condition; the §9 validation figures; and the paper's figures. It is made from a
// calibration document (the JSON of `astrocal solve --json` with "artefacts", as the server stores it), or,
// for a session that gave no calibration, from the same keys without β: "error", "condition", "increments",
// "validation" (Fig. 2a only) and "artefacts" (the increments' axes).
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

namespace astrocal::report {

// What the document does not say about itself; each field the caller cannot fill is derived from the
// document (epochs and duration from its artefacts, IMU samples as the span of its increments).
struct ReportContext {
  std::string generated_utc{};  // when the report was written, "YYYY-MM-DDTHH:MM:SSZ"; empty: now
  std::string source{};         // e.g. "file /path/f.jsonl.gz", or "server HOST:PORT"
  std::string session_start_utc{};
  std::optional<int64_t> epochs{};     // in the session as read (usable and dropped)
  std::optional<int64_t> samples{};    // IMU samples in the session as read
  std::optional<double> duration_s{};  // first epoch to last
};

std::string RenderReportHtml(const nlohmann::json& calibration, const ReportContext& context);
std::string RenderReportHtml(const nlohmann::json& calibration);  // context from the document alone

// A unit type's report (SPEC §20, issue 28): its units, robust β and spread, and a figure per control chart
// with its limits and the rules that fired, from the JSON of GetTypeStatistics (the proto's JSON mapping with
// its field names).
std::string RenderTypeReportHtml(const nlohmann::json& statistics, const ReportContext& context);

// The reports' one style sheet.
extern const char* const kReportStyle;

// The current time in UTC, "YYYY-MM-DDTHH:MM:SSZ".
std::string UtcNow();

}  // namespace astrocal::report
