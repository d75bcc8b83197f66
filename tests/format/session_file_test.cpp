// SPEC §12 reader and writer: exact round trips, gzip, and a clear message naming line, record and field for
// every kind of bad input.
#include "astrocal/format/session_file.h"

#include <gtest/gtest.h>
#include <zlib.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include "astrocal/core/so3.h"
#include "astrocal/core/utc.h"
#include "synthetic_session.h"

namespace astrocal::format {
namespace {

std::string TempPath(const std::string& name) {
  return (std::filesystem::temp_directory_path() /
          ("astrocal_test_" + std::to_string(::getpid()) + "_" + name))
      .string();
}

SessionFile SmallSession() {
  testing::SyntheticOptions o;
  o.duration_s = 130.0;
  o.turns = {{30.0, 10.0, Vector3d::UnitZ(), 0.2}, {70.0, 10.0, Vector3d::UnitX(), 0.2}};
  o.stars_per_camera = 4;
  o.star_sigma_rad = 1e-5;
  return testing::SyntheticStation(o).Generate().file;
}

TEST(SessionFile, RoundTripIsExact) {
  const SessionFile s = SmallSession();
  const std::string text = FormatSession(s);
  const auto back = ParseSession(text);
  ASSERT_TRUE(back.ok()) << back.status().message();
  // Unit-free numbers come back bit for bit; numbers converted from interface units (deg, arcsec) to within
  // one rounding of the conversion.
  ASSERT_EQ(back->epochs.size(), s.epochs.size());
  ASSERT_EQ(back->imu.size(), 1u);
  EXPECT_TRUE(back->imu[0].rho_rad == s.imu[0].rho_rad);
  for (size_t n = 0; n < s.epochs.size(); ++n) {
    EXPECT_EQ(back->epochs[n].t_s, s.epochs[n].t_s);
    ASSERT_EQ(back->epochs[n].stars.size(), s.epochs[n].stars.size());
    for (size_t j = 0; j < s.epochs[n].stars.size(); ++j) {
      EXPECT_EQ(back->epochs[n].stars[j].b_cf, s.epochs[n].stars[j].b_cf);
      EXPECT_EQ(back->epochs[n].stars[j].r_gcrs, s.epochs[n].stars[j].r_gcrs);
      EXPECT_NEAR(back->epochs[n].stars[j].sigma_rad / s.epochs[n].stars[j].sigma_rad, 1.0, 1e-15);
    }
    EXPECT_LT((*back->epochs[n].enu_rad - *s.epochs[n].enu_rad).norm(), 1e-15);
  }
  EXPECT_LT((back->device.cameras[1].alpha_rad - s.device.cameras[1].alpha_rad).norm(), 1e-16);
  EXPECT_NEAR(back->device.imu.arw_rad_per_sqrt_s / s.device.imu.arw_rad_per_sqrt_s, 1.0, 1e-15);
  EXPECT_EQ(back->device.imu.t_imu0_s, s.device.imu.t_imu0_s);
  ASSERT_TRUE(back->truth.has_value());
  EXPECT_LT((*back->truth->beta_rad - *s.truth->beta_rad).norm(), 1e-15);
}

TEST(SessionFile, StreamOrderPutsEachEpochBeforeTheSampleThatClosesIt) {
  const SessionFile s = SmallSession();
  const std::string text = FormatSession(s);
  const std::string header = text.substr(0, text.find('\n') + 1);
  // Walk the records after the header: when an epoch appears, no sample past its time may have come before.
  double last_sample_time = -1e9;
  size_t pos = header.size();
  int epochs = 0;
  while (pos < text.size()) {
    const size_t nl = text.find('\n', pos);
    const std::string line = text.substr(pos, nl - pos);
    pos = nl + 1;
    if (line.find("\"type\":\"end\"") != std::string::npos) break;
    const auto one = ParseSession(header + line + "\n{\"type\":\"end\"}\n");
    ASSERT_TRUE(one.ok()) << one.status().message();
    if (!one->epochs.empty()) {
      EXPECT_LE(last_sample_time, one->epochs[0].t_s);
      ++epochs;
    }
    for (const ImuBlock& b : one->imu)
      last_sample_time = s.device.imu.SampleTime(b.first_k + static_cast<int64_t>(b.rho_rad.size()) - 1);
  }
  EXPECT_EQ(epochs, static_cast<int>(s.epochs.size()));
}

TEST(SessionFile, GzipRoundTripAndSameBytesForSameSession) {
  const SessionFile s = SmallSession();
  const std::string a = TempPath("a.jsonl.gz"), b = TempPath("b.jsonl.gz"), plain = TempPath("c.jsonl");
  ASSERT_TRUE(WriteSessionFile(s, a).ok());
  ASSERT_TRUE(WriteSessionFile(s, b).ok());
  ASSERT_TRUE(WriteSessionFile(s, plain).ok());
  std::ifstream fa(a, std::ios::binary), fb(b, std::ios::binary);
  const std::string ba((std::istreambuf_iterator<char>(fa)), {}),
      bb((std::istreambuf_iterator<char>(fb)), {});
  EXPECT_TRUE(ba == bb);
  EXPECT_EQ(static_cast<unsigned char>(ba[0]), 0x1f);  // gzip magic
  const auto ra = ReadSessionFile(a), rp = ReadSessionFile(plain);
  ASSERT_TRUE(ra.ok()) << ra.status().message();
  ASSERT_TRUE(rp.ok()) << rp.status().message();
  EXPECT_TRUE(FormatSession(*ra) == FormatSession(*rp));
  std::filesystem::remove(a);
  std::filesystem::remove(b);
  std::filesystem::remove(plain);
}

TEST(SessionFile, TruncatedGzipIsReportedNotCrashed) {
  const SessionFile s = SmallSession();
  const std::string path = TempPath("trunc.jsonl.gz");
  ASSERT_TRUE(WriteSessionFile(s, path).ok());
  std::filesystem::resize_file(path, std::filesystem::file_size(path) / 2);
  const auto r = ReadSessionFile(path);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find(path), std::string::npos);
  std::filesystem::remove(path);
  EXPECT_NE(ReadSessionFile(TempPath("does-not-exist")).status().message().find("cannot open"),
            std::string::npos);
}

// A minimal valid session as text, for editing one field at a time.
const char* kHeader =
    R"({"type":"header","format":"astrocal-session","version":1,"serial":"HX-0001","t0_utc":"2026-02-10T19:00:00Z",)"
    R"("site":{"latitude_deg":55.7,"longitude_deg":37.6,"height_m":200.0},)"
    R"("imu":{"period_s":0.005,"t_imu0_s":0.0028,"sigma_misalignment_arcsec":3.0,"sigma_scale_factor":1e-5,)"
    R"("arw_deg_per_sqrt_h":0.0012,"sigma_bias_deg_per_h":0.007},)"
    R"("cameras":[{"id":1,"alpha_deg":[0,0,0],"alpha_cov_arcsec2":[[0,0,0],[0,0,0],[0,0,0]],"sigma_star_arcsec":2.0},)"
    R"({"id":2,"alpha_deg":[3,9,0.5],"alpha_cov_arcsec2":[[2.25,0,0],[0,2.25,0],[0,0,2.25]],"sigma_star_arcsec":2.0}]})";
const char* kEpoch1 =
    R"({"type":"epoch","n":1,"t_s":3.1,"stars":[{"camera":1,"b":[0,0,1],"r":[0,1,0]},{"camera":2,"b":[0.6,0,0.8],"r":[0,0.8,0.6]}]})";
const char* kImu = R"({"type":"imu","k":0,"rho_rad":[[1e-7,0,0],[1e-7,0,0]]})";

std::string Doc(std::initializer_list<std::string> lines) {
  std::string out;
  for (const auto& l : lines) out += l + "\n";
  return out;
}

void ExpectError(const std::string& text, const std::string& fragment) {
  const auto r = ParseSession(text);
  ASSERT_FALSE(r.ok()) << "accepted: " << text.substr(0, 200);
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find(fragment), std::string::npos)
      << "message: " << r.status().message() << "\nexpected to contain: " << fragment;
}

