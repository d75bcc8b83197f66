// The calibration report (issue 5): one self-contained HTML page (inline SVG, nothing loaded from elsewhere)
// with the paper's figures and a table, made from a calibration document (the JSON of `astrocal solve --json`
// with "artefacts", as the server stores it).
#pragma once

#include <nlohmann/json.hpp>
#include <string>

namespace astrocal::cli {

std::string RenderReportHtml(const nlohmann::json& calibration);

}  // namespace astrocal::cli
