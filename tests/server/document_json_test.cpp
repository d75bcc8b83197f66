// The calibration's one schema (issue 26): v1::Calibration → its JSON document → v1::Calibration is identity,
// for a calibration solved from a golden session and for a message with every field of every kind set; the
// document's shapes against the core's numbers; the reader's errors say where.
#include "astrocal/adapter/document_json.h"

#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>

#include "astrocal/adapter/convert.h"
#include "astrocal/core/calibration.h"
#include "astrocal/core/covariance.h"
#include "astrocal/core/so3.h"
#include "astrocal/format/session_file.h"
#include "calibration_document.h"

namespace astrocal {
namespace {

using google::protobuf::FieldDescriptor;
using google::protobuf::Message;
using google::protobuf::util::MessageDifferencer;

const Calibration& SolvedPaperSession() {
  static const Calibration cal = [] {
    auto file = format::ReadSessionFile(std::string(ASTROCAL_TEST_DATA_DIR) + "/golden/paper.jsonl.gz");
    EXPECT_TRUE(file.ok()) << file.status().message();
    auto incremental = IncrementalCalibration::Create(file->device);
    EXPECT_TRUE(incremental.ok());
    EXPECT_TRUE(ReplaySession(file->epochs, file->imu, *incremental).ok());
    auto solved = incremental->Solve();
    EXPECT_TRUE(solved.ok()) << solved.status().message();
    return *solved;
  }();
  return cal;
}

// A stored calibration as the server makes it: the artefacts, who stored it, its history.
v1::Calibration StoredMessage() {
  v1::Calibration c = adapter::ToProto(SolvedPaperSession(), /*with_artefacts=*/true);
  c.set_version(3);
  c.set_created_utc("2026-12-21T10:00:00Z");
  c.set_session_id("s-0001");
  c.set_estimator_version("astrocal test");
  c.mutable_summary()->set_time_s(1.25);
  c.mutable_stored_by()->mutable_opened_by()->set_token("station-7");
  c.mutable_stored_by()->mutable_opened_by()->set_certificate_subject("CN=station-7");
  c.mutable_stored_by()->add_fed_by()->set_token("station-7");
  c.mutable_stored_by()->mutable_finished_by()->set_token("line-mes");
  v1::Estimate* e = c.mutable_history()->add_estimates();
  e->set_epoch_n(int64_t{1} << 40);  // beyond 2^32: a 64-bit integer, a string in the document
  e->add_beta_deg(32.0);
  e->mutable_condition()->set_holds(true);
  return c;
}

void ExpectIdentity(const v1::Calibration& c) {
  const std::string text = adapter::DocumentJson(c);
  v1::Calibration back;
  const Status read = adapter::ReadDocument(std::string_view(text), &back);
  ASSERT_TRUE(read.ok()) << read.message();
  std::string differences;
  MessageDifferencer d;
  d.ReportDifferencesToString(&differences);
  EXPECT_TRUE(d.Compare(c, back)) << differences;
  EXPECT_EQ(adapter::DocumentJson(back), text);  // and rendered again, the same text
}

TEST(Document, AStoredCalibrationIsItsDocumentReadBack) {
  v1::Calibration c = StoredMessage();
  ExpectIdentity(c);
  c.clear_calibration_json();
  c.set_calibration_json(adapter::DocumentJson(c));  // gRPC's copy is never in the document
  EXPECT_EQ(adapter::DocumentJson(c).find("calibration_json"), std::string::npos);
}

// Every field of the message and of the messages it holds set to a value of its own: a number from a
// counter (fractional for doubles), a string, an enum's second value, shaped lists at their shape's size.
void Fill(Message* m, int depth, int* counter) {
  const auto* d = m->GetDescriptor();
  const auto* re = m->GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const FieldDescriptor* f = d->field(i);
    const v1::Rendering& r = f->options().GetExtension(v1::rendering);
    if (r.hidden()) continue;
    const int n = !f->is_repeated()         ? 1
                  : r.shape() == "3x3"      ? 9
                  : r.shape() == "3x3 list" ? 18
                  : r.shape() == "3 list"   ? 6
                                            : 2;
    for (int k = 0; k < n; ++k) {
      const int v = ++*counter;
      const bool rep = f->is_repeated();
      switch (f->cpp_type()) {
        case FieldDescriptor::CPPTYPE_DOUBLE:
          rep ? re->AddDouble(m, f, v + 0.125) : re->SetDouble(m, f, v + 0.125);
          break;
        case FieldDescriptor::CPPTYPE_FLOAT:
          rep ? re->AddFloat(m, f, v + 0.5f) : re->SetFloat(m, f, v + 0.5f);
          break;
        case FieldDescriptor::CPPTYPE_INT32:
          rep ? re->AddInt32(m, f, -v) : re->SetInt32(m, f, -v);
          break;
        case FieldDescriptor::CPPTYPE_INT64:
          rep ? re->AddInt64(m, f, (int64_t{1} << 45) + v) : re->SetInt64(m, f, (int64_t{1} << 45) + v);
          break;
        case FieldDescriptor::CPPTYPE_UINT32:
          rep ? re->AddUInt32(m, f, v) : re->SetUInt32(m, f, v);
          break;
        case FieldDescriptor::CPPTYPE_UINT64:
          rep ? re->AddUInt64(m, f, v) : re->SetUInt64(m, f, v);
          break;
        case FieldDescriptor::CPPTYPE_BOOL:
          rep ? re->AddBool(m, f, true) : re->SetBool(m, f, true);
          break;
        case FieldDescriptor::CPPTYPE_ENUM:
          rep ? re->AddEnumValue(m, f, 1) : re->SetEnumValue(m, f, 1);
          break;
        case FieldDescriptor::CPPTYPE_STRING:
          rep ? re->AddString(m, f, "s" + std::to_string(v)) : re->SetString(m, f, "s" + std::to_string(v));
          break;
        case FieldDescriptor::CPPTYPE_MESSAGE:
          if (depth < 4) Fill(rep ? re->AddMessage(m, f) : re->MutableMessage(m, f), depth + 1, counter);
          break;
      }
    }
  }
}

TEST(Document, EveryFieldOfEveryKindIsItsDocumentReadBack) {
  v1::Calibration c;
  int counter = 0;
  Fill(&c, 0, &counter);
  ASSERT_GT(counter, 300);
  ExpectIdentity(c);
  // And every field at its default (an empty calibration): the nulls and the left-out keys read back too.
  ExpectIdentity(v1::Calibration());
  // A matrix that is not there is null; shaped fields of a wrong count are rendered flat, and read back.
  EXPECT_TRUE(nlohmann::json::parse(adapter::DocumentJson(v1::Calibration()))["P_beta_rad2"].is_null());
  v1::Calibration odd;
  for (int i = 0; i < 18; ++i) odd.add_p_beta_rad2(i + 0.5);  // two matrices in a field of one
  for (int i = 0; i < 4; ++i) odd.add_c_vf_mf(i);
  for (int i = 0; i < 10; ++i) odd.add_p_mfa_rad2(i);  // not a whole number of matrices
  for (int i = 0; i < 4; ++i) odd.mutable_systematics()->add_camera_errors_arcsec(i);
  ExpectIdentity(odd);
  EXPECT_EQ(nlohmann::json::parse(adapter::DocumentJson(odd))["P_beta_rad2"].size(), 18u);
}

TEST(Document, NumbersThatAreNotFiniteAreNullAndTheMappingsWordsAreRead) {
  v1::Calibration c;
  c.add_beta_deg(std::numeric_limits<double>::quiet_NaN());
  c.add_beta_deg(std::numeric_limits<double>::infinity());
  const nlohmann::json doc = nlohmann::json::parse(adapter::DocumentJson(c));
  EXPECT_TRUE(doc["beta_deg"][0].is_null());
  EXPECT_TRUE(doc["beta_deg"][1].is_null());
  v1::Calibration back;
  ASSERT_TRUE(adapter::ReadDocument(doc, &back).ok());
  EXPECT_TRUE(std::isnan(back.beta_deg(0)));  // not finite: read back as NaN (README)
  // A history stored by an earlier server in the proto3 JSON mapping writes them as words.
  ASSERT_TRUE(adapter::ReadDocument(std::string_view(R"({"history": {"estimates": [{"beta_deg":
                                        ["NaN", "Infinity", "-Infinity"]}]}})"),
                                    &back)
                  .ok());
  EXPECT_TRUE(std::isnan(back.history().estimates(0).beta_deg(0)));
  EXPECT_EQ(back.history().estimates(0).beta_deg(1), std::numeric_limits<double>::infinity());
  EXPECT_EQ(back.history().estimates(0).beta_deg(2), -std::numeric_limits<double>::infinity());
  EXPECT_FALSE(adapter::ReadDocument(std::string_view(R"({"beta_deg": ["one"]})"), &back).ok());
  EXPECT_EQ(adapter::ReadDocument(std::string_view(R"({"version": -1e10})"), &back).message(),
            "$.version: the number is out of range");
}