std::string Replace(std::string s, const std::string& from, const std::string& to) {
  const size_t p = s.find(from);
  EXPECT_NE(p, std::string::npos) << from;
  return s.replace(p, from.size(), to);
}

// Issue 28: the unit's type as the line names it, an optional header key; kept through a round trip, and a
// bad one named.
TEST(SessionFile, TheUnitTypeIsKeptAndABadOneIsNamed) {
  SessionFile s = SmallSession();
  s.device.unit_type = "SNS-4 rev B — «Север»";  // UTF-8 as it is
  const auto back = ParseSession(FormatSession(s));
  ASSERT_TRUE(back.ok()) << back.status().message();
  EXPECT_EQ(back->device.unit_type, s.device.unit_type);
  s.device.unit_type.clear();
  const std::string unnamed = FormatSession(s);
  EXPECT_EQ(unnamed.find("unit_type"), std::string::npos);  // not written when not named
  EXPECT_TRUE(ParseSession(unnamed)->device.unit_type.empty());
  const std::string end = "{\"type\":\"end\"}";
  ExpectError(
      Doc({Replace(kHeader, "\"serial\":\"HX-0001\",", "\"serial\":\"HX-0001\",\"unit_type\":7,"), end}),
      "header: \"unit_type\" must be a string");
  ExpectError(
      Doc({Replace(kHeader, "\"serial\":\"HX-0001\",", "\"serial\":\"HX-0001\",\"unit_type\":\"a\\tb\","),
           end}),
      "header: \"unit_type\" must be at most 64 bytes without control characters");
  ExpectError(Doc({Replace(kHeader, "\"serial\":\"HX-0001\",",
                           "\"serial\":\"HX-0001\",\"unit_type\":\"" + std::string(65, 'x') + "\","),
                   end}),
              "\"unit_type\" must be at most 64 bytes");
  // '/' would not be a path segment of /v1/types/{unit_type}; a space at an end, a second type that looks
  // like the first.
  ExpectError(
      Doc({Replace(kHeader, "\"serial\":\"HX-0001\",", "\"serial\":\"HX-0001\",\"unit_type\":\"SNS/4\","),
           end}),
      "header: \"unit_type\" must not contain '/'");
  ExpectError(
      Doc({Replace(kHeader, "\"serial\":\"HX-0001\",", "\"serial\":\"HX-0001\",\"unit_type\":\" SNS-4\","),
           end}),
      "header: \"unit_type\" must not start or end with a space");
}

