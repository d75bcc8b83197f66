// The paper's figures (SPEC §6, §9) from a calibration document, as HTML (inline SVG with captions). A
// document without β (a failed session: condition, increments and artefacts only) gets Fig. 1b and Fig. 2a,
// which need no β.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

namespace astrocal::report {

extern const char* const kBundleColours[6];

std::string FiguresHtml(const nlohmann::json& calibration);

}  // namespace astrocal::report