TEST(Document, MatricesAreThreeRowsOfTheCoresNumbersAndAbsentPartsAreNullOrLeftOut) {
  const Calibration& cal = SolvedPaperSession();
  const nlohmann::json doc = nlohmann::json::parse(adapter::DocumentJson(adapter::ToProto(cal, true)));
  ASSERT_EQ(doc["P_beta_rad2"].size(), 3u);
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) {
      EXPECT_EQ(doc["P_beta_rad2"][r][k].get<double>(), cal.estimate.P_beta_rad2(r, k));
      EXPECT_EQ(doc["C_vf_mf"][r][k].get<double>(), cal.estimate.C_vf_to_mf(r, k));
      EXPECT_EQ(doc["P_clb_rad2"][r][k].get<double>(), cal.P_clb_rad2(r, k));
      EXPECT_EQ(doc["P_mfa_rad2"][5][r][k].get<double>(), cal.P_mfa_rad2[5](r, k));
      EXPECT_EQ(doc["artefacts"]["increments"][2]["A_imu"][r][k].get<double>(),
                cal.increments[2].A_imu(r, k));
    }
  EXPECT_EQ(doc["P_mfa_rad2"].size(), cal.P_mfa_rad2.size());
  EXPECT_EQ(doc["beta_deg"][1].get<double>(), cal.estimate.beta_rad[1] * so3::kRadToDeg);
  EXPECT_EQ(doc["sigma_beta_total_arcsec"][2].get<double>(),
            SigmaOf(cal.estimate.P_beta_total_rad2)[2] * so3::kRadToArcsec);
  EXPECT_EQ(doc["imu_samples"].get<int64_t>(), cal.imu_samples);  // a count as a number
  EXPECT_EQ(doc["schema_version"], adapter::kDocumentSchemaVersion);
  EXPECT_TRUE(doc["acceptance"]["sigma_total_arcsec"][0].is_null());  // no limit for that angle
  EXPECT_TRUE(doc["model_check"].is_object());                        // the batch estimator's
  EXPECT_EQ(doc["model_check"]["imu_type"]["key"], cal.estimate.model_check->imu_type);

  Calibration without = cal;
  without.paper.reset();
  without.paper_status.clear();
  without.cramer_rao.reset();
  without.estimate.model_check.reset();
  without.acceptance.sigma_total_rad = Vector3d(0, 2e-5, 0);
  const nlohmann::json bare = nlohmann::json::parse(adapter::DocumentJson(adapter::ToProto(without)));
  EXPECT_TRUE(bare.contains("paper") && bare["paper"].is_null());
  EXPECT_TRUE(bare.contains("cramer_rao") && bare["cramer_rao"].is_null());
  EXPECT_FALSE(bare.contains("model_check"));
  EXPECT_FALSE(bare.contains("artefacts"));  // `solve --json` leaves them out
  EXPECT_NEAR(bare["acceptance"]["sigma_total_arcsec"][1].get<double>(), 2e-5 * so3::kRadToArcsec, 1e-12);
  EXPECT_TRUE(bare["acceptance"]["sigma_total_arcsec"][2].is_null());

  without.paper_status = "the paper's Gauss–Newton did not converge";
  const nlohmann::json failed = nlohmann::json::parse(adapter::DocumentJson(adapter::ToProto(without)));
  EXPECT_EQ(failed["paper"], nlohmann::json::parse(R"({"estimator": "paper", "error": "the paper's )"
                                                   R"(Gauss–Newton did not converge"})"));
}