TEST(SessionFile, MinimalSessionParses) {
  const auto r = ParseSession(Doc({kHeader, kImu, kEpoch1, "{\"type\":\"end\"}"}));
  ASSERT_TRUE(r.ok()) << r.status().message();
  EXPECT_EQ(r->device.cameras.size(), 2u);
  EXPECT_EQ(r->epochs[0].stars[1].camera_index, 1);
  EXPECT_DOUBLE_EQ(r->epochs[0].stars[0].sigma_rad, 2.0 * so3::kArcsecToRad);  // camera default
}

TEST(SessionFile, EveryBadInputNamesLineRecordAndField) {
  const std::string end = "{\"type\":\"end\"}";
  ExpectError(Doc({kImu, kHeader, end}), "line 1: the first record must be the header, got \"imu\"");
  ExpectError(Doc({Replace(kHeader, "\"serial\":\"HX-0001\",", ""), end}),
              "line 1: header: \"serial\" is missing");
  ExpectError(Doc({Replace(kHeader, "\"period_s\":0.005", "\"period_s\":-1"), end}),
              "line 1: header: \"imu.period_s\" is -1: the IMU period must be in [1e-05, 1] s");
  ExpectError(Doc({Replace(kHeader, "\"height_m\":200.0", "\"height_m\":\"high\""), end}),
              "header: site: \"height_m\" must be a number");
  ExpectError(Doc({Replace(kHeader, "2026-02-10T19:00:00Z", "yesterday"), end}), "\"t0_utc\" is not valid");
  ExpectError(Doc({Replace(kHeader, "\"version\":1", "\"version\":2"), end}), "this reader knows version 1");
  ExpectError(Doc({Replace(kHeader, "\"alpha_deg\":[0,0,0]", "\"alpha_deg\":[0,1,0]"), end}),
              "the first camera is VF");
  ExpectError(Doc({kHeader, kImu, Replace(kEpoch1, "\"b\":[0,0,1]", "\"b\":[0,0,0.71]"), end}),
              "line 3: epoch 1: star 0: \"b\" is not a unit vector (|b| = 0.71)");
  ExpectError(Doc({kHeader, Replace(kEpoch1, "\"b\":[0,0,1]", "\"b\":[0,0,NaN]"), end}),
              "line 2: not valid JSON");
  ExpectError(Doc({Replace(kHeader, "\"id\":1,", "\"id\":4294967297,"), end}),
              "line 1: header: camera 0: \"id\" is 4294967297: a camera id is a 32-bit integer");
  ExpectError(Doc({kHeader, Replace(kEpoch1, "\"camera\":2", "\"camera\":7"), end}),
              "line 2: epoch 1: star 1: \"camera\" 7 is not a camera of the header");
  ExpectError(Doc({kHeader, Replace(kEpoch1, "\"r\":[0,1,0]", "\"r\":[0,1]"), end}),
              "epoch 1: star 0: \"r\" must be an array of 3 numbers");
  ExpectError(Doc({kHeader, kEpoch1, Replace(kEpoch1, "\"t_s\":3.1", "\"t_s\":2.0"), end}),
              "line 3: epoch 1: \"n\" does not follow epoch 1 (line 2): epochs out of order");
  ExpectError(Doc({kHeader, kEpoch1,
                   Replace(Replace(kEpoch1, "\"n\":1", "\"n\":2"), "\"t_s\":3.1", "\"t_s\":2.0"), end}),
              "line 3: epoch 2: \"t_s\" = 2 s is not after epoch 1 at 3.1 s (line 2)");
  ExpectError(Doc({kHeader, kImu, kImu, end}),
              "line 3: imu k=0: sample indices go back: the previous record ended at k=1");
  ExpectError(Doc({kHeader, Replace(kImu, "[1e-7,0,0]]", "[1e-7,0]]"), end}),
              "line 2: imu k=0: sample k=1: \"rho_rad\" must be an array of 3 numbers");
  ExpectError(Doc({kHeader, Replace(kImu, "\"k\":0", "\"k\":-5"), end}),
              "line 2: imu: \"k\" must not be negative");
  ExpectError(Doc({kHeader, Replace(kImu, "\"k\":0", "\"k\":9223372036854775807"), end}),
              "too large to be a sample index");
  ExpectError(Doc({kHeader, "{\"type\":\"calibration\"}", end}),
              "line 2: unknown record type \"calibration\"");
  ExpectError(Doc({kHeader, kImu}), "no \"end\" record: the file is truncated");
  ExpectError(Doc({kHeader, kImu, end, kImu}), "line 4: a record follows the \"end\" record");
  ExpectError(Doc({kHeader}) + "{\"type\":\"imu\",\"k\":0,\"rho_rad\":[[1e-7,0,0],[1e-7",
              "line 2: the last line is cut off or not valid JSON");
  ExpectError("", "no header record");
  ExpectError(Doc({kHeader, "[1,2,3]", end}), "line 2: a record must be a JSON object");
  // Issue 23: what the math cannot carry, and what no unit has, named in the file's own units.
  ExpectError(Doc({Replace(kHeader, "2026-02-10T19:00:00Z", "2026-02-30T00:00:00Z"), end}),
              "line 1: header: \"t0_utc\" is not valid: \"2026-02-30T00:00:00Z\" is not a real UTC instant: "
              "February 2026 has 28 days");
  ExpectError(Doc({Replace(kHeader, "2026-02-10T19:00:00Z", "+026-02-10T19:00:00Z"), end}),
              "character 1 is \"+\" where a digit of the year belongs");
  ExpectError(
      Doc({kHeader, Replace(kEpoch1, "\"r\":[0,1,0]}", "\"r\":[0,1,0],\"sigma_arcsec\":2e-10}"), end}),
      "line 2: epoch 1: star 0: \"sigma_arcsec\" is 2e-10: a star's σ must be in [0.0041253, 2062.65)″; "
      "below 2e-08 rad (0.0041″) no star unit measures");
  ExpectError(
      Doc({Replace(kHeader, "\"sigma_star_arcsec\":2.0},", "\"sigma_star_arcsec\":1e-4},"), end}),
      "line 1: header: camera 0 (id 1): \"sigma_star_arcsec\" is 0.0001: a camera's σ of one star must be "
      "in [0.0041253, 2062.65)″");
  ExpectError(
      Doc({Replace(kHeader, "[[2.25,0,0],", "[[2.25,0.5,0],"), end}),
      "line 1: header: camera 1 (id 2): \"alpha_cov_arcsec2\" is not symmetric: row 0 column 1 is 0.5″², "
      "row 1 column 0 is 0″²");
  ExpectError(
      Doc({Replace(kHeader, "\"period_s\":0.005", "\"period_s\":1e-300"), end}),
      "line 1: header: \"imu.period_s\" is 1e-300: the IMU period must be in [1e-05, 1] s (100 kHz to 1 Hz)");
  ExpectError(Doc({Replace(kHeader, "\"t_imu0_s\":0.0028", "\"t_imu0_s\":1e12"), end}),
              "line 1: header: \"imu.t_imu0_s\" is 1e+12: the time of IMU sample 0 must be within ±1e+09 s");
  ExpectError(
      Doc({Replace(kHeader, "\"sigma_bias_deg_per_h\":0.007", "\"sigma_bias_deg_per_h\":-0.007"), end}),
      "line 1: header: \"imu.sigma_bias_deg_per_h\" is -0.007: the σ of the gyros' bias (SPEC §3) must be "
      "in [0, 2062.65]°/h");
  ExpectError(Doc({Replace(kHeader, "\"longitude_deg\":37.6", "\"longitude_deg\":1e300"), end}),
              "line 1: header: \"site.longitude_deg\" is 1e+300: it must be in [-360, 360]°");
  // A key given twice: simdjson's lookup takes the first, other readers the last; the file is refused, with
  // the record and the way to the object named, at any depth.
  const std::string twice = "\" is given twice; a key appears once in an object";
  ExpectError(
      Doc({Replace(kHeader, "\"serial\":\"HX-0001\",", "\"serial\":\"HX-0001\",\"serial\":\"HX-0002\","),
           end}),
      "line 1: header: \"serial" + twice);
  ExpectError(
      Doc({Replace(kHeader, "\"serial\":\"HX-0001\",", "\"serial\":\"HX-0001\",\"s\\u0065rial\":\"X\","),
           end}),
      "line 1: header: \"serial" + twice);  // the same key once its escape is read
  ExpectError(Doc({Replace(kHeader, "\"height_m\":200.0}", "\"height_m\":200.0,\"height_m\":9000}"), end}),
              "line 1: header: site: \"height_m" + twice);
  ExpectError(Doc({Replace(kHeader, "\"sigma_star_arcsec\":2.0}]}",
                           "\"sigma_star_arcsec\":2.0,\"sigma_star_arcsec\":0.5}]}"),
                   end}),
              "line 1: header: camera 1: \"sigma_star_arcsec" + twice);
  ExpectError(Doc({kHeader, kImu, Replace(kEpoch1, "{\"camera\":2,", "{\"camera\":2,\"camera\":1,"), end}),
              "line 3: epoch 1: star 1: \"camera" + twice);
  ExpectError(Doc({kHeader, Replace(kImu, "\"k\":0", "\"k\":0,\"k\":5"), end}),
              "line 2: imu k=0: \"k" + twice);
  ExpectError(Doc({kHeader, "{\"type\":\"end\",\"type\":\"imu\"}"}), "line 2: end: \"type" + twice);
  ExpectError(Doc({kHeader, "{\"type\":\"truth\",\"runs\":[[{\"a\":1}],[{\"b\":1,\"a\":2,\"b\":3}]]}", end}),
              "line 2: truth: runs[1][0]: \"b" + twice);
  std::string wide = "{\"type\":\"truth\"";
  for (int k = 0; k < 40; ++k) wide += ",\"k" + std::to_string(k) + "\":" + std::to_string(k);
  ExpectError(Doc({kHeader, wide + ",\"k17\":0}", end}), "line 2: truth: \"k17" + twice);
  ExpectError(Doc({kHeader, wide + ",\"k3\":0}", end}), "line 2: truth: \"k3" + twice);
  EXPECT_TRUE(ParseSession(Doc({kHeader, wide + "}", kImu, kEpoch1, end})).ok());
}

