// The checks at the edge (core/src/validation.cpp, utc.cpp; issue 23 item 6): input the math cannot carry is
// refused with the field, its value and the range named; everything a real unit sends passes.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <chrono>
#include <cmath>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/core/utc.h"
#include "synthetic_session.h"

namespace astrocal {
namespace {

using so3::kArcsecToRad;
using so3::kDegToRad;

::testing::AssertionResult Says(const Status& s, const std::string& fragment) {
  if (s.ok()) return ::testing::AssertionFailure() << "accepted; expected a message with: " << fragment;
  if (s.code() != StatusCode::kInvalidArgument) return ::testing::AssertionFailure() << s.ToString();
  if (s.message().find(fragment) == std::string::npos)
    return ::testing::AssertionFailure()
           << "message: " << s.message() << "\nexpected to contain: " << fragment;
  return ::testing::AssertionSuccess();
}

// How far one epoch's attitude (SPEC §5.3) and P_avu (§5.4) are from the truth when one star of three in one
// narrow camera has σ = sigma_min_rad and the others 1e-3 rad (206″): the worst over random attitudes of the
// attitude's error about that star's line of sight, in units of the σ about it, and of the relative error of
// P_avu's variance about it. The data are exact (r = C b), so the truth is the attitude C itself; the σ about
// b₀ is that of the other stars alone, 1/√(b₀ᵀ F_rest b₀) (the limit of §5.4 as σ₀ → 0).
struct RoundingOfOneEpoch {
  double attitude_in_sigma = 0.0;
  double variance_relative = 0.0;
};

RoundingOfOneEpoch OneTinyStar(double sigma_min_rad) {
  DeviceDescription device;
  device.cameras.resize(1);
  StarUnitOptions options;
  options.correct_refraction = false;
  const StarUnit unit(device, options);
  std::mt19937 rng(23);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> in_field(-4.5 * kDegToRad, 4.5 * kDegToRad);
  RoundingOfOneEpoch worst;
  for (int trial = 0; trial < 300; ++trial) {
    const Matrix3d C = so3::Exp(Vector3d(normal(rng), normal(rng), normal(rng)));
    EpochMeasurement e;
    e.n = trial + 1;
    Matrix3d F_rest = Matrix3d::Zero();
    for (int j = 0; j < 3; ++j) {
      StarObservation s;
      s.camera_index = 0;
      s.b_cf = Vector3d(in_field(rng), in_field(rng), 1.0).normalized();
      s.r_gcrs = C * s.b_cf;
      s.sigma_rad = j == 0 ? sigma_min_rad : 1e-3;
      if (j > 0) F_rest += (Matrix3d::Identity() - s.b_cf * s.b_cf.transpose()) / (s.sigma_rad * s.sigma_rad);
      e.stars.push_back(s);
    }
    const Vector3d b0 = e.stars[0].b_cf;
    const double variance_about_b0 = 1.0 / b0.dot(F_rest * b0);
    const Result<EpochAttitude> a = unit.Solve(e);
    if (!a.ok()) {
      worst.attitude_in_sigma = std::numeric_limits<double>::infinity();
      continue;
    }
    const Vector3d error = so3::Log(C.transpose() * a->C_vf_to_gcrs);  // right error, VF (§5.4)
    worst.attitude_in_sigma =
        std::max(worst.attitude_in_sigma, std::abs(error.dot(b0)) / std::sqrt(variance_about_b0));
    worst.variance_relative =
        std::max(worst.variance_relative, std::abs(b0.dot(a->P_avu_rad2 * b0) / variance_about_b0 - 1.0));
  }
  return worst;
}

TEST(StarSigma, AtTheFloorOneStarCannotSwampTheRestOfItsEpoch) {
  // The mechanism of issue 23's false "one axis only": B = Σ σ⁻² r bᵀ rounds at ε·σ₀⁻², and below the floor
  // that is more than the other stars' whole say about the rotation about b₀.
  const RoundingOfOneEpoch at_floor = OneTinyStar(kMinSigmaStarRad);
  EXPECT_LT(at_floor.attitude_in_sigma, 0.01);
  EXPECT_LT(at_floor.variance_relative, 0.01);
  // Where the suggestion of 1e-9 rad would have put it: the rounding is several σ.
  EXPECT_GT(OneTinyStar(1e-9).attitude_in_sigma, 1.0);
  const RoundingOfOneEpoch tester = OneTinyStar(1e-15);  // the tester's σ
  EXPECT_GT(tester.attitude_in_sigma, 100.0);
  EXPECT_GT(tester.variance_relative, 0.5);
}

TEST(StarSigma, BelowTheFloorIsRefusedWithTheFieldTheValueTheRangeAndWhy) {
  const auto session = testing::SyntheticStation(testing::SyntheticOptions{}).Generate();
  const DeviceDescription& device = session.file.device;
  EpochMeasurement e = session.file.epochs[0];
  e.stars[3].sigma_rad = kMinSigmaStarRad;
  EXPECT_TRUE(ValidateEpoch(device, e).ok());
  e.stars[3].sigma_rad = 1e-15;
  EXPECT_TRUE(
      Says(ValidateEpoch(device, e),
           "epoch 1: star 3: \"sigma_rad\" is 1e-15: a star's σ must be in [2e-08, 0.01) rad; below "
           "2e-08 rad (0.0041″) no star unit measures, and one such star outweighs the other stars of "
           "its epoch beyond what double precision carries (SPEC §14)"));
  // 1e-15 rad = 2.06265e-10″, 2e-8 rad = 0.00412530″, 0.01 rad = 2062.65″.
  EXPECT_TRUE(Says(ValidateEpoch(device, e, kSessionFileFields),
                   "epoch 1: star 3: \"sigma_arcsec\" is 2.06265e-10: a star's σ must be in [0.0041253, "
                   "2062.65)″"));
  e.stars[3].sigma_rad = kMinSigmaStarRad * (1.0 - 1e-9);
  EXPECT_TRUE(Says(ValidateEpoch(device, e), "\"sigma_rad\" is 2e-08: a star's σ must be in [2e-08"));
  e.stars[3].sigma_rad = kMaxSigmaStarRad;
  EXPECT_TRUE(Says(ValidateEpoch(device, e), "\"sigma_rad\" is 0.01: a star's σ must be in [2e-08, 0.01)"));
  // The camera's σ, which a star without its own takes.
  DeviceDescription camera = device;
  camera.cameras[2].sigma_star_rad = 1e-12;
  EXPECT_TRUE(Says(ValidateDevice(camera, kSessionFileFields),
                   "header: camera 2 (id 3): \"sigma_star_arcsec\" is 2.06265e-07: a camera's σ of one star "
                   "must be in [0.0041253, 2062.65)″; below 2e-08 rad"));
  camera.cameras[2].sigma_star_rad = kMinSigmaStarRad;
  EXPECT_TRUE(ValidateDevice(camera).ok());
}

TEST(Utc, ADayIsRealExactlyWhenTheGregorianCalendarHasIt) {
  namespace chrono = std::chrono;
  char text[32];
  int accepted = 0;
  for (int y = 1960; y <= 2200; ++y)
    for (unsigned m = 1; m <= 12; ++m)
      for (unsigned d = 0; d <= 32; ++d) {
        std::snprintf(text, sizeof text, "%04d-%02u-%02uT12:00:00Z", y, m, d);
        const bool real = chrono::year_month_day(chrono::year(y), chrono::month(m), chrono::day(d)).ok();
        const Result<UtcInstant> t = ParseUtc(text);
        ASSERT_EQ(t.ok(), real) << text << ": " << t.status().message();
        accepted += t.ok();
      }
  // 241 years of 365 days, and 59 leap days (2000 is one, 2100 and 2200 are not).
  EXPECT_EQ(accepted, 241 * 365 + 59);
  EXPECT_TRUE(Says(ParseUtc("2026-02-30T00:00:00Z").status(),
                   "\"2026-02-30T00:00:00Z\" is not a real UTC instant: February 2026 has 28 days"));
  EXPECT_TRUE(Says(ParseUtc("2100-02-29T00:00:00Z").status(), "February 2100 has 28 days"));
  EXPECT_TRUE(ParseUtc("2000-02-29T00:00:00Z").ok());
  EXPECT_TRUE(Says(ParseUtc("2026-04-31T00:00:00Z").status(), "April 2026 has 30 days"));
  EXPECT_TRUE(Says(ParseUtc("2026-13-10T19:00:00Z").status(), "month 13 does not exist (01 to 12)"));
  EXPECT_TRUE(Says(ParseUtc("2026-02-00T19:00:00Z").status(), "day 00 does not exist"));
  EXPECT_TRUE(Says(ParseUtc("1959-12-31T23:59:59Z").status(), "year 1959 is outside 1960 to 2200"));
}

TEST(Utc, TheClockAndTheFormAreExact) {
  const Result<UtcInstant> t = ParseUtc("2026-02-10T19:07:05.25Z");
  ASSERT_TRUE(t.ok()) << t.status().message();
  EXPECT_EQ(t->year, 2026);
  EXPECT_EQ(t->month, 2);
  EXPECT_EQ(t->day, 10);
  EXPECT_EQ(t->hour, 19);
  EXPECT_EQ(t->minute, 7);
  EXPECT_EQ(t->second, 5.25);
  EXPECT_EQ(ParseUtc("2026-02-10T19:07:05.123456Z")->second, 5.123456);
  EXPECT_EQ(FormatUtc(*ParseUtc("2026-02-10T19:07:59.999999Z")), "2026-02-10T19:07:59.999999Z");
  EXPECT_TRUE(ParseUtc("2026-02-10T00:00:00Z").ok());
  EXPECT_TRUE(ParseUtc("2026-02-10T23:59:59.999999Z").ok());
  // A leap second: 23:59:60 only.
  EXPECT_EQ(ParseUtc("2016-12-31T23:59:60Z")->second, 60.0);
  EXPECT_EQ(ParseUtc("2016-12-31T23:59:60.5Z")->second, 60.5);
  EXPECT_TRUE(Says(ParseUtc("2016-12-31T12:00:60Z").status(),
                   "second 60 is a leap second, which only 23:59:60 can be"));
  EXPECT_TRUE(Says(ParseUtc("2016-12-31T23:59:61Z").status(), "second 61 does not exist"));
  EXPECT_TRUE(Says(ParseUtc("2026-02-10T24:00:00Z").status(), "hour 24 does not exist (00 to 23)"));
  EXPECT_TRUE(Says(ParseUtc("2026-02-10T19:60:00Z").status(), "minute 60 does not exist (00 to 59)"));
  // Exactly the digits of the form: sscanf's %4d and %2d took a sign, blanks and short numbers.
  const char* not_the_form[][2] = {
      {"+026-02-10T19:00:00Z", "character 1 is \"+\" where a digit of the year belongs"},
      {" 2026-02-10T19:00:00Z", "character 1 is \" \" where a digit of the year belongs"},
      {"2026-2-10T19:00:00Z", "character 7 is \"-\" where a digit of the month belongs"},
      {"2026-02-10T19:0:00Z", "character 16 is \":\" where a digit of the minute belongs"},
      {"2026-02-10 19:00:00Z", "character 11 is \" \" where 'T' belongs"},
      {"2026-02-10T19:00:+1Z", "character 18 is \"+\" where a digit of the second belongs"},
      {"2026-02-10T19:00", "it ends after 16 characters"},
      {"2026-02-10T19:00:00", "it must end with 'Z' (UTC) right after the seconds"},
      {"2026-02-10T19:00:00z", "it must end with 'Z'"},
      {"2026-02-10T19:00:00Z ", "it must end with 'Z'"},
      {"2026-02-10T19:00:00+03:00", "it must end with 'Z'"},
      {"2026-02-10T19:00:00.Z", "the fraction of a second has 0 digits; 1 to 6 are read"},
      {"2026-02-10T19:00:00.1234567Z", "the fraction of a second has 7 digits"},
      {"20260-02-10T19:00:00Z", "character 5 is \"0\" where '-' belongs"},
  };
  for (const auto& [text, why] : not_the_form) {
    EXPECT_TRUE(Says(ParseUtc(text).status(), std::string("is not a UTC instant of the form "
                                                          "YYYY-MM-DDTHH:MM:SS[.ffffff]Z: ") +
                                                  why))
        << text;
  }
}

// The synthetic station's header (the golden sessions' values), made once.
const DeviceDescription& GoodDevice() {
  static const DeviceDescription device =
      testing::SyntheticStation(testing::SyntheticOptions{}).Generate().file.device;
  return device;
}

TEST(AlphaCov, SymmetricAndSemidefiniteRelativeToItsOwnSize) {
  DeviceDescription d = GoodDevice();
  const double arcsec2 = kArcsecToRad * kArcsecToRad;
  Matrix3d P = 2.25 * arcsec2 * Matrix3d::Identity();  // the golden sessions' 1.5″ per axis
  P(0, 1) = P(1, 0) = 0.3 * arcsec2;
  d.cameras[1].P_alpha_rad2 = P;
  ASSERT_TRUE(ValidateDevice(d).ok()) << ValidateDevice(d).message();
  d.cameras[1].P_alpha_rad2.setZero();  // exact stage-one angles
  EXPECT_TRUE(ValidateDevice(d).ok());
  // The rounding of a computed covariance (J P Jᵀ not symmetrised) passes.
  Matrix3d rounded = P;
  rounded(1, 0) *= 1.0 + 4e-16;
  d.cameras[1].P_alpha_rad2 = rounded;
  EXPECT_TRUE(ValidateDevice(d).ok());
  // 0.3″² against 0.5″²: the old test (an absolute 1e-9 · (1 + |P|)) passed any asymmetry of a P of 1e-10
  // rad².
  Matrix3d asymmetric = P;
  asymmetric(1, 0) = 0.5 * arcsec2;
  d.cameras[1].P_alpha_rad2 = asymmetric;
  EXPECT_TRUE(
      Says(ValidateDevice(d, kSessionFileFields),
           "header: camera 1 (id 2): \"alpha_cov_arcsec2\" is not symmetric: row 0 column 1 is 0.3″², row "
           "1 column 0 is 0.5″²; a covariance matrix is symmetric"));
  EXPECT_TRUE(Says(ValidateDevice(d), "header: camera 1 (id 2): \"alpha_cov_rad2\" is not symmetric"));
  // Symmetric, but a variance of −1″² about [1, −1, 0]/√2: eigenvalues −1, 3, 2.25 (″²).
  Matrix3d indefinite = 2.25 * arcsec2 * Matrix3d::Identity();
  indefinite.topLeftCorner<2, 2>() << 1.0, 2.0, 2.0, 1.0;
  indefinite.topLeftCorner<2, 2>() *= arcsec2;
  d.cameras[2].P_alpha_rad2 = indefinite;
  d.cameras[1].P_alpha_rad2 = P;
  EXPECT_TRUE(
      Says(ValidateDevice(d, kSessionFileFields),
           "header: camera 2 (id 3): \"alpha_cov_arcsec2\" is not positive semidefinite: its eigenvalues "
           "are (-1, 2.25, 3)″²"));
  // A stage-one σ beyond 0.01 rad about its worst axis.
  d.cameras[2].P_alpha_rad2 = Matrix3d::Identity() * 1e-4;
  EXPECT_TRUE(ValidateDevice(d).ok());
  d.cameras[2].P_alpha_rad2(2, 2) = 4e-4;
  EXPECT_TRUE(Says(ValidateDevice(d),
                   "\"alpha_cov_rad2\" has a σ of 0.02 rad about its worst axis: a camera's "
                   "stage-one σ must be at most 0.01 rad"));
  d.cameras[2].P_alpha_rad2(2, 2) = std::nan("");
  EXPECT_TRUE(Says(ValidateDevice(d), "header: camera 2 (id 3): \"alpha_cov_rad2\" is not finite"));
}

TEST(Header, NumbersOutsidePhysicalRangesAreRefusedWithTheFieldAndTheRange) {
  ASSERT_TRUE(ValidateDevice(GoodDevice()).ok());
  struct Case {
    std::function<void(DeviceDescription&)> edit;
    const FieldVocabulary* fields;
    std::string message;  // empty: accepted
  };
  const double deg_per_h = kDegToRad / 3600.0;
  const std::vector<Case> cases = {
      {[](auto& d) { d.imu.period_s = 1e-300; }, &kServiceFields,
       "header: \"imu.period_s\" is 1e-300: the IMU period must be in [1e-05, 1] s (100 kHz to 1 Hz)"},
      {[](auto& d) { d.imu.period_s = 1.5; }, &kSessionFileFields, "\"imu.period_s\" is 1.5: the IMU period"},
      {[](auto& d) { d.imu.period_s = 1e-5; }, &kServiceFields, ""},
      {[](auto& d) { d.imu.period_s = 1.0; }, &kServiceFields, ""},
      {[](auto& d) { d.imu.t_imu0_s = -1e9; }, &kServiceFields, ""},
      {[](auto& d) { d.imu.t_imu0_s = 2e9; }, &kServiceFields,
       "header: \"imu.t_imu0_s\" is 2e+09: the time of IMU sample 0 must be within ±1e+09 s"},
      {[](auto& d) { d.imu.t_imu0_s = std::nan(""); }, &kServiceFields, "\"imu.t_imu0_s\" is nan"},
      {[](auto& d) { d.imu.sigma_misalignment_rad = -1e-6; }, &kServiceFields,
       "header: \"imu.sigma_misalignment_rad\" is -1e-06: the σ of the gyros' misalignment (SPEC §3) must be "
       "in [0, 0.1] rad: not negative, and no gyro has more"},
      {[](auto& d) { d.imu.sigma_misalignment_rad = 0.2; }, &kSessionFileFields,
       "\"imu.sigma_misalignment_arcsec\" is 41253: the σ of the gyros' misalignment (SPEC §3) must be in "
       "[0, "
       "20626.5]″"},
      {[](auto& d) { d.imu.sigma_misalignment_rad = 0.1; }, &kServiceFields, ""},
      {[](auto& d) { d.imu.sigma_scale_factor = 0.5; }, &kSessionFileFields,
       "\"imu.sigma_scale_factor\" is 0.5: the σ of the gyros' scale factor error (SPEC §3) must be in [0, "
       "0.1]:"},
      {[](auto& d) { d.imu.arw_rad_per_sqrt_s = 0.02; }, &kSessionFileFields,
       // 0.01 rad/√s = 0.01 · 57.2958° · 60/√h = 34.3775 °/√h
       "\"imu.arw_deg_per_sqrt_h\" is 68.7549: the angle random walk (SPEC §3) must be in [0, 34.3775]°/√h"},
      {[](auto& d) { d.imu.arw_rad_per_sqrt_s = 0.02; }, &kServiceFields,
       "\"imu.arw_rad_per_sqrt_s\" is 0.02: the angle random walk (SPEC §3) must be in [0, 0.01] rad/√s"},
      {[=](auto& d) { d.imu.sigma_bias_rad_per_s = 3000.0 * deg_per_h; }, &kSessionFileFields,
       // 0.01 rad/s = 0.01 · 57.2958° · 3600/h = 2062.65 °/h
       "\"imu.sigma_bias_deg_per_h\" is 3000: the σ of the gyros' bias (SPEC §3) must be in [0, 2062.65]°/h"},
      {[](auto& d) { d.imu.sigma_bias_rad_per_s = -1.0; }, &kServiceFields,
       "\"imu.sigma_bias_rad_per_s\" is -1: the σ of the gyros' bias (SPEC §3) must be in [0, 0.01] rad/s"},
      {[](auto& d) { d.site.longitude_rad = 400.0 * kDegToRad; }, &kSessionFileFields,
       "header: \"site.longitude_deg\" is 400: it must be in [-360, 360]°"},
      {[](auto& d) { d.site.longitude_rad = -360.0 * kDegToRad; }, &kSessionFileFields, ""},
      {[](auto& d) { d.cameras[1].alpha_rad[2] = -361.0 * kDegToRad; }, &kSessionFileFields,
       "header: camera 1 (id 2): \"alpha_deg\" has an angle of 361°: each must be in [-360, 360]°"},
      {[](auto& d) {
         d.stand = StandSpec{};
         d.stand->mount_rad[0] = 7.0;
       },
       &kServiceFields, "header: \"stand\": the mounting angles have an angle of 7 rad: each must be in"},
  };
  for (size_t i = 0; i < cases.size(); ++i) {
    DeviceDescription d = GoodDevice();
    cases[i].edit(d);
    const Status s = ValidateDevice(d, *cases[i].fields);
    if (cases[i].message.empty()) {
      EXPECT_TRUE(s.ok()) << "case " << i << ": " << s.message();
    } else {
      EXPECT_TRUE(Says(s, cases[i].message)) << "case " << i;
    }
  }
}

}  // namespace
}  // namespace astrocal