TEST(Document, TheReaderSaysWhereADocumentIsNotACalibration) {
  const auto error = [](const std::string& text, const adapter::DocumentReadOptions& options = {}) {
    v1::Calibration c;
    return adapter::ReadDocument(std::string_view(text), &c, options);
  };
  Status st = error(R"({"P_beta_rad2": [[1, 0, 0], [0, 1], [0, 0, 1]]})");
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(st.message(), "$.P_beta_rad2[1]: 3 numbers are expected");
  st = error(R"({"validation": {"residuals": [{"to_epoch": 3, "f_arcsec": [1, "two", 3]}]}})");
  EXPECT_EQ(st.message(), "$.validation.residuals[0].f_arcsec[1]: a number is expected");
  st = error(R"({"imu_samples": 1.5})");
  EXPECT_EQ(st.message(), "$.imu_samples: not a whole number");
  st = error(R"({"version": 4294967296})");
  EXPECT_EQ(st.message(), "$.version: the number is out of range");
  st = error(R"({"verdict": "SPLENDID"})");
  EXPECT_EQ(st.message(), "$.verdict: \"SPLENDID\" is not a astrocal.v1.Verdict.Value");
  st = error(R"({"paper": {"summary": {}}})");
  EXPECT_EQ(st.message(), "$.paper.summary: SolvedEstimate has no key \"summary\"");
  st = error(R"({"calibration_json": "{}"})");  // gRPC's copy is not a key of the document
  EXPECT_FALSE(st.ok());
  EXPECT_FALSE(error("[1, 2]").ok());
  EXPECT_EQ(error("{").message(), "the document is not JSON");

  // An earlier server's keys since retired are skipped when asked, and named.
  std::string skipped;
  adapter::DocumentReadOptions options;
  options.skip_unknown_keys = true;
  options.skipped = &skipped;
  v1::Calibration c;
  ASSERT_TRUE(adapter::ReadDocument(std::string_view(R"({"paper": {"summary": {}, "beta_deg": [1, 2, 3]},
                                                         "retired": 1, "P_beta_rad2": [1, 2, 3, 4, 5, 6, 7, 8, 9]})"),
                                    &c, options)
                  .ok());
  EXPECT_EQ(skipped, "paper.summary, retired");
  EXPECT_EQ(c.paper().beta_deg_size(), 3);
  EXPECT_EQ(c.p_beta_rad2_size(), 9);  // a flat matrix of an older document is read too
  EXPECT_EQ(c.p_beta_rad2(5), 6.0);
}