TEST(SessionFile, GapsBetweenRecordsAreKeptAsData) {
  const auto r =
      ParseSession(Doc({kHeader, kImu, Replace(kImu, "\"k\":0", "\"k\":10"), "{\"type\":\"end\"}"}));
  ASSERT_TRUE(r.ok());
  ASSERT_EQ(r->imu.size(), 2u);
  EXPECT_EQ(r->imu[1].first_k, 10);
  // Consecutive records merge into one block.
  const auto m =
      ParseSession(Doc({kHeader, kImu, Replace(kImu, "\"k\":0", "\"k\":2"), "{\"type\":\"end\"}"}));
  ASSERT_TRUE(m.ok());
  ASSERT_EQ(m->imu.size(), 1u);
  EXPECT_EQ(m->imu[0].rho_rad.size(), 4u);
}

TEST(SessionFile, UtcInstants) {
  const auto t = ParseUtc("2026-02-10T19:00:00.25Z");
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->hour, 19);
  EXPECT_DOUBLE_EQ(t->second, 0.25);
  EXPECT_EQ(FormatUtc(*ParseUtc("2026-02-10T19:00:00Z")), "2026-02-10T19:00:00Z");
  EXPECT_FALSE(ParseUtc("2026-13-10T19:00:00Z").ok());
  EXPECT_FALSE(ParseUtc("2026-02-10 19:00:00").ok());
}

}  // namespace
}  // namespace astrocal::format

