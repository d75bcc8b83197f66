#include "calibration_text.h"

#include <fmt/format.h>

#include <cmath>
#include <iostream>
#include <optional>
#include <utility>
#include <vector>

#include "astrocal/adapter/document_json.h"

namespace astrocal::cli {

namespace {

// Text from the server's document, with control characters escaped (a name never moves the cursor).
std::string Printable(const std::string& s) {
  std::string out;
  for (const unsigned char c : s) {
    if (c < 0x20 || c == 0x7f)
      out += fmt::format("\\x{:02x}", c);
    else
      out += static_cast<char>(c);
  }
  return out;
}

// One caller of "stored_by": {"token": NAME, "certificate_subject": SUBJECT}; nullopt when not of that form.
using Actor = std::pair<std::string, std::string>;
std::optional<Actor> ActorOf(const nlohmann::json& a) {
  if (!a.is_object()) return std::nullopt;
  Actor actor;
  if (a.contains("token") && a["token"].is_string()) actor.first = a["token"].get<std::string>();
  if (a.contains("certificate_subject") && a["certificate_subject"].is_string())
    actor.second = a["certificate_subject"].get<std::string>();
  if (actor.first.empty() && actor.second.empty()) return std::nullopt;
  return actor;
}

std::string ActorText(const Actor& a) {
  if (a.second.empty()) return Printable(a.first);
  if (a.first.empty()) return "(" + Printable(a.second) + ")";
  return Printable(a.first) + " (" + Printable(a.second) + ")";
}

}  // namespace

std::string StoredByText(const nlohmann::json& document) {
  if (!document.is_object() || !document.contains("stored_by") || !document["stored_by"].is_object())
    return "";
  const nlohmann::json& by = document["stored_by"];
  const auto actor = [&](const char* key) { return by.contains(key) ? ActorOf(by[key]) : std::nullopt; };
  const std::optional<Actor> finished = actor("finished_by");
  const std::optional<Actor> opened = actor("opened_by");
  std::vector<Actor> fed;
  if (by.contains("fed_by") && by["fed_by"].is_array())
    for (const nlohmann::json& f : by["fed_by"])
      if (auto a = ActorOf(f)) fed.push_back(*a);
  std::string out;
  if (finished) out += "stored by: " + ActorText(*finished) + "\n";
  if (opened && opened != finished) out += "opened by: " + ActorText(*opened) + "\n";
  if (!fed.empty() && !(fed.size() == 1 && finished && fed.front() == *finished)) {
    out += "fed by: ";
    for (size_t i = 0; i < fed.size(); ++i) out += (i ? ", " : "") + ActorText(fed[i]);
    out += "\n";
  }
  return out;
}

void PrintCalibration(const v1::Calibration& c, bool json) {
  if (json) {
    std::cout << adapter::DocumentJson(c, 2) << "\n";  // the document, rendered from the message (issue 26)
    return;
  }
  std::cout << fmt::format("calibration {} version {} ({}, from session {}, {} {})\n", c.serial(),
                           c.version(), c.created_utc(), c.session_id(), c.estimator(),
                           c.estimator_version());
  std::cout << "  verdict: " << VerdictText(c.verdict(), c.verdict_reason()) << "\n";
  if (c.has_acceptance()) std::cout << "  acceptance limits: " << AcceptanceText(c.acceptance()) << "\n";
  if (c.has_version_change())  // SPEC §18: against the unit's version before
    std::cout << "  " << (c.version_change().shifted() ? "SHIFTED: " : "")
              << Printable(c.version_change().advice()) << "\n";
  if (c.has_type_check())  // SPEC §19: against the other units of its type
    std::cout << "  " << (c.type_check().outside() ? "OUTSIDE ITS TYPE: " : "type: ")
              << Printable(c.type_check().advice()) << "\n";
  // Who stored it (issue 12), from the document: a calibration stored before has no "stored_by".
  const nlohmann::json doc =
      nlohmann::json::parse(adapter::DocumentJson(c), nullptr, /*allow_exceptions=*/false);
  const std::string stored_by = StoredByText(doc);
  for (size_t at = 0; at < stored_by.size();) {
    const size_t end = stored_by.find('\n', at);
    std::cout << "  " << stored_by.substr(at, end - at + 1);
    at = end + 1;
  }
  const char* names[3] = {"ψ (yaw)  ", "ϑ (pitch)", "γ (roll) "};
  for (int i = 0; i < 3 && i < c.beta_deg_size(); ++i)
    std::cout << fmt::format(
        "  {} = {:+.9f}°   σ = {:.3f}″{}\n", names[i], c.beta_deg(i), c.sigma_beta_arcsec(i),
        i < c.sigma_beta_total_arcsec_size()
            ? fmt::format("   σ total (SPEC §13) = {:.3f}″", c.sigma_beta_total_arcsec(i))
            : std::string());
  const v1::SolvedEstimate& paper = c.paper();
  if (paper.beta_deg_size() == 3 && paper.sigma_beta_total_arcsec_size() == 3)
    std::cout << fmt::format("  paper's estimate {:+.6f} {:+.6f} {:+.6f}°, σ total {:.3f} {:.3f} {:.3f}″\n",
                             paper.beta_deg(0), paper.beta_deg(1), paper.beta_deg(2),
                             paper.sigma_beta_total_arcsec(0), paper.sigma_beta_total_arcsec(1),
                             paper.sigma_beta_total_arcsec(2));
  else if (paper.has_error())
    std::cout << "  paper's estimate: none (" << Printable(paper.error()) << ")\n";
  const double to_arcsec2 = std::pow(180.0 * 3600.0 / 3.14159265358979323846, 2);
  const auto matrix = [&](const char* name, const google::protobuf::RepeatedField<double>& m) {
    if (m.size() != 9) return;
    std::cout << "  " << name << " (arcsec²):\n";
    for (int r = 0; r < 3; ++r)
      std::cout << fmt::format("    {:+12.4f} {:+12.4f} {:+12.4f}\n", m[3 * r] * to_arcsec2,
                               m[3 * r + 1] * to_arcsec2, m[3 * r + 2] * to_arcsec2);
  };
  matrix("P_beta", c.p_beta_rad2());
  matrix("P_beta_total (SPEC §13)", c.p_beta_total_rad2());
  matrix("P_clb, MF", c.p_clb_rad2());
  if (c.has_model_check()) std::cout << ModelCheckText(c.model_check());
}

std::string VerdictText(v1::Verdict::Value verdict, const std::string& reason) {
  const std::string name = v1::Verdict::Value_Name(verdict);
  return (verdict == v1::Verdict::VERDICT_UNSPECIFIED ? std::string("none") : name) +
         (reason.empty() ? std::string() : " — " + Printable(reason));
}

std::string AcceptanceText(const v1::Acceptance& a) {
  std::string out;
  const char* names[3] = {"ψ", "ϑ", "γ"};
  for (int i = 0; i < 3 && i < a.sigma_total_arcsec_size(); ++i)
    if (a.sigma_total_arcsec(i) > 0)
      out += fmt::format("{}σ total {} ≤ {:g}″", out.empty() ? "" : ", ", names[i], a.sigma_total_arcsec(i));
  if (out.empty()) out = "no σ limit";
  return out + (a.allow_widened() ? "; a widened σ may pass" : "; a widened σ does not pass");
}

std::string ModelCheckText(const v1::ModelCheck& m) {
  std::string out =
      fmt::format("model check (SPEC §15) {}{}\n", m.consistent() ? "consistent" : "NOT consistent",
                  m.widened() ? " (σ widened)" : "");
  const auto line = [&out](const v1::ModelCheckTest& t, const char* indent) {
    out += fmt::format("{}{:<18} χ² {:9.2f} / {:7.2f} dof  p {:<9.3g} scale {:7.2f} (≤ {:.2f}){}\n", indent,
                       t.group(), t.chi2(), t.dof(), t.p_value(), t.scale(), t.scale_upper(),
                       t.failed() ? "  FAILS" : "");
  };
  for (const v1::ModelCheckTest& t : m.tests()) line(t, "  ");
  if (m.imu_type().sessions() > 0) {
    out += fmt::format("  pooled with {} earlier unit(s) of its IMU type:\n", m.imu_type().sessions());
    for (const v1::ModelCheckTest& t : m.imu_type().tests()) line(t, "    ");
  }
  if (!m.advice().empty()) out += "  " + m.advice() + "\n";
  return out;
}

}  // namespace astrocal::cli
