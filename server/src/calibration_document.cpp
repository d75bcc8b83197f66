#include "calibration_document.h"

#include <fmt/format.h>
#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/wire_format_lite.h>
#include <spdlog/spdlog.h>

#include <limits>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/document_json.h"

namespace astrocal::server {

namespace {

// The fields the storage keeps in columns: not in the stored bytes, set again from the columns on reading.
void ClearColumns(v1::Calibration* c) {
  c->clear_serial();
  c->clear_version();
  c->clear_created_utc();
  c->clear_session_id();
  c->clear_estimator();
  c->clear_estimator_version();
  c->clear_calibration_json();
}

}  // namespace

CalibrationRecord MakeCalibrationRecord(const Calibration& cal, const std::string& session_id,
                                        const std::string& created_utc, const std::string& estimator_version,
                                        double solve_time_s, const v1::Audit& stored_by,
                                        const v1::SessionHistory& history,
                                        const std::optional<v1::VersionChange>& version_change,
                                        const std::optional<v1::TypeCheck>& type_check) {
  v1::Calibration c = adapter::ToProto(cal, /*with_artefacts=*/true);
  c.mutable_summary()->set_time_s(solve_time_s);
  *c.mutable_stored_by() = stored_by;
  if (history.estimates_size() > 0 || !history.note().empty()) {
    *c.mutable_history() = history;
    c.mutable_history()->clear_session_id();
  }
  if (version_change) *c.mutable_version_change() = *version_change;
  if (type_check) *c.mutable_type_check() = *type_check;
  CalibrationRecord r;
  r.serial = cal.serial;
  r.created_utc = created_utc;
  r.session_id = session_id;
  r.estimator = cal.estimate.estimator;
  r.estimator_version = estimator_version;
  ClearColumns(&c);
  r.calibration = c.SerializeAsString();
  return r;
}

Result<StoredBeta> ReadStoredBeta(const std::string& calibration) {
  using google::protobuf::internal::WireFormatLite;
  if (calibration.size() > static_cast<size_t>(std::numeric_limits<int>::max()))
    return Status(StatusCode::kInternal, "a stored calibration's message is larger than 2 GiB");
  google::protobuf::io::CodedInputStream in(reinterpret_cast<const uint8_t*>(calibration.data()),
                                            static_cast<int>(calibration.size()));
  StoredBeta out;
  const auto unreadable = [] {
    return Status(
        StatusCode::kInternal,
        "a stored calibration's message is unreadable (the database may be damaged; restore it from a "
        "backup)");
  };
  while (const uint32_t tag = in.ReadTag()) {
    const int field = WireFormatLite::GetTagFieldNumber(tag);
    std::vector<double>* into = field == v1::Calibration::kBetaDegFieldNumber ? &out.beta_deg
                                : field == v1::Calibration::kPBetaTotalRad2FieldNumber
                                    ? &out.P_beta_total_rad2
                                    : nullptr;
    if (into == nullptr) {
      if (!WireFormatLite::SkipField(&in, tag)) return unreadable();
      continue;
    }
    const auto wire = WireFormatLite::GetTagWireType(tag);
    if (wire == WireFormatLite::WIRETYPE_LENGTH_DELIMITED) {  // packed (proto3's way)
      uint32_t bytes = 0;
      if (!in.ReadVarint32(&bytes) || bytes % 8 != 0) return unreadable();
      for (uint32_t k = 0; k < bytes / 8; ++k) {
        uint64_t bits = 0;
        if (!in.ReadLittleEndian64(&bits)) return unreadable();
        into->push_back(WireFormatLite::DecodeDouble(bits));
      }
    } else if (wire == WireFormatLite::WIRETYPE_FIXED64) {  // one by one
      uint64_t bits = 0;
      if (!in.ReadLittleEndian64(&bits)) return unreadable();
      into->push_back(WireFormatLite::DecodeDouble(bits));
    } else {
      return unreadable();
    }
  }
  if (!in.ConsumedEntireMessage()) return unreadable();
  return out;
}

Result<TypeUnit> ReadTypeUnit(const std::string& calibration) {
  Result<StoredBeta> stored = ReadStoredBeta(calibration);
  if (!stored.ok()) return stored.status();
  if (stored->beta_deg.size() != 3)
    return InvalidArgument(fmt::format("it has no β ({} angles stored)", stored->beta_deg.size()));
  TypeUnit u;
  for (int i = 0; i < 3; ++i) u.beta_rad[i] = stored->beta_deg[i] * so3::kDegToRad;
  if (stored->P_beta_total_rad2.size() == 9)
    for (int i = 0; i < 9; ++i) u.P_total_rad2(i / 3, i % 3) = stored->P_beta_total_rad2[i];
  else
    u.P_total_rad2.setConstant(std::numeric_limits<double>::quiet_NaN());  // kept before §13: no σ
  return u;
}

Result<v1::Calibration> ToApi(const CalibrationRecord& r, bool with_document) {
  v1::Calibration c;
  if (!c.ParseFromString(r.calibration))
    return Status(
        StatusCode::kInternal,
        fmt::format("calibration {} version {}: its stored message is unreadable (the database may be "
                    "damaged; restore it from a backup)",
                    Quoted(r.serial), r.version));
  c.set_serial(r.serial);
  c.set_version(r.version);
  c.set_created_utc(r.created_utc);
  c.set_session_id(r.session_id);
  c.set_estimator(r.estimator);
  c.set_estimator_version(r.estimator_version);
  if (c.schema_version() == 0) c.set_schema_version(adapter::kDocumentSchemaVersion);
  if (c.verdict() == v1::Verdict::VERDICT_UNSPECIFIED) {
    // Stored before verdicts (SPEC §17, issue 25): judged by its model check alone, and said so.
    const bool widened = c.model_check().widened();
    c.set_verdict(widened ? v1::Verdict::ACCEPTED_WIDENED : v1::Verdict::ACCEPTED);
    c.set_verdict_reason(std::string("stored before verdicts were kept, judged without acceptance limits") +
                         (widened ? ": the model check widened σ_β: " + c.model_check().advice() : ""));
  }
  if (with_document) c.set_calibration_json(adapter::DocumentJson(c));
  return c;
}

Status ConvertStoredDocument(const std::string& document, std::string* calibration) {
  v1::Calibration c;
  std::string skipped;
  adapter::DocumentReadOptions options;
  options.skip_unknown_keys = true;
  options.skipped = &skipped;
  if (Status st = adapter::ReadDocument(std::string_view(document), &c, options); !st.ok()) return st;
  if (!skipped.empty())
    spdlog::warn("a stored calibration document of {} has keys this server no longer keeps, left out: {}",
                 Quoted(c.serial()), skipped);
  ClearColumns(&c);
  *calibration = c.SerializeAsString();
  return Status::Ok();
}

}  // namespace astrocal::server