// SPEC §19: the type check reads β and P_β,total of each other unit's stored bytes without the rest of the
// message: the same numbers as the whole message parsed, for the server's message and one with every field
// of every kind; a message cut short or damaged is an error, never numbers.
TEST(Document, TheBetaOfAStoredCalibrationIsReadWithoutTheRestAsTheWholeMessageHasIt) {
  const auto expect_same = [](const v1::Calibration& c) {
    auto got = server::ReadStoredBeta(c.SerializeAsString());
    ASSERT_TRUE(got.ok()) << got.status().message();
    EXPECT_EQ(got->beta_deg, std::vector<double>(c.beta_deg().begin(), c.beta_deg().end()));
    EXPECT_EQ(got->P_beta_total_rad2,
              std::vector<double>(c.p_beta_total_rad2().begin(), c.p_beta_total_rad2().end()));
  };
  const v1::Calibration stored = StoredMessage();
  ASSERT_EQ(stored.beta_deg_size(), 3);
  ASSERT_EQ(stored.p_beta_total_rad2_size(), 9);
  ASSERT_TRUE(stored.has_artefacts());
  expect_same(stored);
  v1::Calibration every;
  int counter = 0;
  Fill(&every, 0, &counter);
  expect_same(every);
  v1::Calibration without;  // kept before σ_total was (§13): β only
  without.add_beta_deg(1.0), without.add_beta_deg(2.0), without.add_beta_deg(3.0);
  expect_same(without);
  const std::string bytes = stored.SerializeAsString();
  EXPECT_FALSE(server::ReadStoredBeta(bytes.substr(0, bytes.size() / 2)).ok());
  EXPECT_FALSE(server::ReadStoredBeta(std::string("\x3a\x05\x01", 3)).ok());  // field 7, 5 bytes: not doubles
  EXPECT_FALSE(server::ReadStoredBeta(std::string("\xff\xff\xff", 3)).ok());
}

}  // namespace
}  // namespace astrocal