namespace astrocal::format {
namespace {

// Issue 16 (SPEC §12, §16): the header's stand and the epochs' stand angles, read, checked and written back.
TEST(SessionFile, TheStandAndItsAnglesRoundTripAndBadOnesAreNamed) {
  const std::string stand =
      R"(,"stand":{"tilt_limits_deg":[-30,40],"max_rate_deg_per_s":3,"settle_s":5,"mount_deg":[0,0,90]}})";
  const std::string header =
      Replace(kHeader, "\"sigma_star_arcsec\":2.0}]}", "\"sigma_star_arcsec\":2.0}]" + stand);
  const std::string epoch = Replace(kEpoch1, "\"t_s\":3.1,", "\"t_s\":3.1,\"stand_deg\":[120.5,-12.25],");
  const auto r = ParseSession(Doc({header, kImu, epoch, "{\"type\":\"end\"}"}));
  ASSERT_TRUE(r.ok()) << r.status().message();
  ASSERT_TRUE(r->device.stand.has_value());
  EXPECT_DOUBLE_EQ(r->device.stand->tilt_min_rad, -30.0 * so3::kDegToRad);
  EXPECT_DOUBLE_EQ(r->device.stand->tilt_max_rad, 40.0 * so3::kDegToRad);
  EXPECT_DOUBLE_EQ(r->device.stand->max_rate_rad_per_s, 3.0 * so3::kDegToRad);
  EXPECT_DOUBLE_EQ(r->device.stand->settle_s, 5.0);
  EXPECT_DOUBLE_EQ(r->device.stand->mount_rad[2], 90.0 * so3::kDegToRad);
  ASSERT_TRUE(r->epochs[0].stand_rad.has_value());
  EXPECT_DOUBLE_EQ((*r->epochs[0].stand_rad)[0], 120.5 * so3::kDegToRad);
  EXPECT_DOUBLE_EQ((*r->epochs[0].stand_rad)[1], -12.25 * so3::kDegToRad);
  // Written and read again: the same numbers.
  const auto back = ParseSession(FormatSession(*r));
  ASSERT_TRUE(back.ok()) << back.status().message();
  EXPECT_NEAR(back->device.stand->tilt_max_rad, r->device.stand->tilt_max_rad, 1e-15);
  EXPECT_NEAR((*back->epochs[0].stand_rad)[1], (*r->epochs[0].stand_rad)[1], 1e-15);
  // Without them: none (the sessions of before issue 16).
  const auto plain = ParseSession(Doc({kHeader, kImu, kEpoch1, "{\"type\":\"end\"}"}));
  ASSERT_TRUE(plain.ok());
  EXPECT_FALSE(plain->device.stand.has_value());
  EXPECT_FALSE(plain->epochs[0].stand_rad.has_value());

  const std::string end = "{\"type\":\"end\"}";
  ExpectError(Doc({header, Replace(epoch, "[120.5,-12.25]", "[120.5,-12.25,0]"), end}),
              "epoch 1: \"stand_deg\" must be an array of 2 numbers");
  ExpectError(Doc({header, Replace(epoch, "[120.5,-12.25]", "[120.5,-50]"), end}),
              "the tilt of \"stand_deg\" (-50°) is outside the stand's tilt limits");
  ExpectError(Doc({Replace(header, "[-30,40]", "[40,-30]"), end}), "header: \"stand\": the tilt limits");
  ExpectError(Doc({Replace(header, "\"max_rate_deg_per_s\":3", "\"max_rate_deg_per_s\":0"), end}),
              "the largest rate must be in [0.01, 90]°/s");
  ExpectError(Doc({Replace(header, "\"settle_s\":5", "\"settle_s\":\"long\""), end}),
              "header: stand: \"settle_s\" must be a number");
}

}  // namespace
}  // namespace astrocal::format
