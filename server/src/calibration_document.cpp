#include "calibration_document.h"

#include <fmt/format.h>
#include <simdjson.h>

#include <nlohmann/json.hpp>

#include "astrocal/adapter/convert.h"
#include "astrocal/format/calibration_json.h"

namespace astrocal::server {

namespace {

using nlohmann::ordered_json;

constexpr const char* kHeaderKeys[] = {"serial", "version", "created_utc", "session_id", "estimator_version"};

ordered_json ActorToJson(const v1::Actor& a) {
  ordered_json j = {{"token", a.token()}};
  if (!a.certificate_subject().empty()) j["certificate_subject"] = a.certificate_subject();
  return j;
}

}  // namespace

nlohmann::ordered_json AuditToJson(const v1::Audit& audit) {
  ordered_json j = ordered_json::object();
  if (audit.has_opened_by()) j["opened_by"] = ActorToJson(audit.opened_by());
  j["fed_by"] = ordered_json::array();
  for (const v1::Actor& a : audit.fed_by()) j["fed_by"].push_back(ActorToJson(a));
  if (audit.has_finished_by()) j["finished_by"] = ActorToJson(audit.finished_by());
  if (audit.has_cancelled_by()) j["cancelled_by"] = ActorToJson(audit.cancelled_by());
  return j;
}

CalibrationRecord MakeCalibrationRecord(const Calibration& cal, const std::string& session_id,
                                        const std::string& created_utc, const std::string& estimator_version,
                                        double solve_time_s, const v1::Audit& stored_by,
                                        const nlohmann::ordered_json& history) {
  ordered_json body = format::CalibrationToJson(cal);
  body.erase("serial");  // a header key: the record's
  body["summary"]["time_s"] = solve_time_s;
  body["artefacts"] = format::CalibrationArtefactsToJson(cal);
  body["stored_by"] = AuditToJson(stored_by);
  if (!history.is_null()) body["history"] = history;
  CalibrationRecord r;
  r.serial = cal.serial;
  r.created_utc = created_utc;
  r.session_id = session_id;
  r.estimator = cal.estimate.estimator;
  r.estimator_version = estimator_version;
  v1::Calibration summary = adapter::ToProto(cal);
  *summary.mutable_stored_by() = stored_by;
  r.summary = summary.SerializeAsString();
  r.body = body.dump(-1, ' ', false, ordered_json::error_handler_t::replace);
  return r;
}

std::string ComposeDocument(const CalibrationRecord& r) {
  const ordered_json header = {{"serial", r.serial},
                               {"version", r.version},
                               {"created_utc", r.created_utc},
                               {"session_id", r.session_id},
                               {"estimator_version", r.estimator_version}};
  std::string out = header.dump(-1, ' ', false, ordered_json::error_handler_t::replace);
  // Both are JSON objects: the header without its closing brace, then the body's keys.
  const size_t open = r.body.find('{');
  if (open == std::string::npos) return out;
  const size_t first = r.body.find_first_not_of(" \t\r\n", open + 1);
  if (first == std::string::npos || r.body[first] == '}') return out;
  out.pop_back();
  out += ',';
  out.append(r.body, open + 1, std::string::npos);
  return out;
}

Result<v1::Calibration> ToApi(const CalibrationRecord& r, bool with_document) {
  v1::Calibration c;
  if (!c.ParseFromString(r.summary))
    return Status(StatusCode::kInternal, "calibration " + r.serial + " version " + std::to_string(r.version) +
                                             ": its stored summary is unreadable (the database is damaged?)");
  c.set_serial(r.serial);
  c.set_version(r.version);
  c.set_created_utc(r.created_utc);
  c.set_session_id(r.session_id);
  c.set_estimator(r.estimator);
  c.set_estimator_version(r.estimator_version);
  if (c.verdict() == v1::Verdict::VERDICT_UNSPECIFIED) {
    // Stored before verdicts (SPEC §17, issue 25): judged by its model check alone, and said so.
    const bool widened = c.model_check().widened();
    c.set_verdict(widened ? v1::Verdict::ACCEPTED_WIDENED : v1::Verdict::ACCEPTED);
    c.set_verdict_reason(std::string("stored before verdicts were kept, judged without acceptance limits") +
                         (widened ? ": the model check widened σ_β: " + c.model_check().advice() : ""));
  }
  if (with_document) {
    // A damaged database is found here, and said, rather than served as a document no client can read.
    simdjson::dom::parser parser;
    simdjson::dom::element body;
    const auto error = parser.parse(r.body).get(body);
    if (error || !body.is_object())
      return Status(
          StatusCode::kInternal,
          fmt::format("the stored document of unit {} version {} is damaged ({}): the database may be "
                      "damaged; restore it from a backup (its numbers are still read by ListCalibrations)",
                      Quoted(r.serial), r.version,
                      error ? simdjson::error_message(error) : "not a JSON object"));
    c.set_calibration_json(ComposeDocument(r));
  }
  return c;
}

Status ConvertSchema1Document(const std::string& document, std::string* body, std::string* summary) {
  ordered_json doc = ordered_json::parse(document, nullptr, false);
  if (doc.is_discarded() || !doc.is_object())
    return Status(StatusCode::kInternal, "the document is not JSON");
  v1::Calibration c;
  // Numbers of a key that may be missing (documents older than a key have none of it).
  const auto numbers = [](const ordered_json& j, google::protobuf::RepeatedField<double>* out) {
    if (!j.is_array()) return;
    for (const auto& x : j) {
      if (x.is_number()) out->Add(x.get<double>());
      if (x.is_array())
        for (const auto& y : x)
          if (y.is_number()) out->Add(y.get<double>());
    }
  };
  const ordered_json none;
  const auto key = [&](const ordered_json& j, const char* name) -> const ordered_json& {
    return j.is_object() && j.contains(name) ? j[name] : none;
  };
  if (key(doc, "estimator").is_string()) c.set_estimator(doc["estimator"].get<std::string>());
  numbers(key(doc, "beta_deg"), c.mutable_beta_deg());
  numbers(key(doc, "sigma_beta_arcsec"), c.mutable_sigma_beta_arcsec());
  numbers(key(doc, "P_beta_rad2"), c.mutable_p_beta_rad2());
  numbers(key(doc, "P_clb_rad2"), c.mutable_p_clb_rad2());
  numbers(key(doc, "sigma_beta_total_arcsec"), c.mutable_sigma_beta_total_arcsec());
  numbers(key(doc, "P_beta_total_rad2"), c.mutable_p_beta_total_rad2());
  const ordered_json& paper = key(doc, "paper");
  numbers(key(paper, "beta_deg"), c.mutable_paper_beta_deg());
  numbers(key(paper, "sigma_beta_total_arcsec"), c.mutable_paper_sigma_beta_total_arcsec());
  for (const char* k : kHeaderKeys) doc.erase(k);
  *body = doc.dump(-1, ' ', false, ordered_json::error_handler_t::replace);
  *summary = c.SerializeAsString();
  return Status::Ok();
}

}  // namespace astrocal::server
