// The station simulator (issue 3): its sky, its Earth, its IMU against the exact motion, its stars against
// the true attitude, the built-in scenarios, determinism, and a cross-check with the independent golden
// generator.
#include "astrocal/sim/station.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>

#include "astrocal/core/calibration.h"
#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/star_attitude.h"
#include "astrocal/format/session_file.h"
#include "astrocal/format/simulated_session.h"
#include "astrocal/sim/catalog.h"

namespace astrocal::sim {
namespace {

using so3::kArcsecToRad;
using so3::kDegToRad;

const SkyIndex& Sky() {
  return BuiltInSky();
}

SimulatedSession Simulate(const SimulationOptions& o) {
  auto station = Station::Create(o);
  EXPECT_TRUE(station.ok()) << station.status().message();
  auto s = station->Simulate(Sky());
  EXPECT_TRUE(s.ok());
  return std::move(s).value();
}

struct Solved {
  Result<Calibration> calibration;
  ConditionReport condition;
  std::vector<Increment> increments;
  std::vector<EpochAttitude> epochs;
};

Solved Solve(const SimulatedSession& s) {
  auto cal = IncrementalCalibration::Create(s.device);
  EXPECT_TRUE(cal.ok()) << cal.status().message();
  const Status st = ReplaySession(s.epochs, s.imu, *cal);
  EXPECT_TRUE(st.ok()) << st.message();
  return {cal->Solve(), cal->condition(), cal->increments(), cal->epochs()};
}

TEST(Catalog, BuiltInCatalogueAndSkyIndexAgreeWithBruteForce) {
  auto stars = ParseCatalogCsv(EmbeddedHipparcosCsv());
  ASSERT_TRUE(stars.ok());
  EXPECT_EQ(stars->size(), 41411u);
  const SkyIndex& sky = Sky();
  Random rng(5);
  std::vector<Vector3d> centers = {Vector3d::UnitZ(), -Vector3d::UnitZ(), Vector3d(1, 1e-4, 0).normalized(),
                                   Vector3d(1, -1e-4, 0.2).normalized()};  // poles and the RA = 0 seam
  for (int i = 0; i < 20; ++i) centers.push_back(rng.Normal3().normalized());
  for (const Vector3d& c : centers) {
    for (double radius_deg : {1.0, 4.5, 12.0}) {
      std::vector<const CatalogStar*> found;
      sky.Query(c, radius_deg * kDegToRad, 6.8, &found);
      size_t brute = 0;
      for (const CatalogStar& s : *stars)
        if (s.vmag <= 6.8 && s.r_gcrs.dot(c) >= std::cos(radius_deg * kDegToRad)) ++brute;
      EXPECT_EQ(found.size(), brute) << c.transpose() << " r = " << radius_deg;
    }
  }
  EXPECT_FALSE(ParseCatalogCsv("hip,ra_deg,dec_deg,vmag,bv\n3,0.005,abc,6.61,0\n").ok());
  EXPECT_NE(
      ParseCatalogCsv("hip,ra_deg,dec_deg,vmag,bv\n3,0.005,abc,6.61,0\n").status().message().find("line 2"),
      std::string::npos);
}

TEST(SiteModel, VerticalAgreesWithTheCoresFullErfaPath) {
  // The simulator freezes precession–nutation at t0 and turns the Earth at the ERA rate; the core calls
  // eraC2t06a at every epoch. Over a session they agree to far better than a star's error.
  const SimulationOptions o;
  const SiteModel site(o.site, o.t0_utc);
  for (double t : {0.0, 1000.0, 2200.0}) {
    const Vector3d a = site.up_gcrs(t), b = UpInGcrs(o.site, o.t0_utc, t);
    EXPECT_LT(std::acos(std::min(1.0, a.dot(b))), 1e-7) << t;
  }
  // ENU is right-handed and orthonormal.
  const Matrix3d C = site.C_enu_to_gcrs(100.0);
  EXPECT_LT((C.transpose() * C - Matrix3d::Identity()).norm(), 1e-14);
  EXPECT_NEAR(C.determinant(), 1.0, 1e-14);
}

TEST(Station, NoiselessImuMatchesTheExactRotationOverEveryInterval) {
  SimulationOptions o;
  o.SetNoiseless();
  const auto station = Station::Create(o);
  ASSERT_TRUE(station.ok());
  const SimulatedSession s = Simulate(o);
  const Solved solved = Solve(s);
  ASSERT_EQ(solved.increments.size(), 72u);
  double worst = 0.0;
  for (const Increment& inc : solved.increments) {
    const double ta = s.epochs[static_cast<size_t>(inc.from_epoch_n - 1)].t_s;
    const double tb = s.epochs[static_cast<size_t>(inc.to_epoch_n - 1)].t_s;
    const Matrix3d A_true = station->C_mf_to_gcrs(ta).transpose() * station->C_mf_to_gcrs(tb);
    worst = std::max(worst, so3::AngleBetween(inc.A_imu, A_true));
  }
  EXPECT_LE(worst, 1e-9);  // includes the 12 intervals with a turn (≈ 30 s each)
}

// A sample inside a hold is integrated from one evaluation of the rate (Station::IntegratedRate's shortcut):
// the same bits as the five-node Gauss–Legendre sum over the nodes, and a sample that straddles a turn's
// start or end is not taken for a still one.
TEST(Station, ASampleInAHoldHasTheBitsOfTheFullQuadrature) {
  const auto station = Station::Create(SimulationOptions{});
  ASSERT_TRUE(station.ok());
  const StandSchedule& schedule = station->schedule();
  static const double x[5] = {-0.9061798459386640, -0.5384693101056831, 0.0, 0.5384693101056831,
                              0.9061798459386640};
  static const double w[5] = {0.2369268850561891, 0.4786286704993665, 0.5688888888888889, 0.4786286704993665,
                              0.2369268850561891};
  int still = 0, moving = 0;
  for (double t1 = 0.004; t1 < schedule.duration_s(); t1 += 0.7353) {
    const double t0 = t1 - 0.005, half = 0.5 * (t1 - t0), mid = 0.5 * (t1 + t0);
    const auto& kinks = schedule.kinks_s();
    if (std::any_of(kinks.begin(), kinks.end(), [&](double k) { return k > t0 && k < t1; })) continue;
    Vector3d full = Vector3d::Zero();
    for (int i = 0; i < 5; ++i) full += half * w[i] * station->omega_mf(mid + half * x[i]);
    const Vector3d shortcut = station->IntegratedRate(t0, t1);
    for (int a = 0; a < 3; ++a) ASSERT_EQ(shortcut[a], full[a]) << "t1 = " << t1 << " axis " << a;
    (schedule.StillThrough(t0, t1) ? still : moving) += 1;
  }
  EXPECT_GT(still, 1000);  // most of a session is holds
  EXPECT_GT(moving, 100);  // and the turns were checked too
  // The samples that straddle the start and the end of a turn: not still.
  for (size_t i = 0; i + 1 < schedule.segments().size(); ++i) {
    const double start = schedule.segment_starts_s()[i + 1];
    EXPECT_FALSE(schedule.StillThrough(start - 0.003, start + 0.002)) << i;
  }
}

TEST(Station, NoiselessStarsGiveTheTrueAttitudeThroughWahba) {
  SimulationOptions o;
  o.SetNoiseless();
  const SimulatedSession s = Simulate(o);
  const Solved solved = Solve(s);
  ASSERT_EQ(solved.epochs.size(), s.truth.epochs.size());
  for (size_t n = 0; n < solved.epochs.size(); ++n)
    EXPECT_LT(so3::AngleBetween(solved.epochs[n].C_vf_to_gcrs, s.truth.epochs[n].C_vf_to_gcrs), 1e-10) << n;
}

TEST(Station, PaperScenarioHasTheShapeOfThePapersExperiment) {
  const SimulatedSession s = Simulate(SimulationOptions{});
  EXPECT_EQ(s.epochs.size(), 73u);
  for (const EpochMeasurement& e : s.epochs) EXPECT_GE(e.stars.size(), 20u) << "epoch " << e.n;
  const double duration_min =
      s.device.imu.SampleTime(static_cast<int64_t>(s.imu[0].rho_rad.size()) - 1) / 60.0;
  EXPECT_NEAR(duration_min, 36.0, 1.0);
  EXPECT_EQ(s.truth.turn_times_s.size(), 12u);
  const Solved solved = Solve(s);
  EXPECT_TRUE(solved.condition.holds);
  EXPECT_EQ(solved.condition.bundles.size(), 3u);
  ASSERT_TRUE(solved.calibration.ok()) << solved.calibration.status().message();
  // Every error on: the paper's σ is of the paper's order (a few arcseconds at worst).
  for (int i = 0; i < 3; ++i) {
    const double sigma = SigmaOf(solved.calibration->estimate.P_beta_rad2)[i] / kArcsecToRad;
    EXPECT_GT(sigma, 0.3);
    EXPECT_LT(sigma, 10.0);
  }
}

TEST(Station, SingleAxisAndStaticFailTheConditionWithTheMissingAxis) {
  for (Scenario scenario : {Scenario::kSingleAxis, Scenario::kStatic}) {
    SimulationOptions o;
    o.scenario = scenario;
    const SimulatedSession s = Simulate(o);
    EXPECT_EQ(s.epochs.size(), 73u);
    const Solved solved = Solve(s);
    EXPECT_FALSE(solved.condition.holds) << ScenarioName(scenario);
    EXPECT_EQ(solved.calibration.status().code(), StatusCode::kFailedPrecondition);
    const std::string& advice = solved.condition.advice;
    if (scenario == Scenario::kSingleAxis) {
      EXPECT_NE(advice.find("missing axis"), std::string::npos) << advice;
      // Azimuth turns at tilt 0 are about VF z: that is the axis named.
      EXPECT_LT(AngleBetweenAxes(solved.condition.worst_axis_vf, Vector3d::UnitZ()), 0.02);
    } else {
      EXPECT_NE(advice.find("no rotation"), std::string::npos) << advice;
    }
  }
}

TEST(Station, NoiselessSessionsSolveToANanoradian) {
  for (const Vector3d& beta_deg : {Vector3d(32, -7, 12), Vector3d(-30, 30, -30), Vector3d(0.2, 0.1, -0.3)}) {
    SimulationOptions o;
    o.SetNoiseless();
    o.beta_rad = beta_deg * kDegToRad;
    const Solved solved = Solve(Simulate(o));
    ASSERT_TRUE(solved.calibration.ok()) << solved.calibration.status().message();
    EXPECT_LT(BetaErrorRad(solved.calibration->estimate.C_vf_to_mf, o.beta_rad).cwiseAbs().maxCoeff(), 1e-9)
        << beta_deg.transpose();
  }
  // Without enu_deg the vertical comes from ERFA; refraction is then removed to ≈ 1e-8 rad.
  SimulationOptions o;
  o.SetNoiseless();
  o.with_enu = false;
  const Solved solved = Solve(Simulate(o));
  ASSERT_TRUE(solved.calibration.ok());
  EXPECT_LT(BetaErrorRad(solved.calibration->estimate.C_vf_to_mf, o.beta_rad).cwiseAbs().maxCoeff(), 1e-7);
}

TEST(Station, SameSeedSameBytesOtherSeedOtherBytes) {
  SimulationOptions o;
  o.seed = 7;
  const std::string a = format::FormatSession(format::ToSessionFile(Simulate(o), o));
  const std::string b = format::FormatSession(format::ToSessionFile(Simulate(o), o));
  EXPECT_TRUE(a == b);
  o.seed = 8;
  const std::string c = format::FormatSession(format::ToSessionFile(Simulate(o), o));
  EXPECT_FALSE(a == c);
  // And the file reads back with its truth.
  const auto back = format::ParseSession(a);
  ASSERT_TRUE(back.ok()) << back.status().message();
  ASSERT_TRUE(back->truth.has_value());
  EXPECT_LT((*back->truth->beta_rad - o.beta_rad).norm(), 1e-15);
}

TEST(Station, CrossCheckWithTheIndependentGoldenGenerator) {
  // Stars per epoch and the paper estimator's σ per angle within a factor of 2 of the golden `paper` session.
  auto golden = format::ReadSessionFile(std::string(ASTROCAL_TEST_DATA_DIR) + "/golden/paper.jsonl.gz");
  ASSERT_TRUE(golden.ok());
  auto gcal = IncrementalCalibration::Create(golden->device);
  ASSERT_TRUE(ReplaySession(golden->epochs, golden->imu, *gcal).ok());
  const auto gsol = gcal->Solve();
  ASSERT_TRUE(gsol.ok());
  const SimulatedSession s = Simulate(SimulationOptions{});
  const Solved mine = Solve(s);
  ASSERT_TRUE(mine.calibration.ok());
  const auto mean_stars = [](const std::vector<EpochMeasurement>& epochs) {
    double total = 0;
    for (const auto& e : epochs) total += static_cast<double>(e.stars.size());
    return total / static_cast<double>(epochs.size());
  };
  const double ratio_stars = mean_stars(s.epochs) / mean_stars(golden->epochs);
  EXPECT_GT(ratio_stars, 0.5);
  EXPECT_LT(ratio_stars, 2.0);
  for (int i = 0; i < 3; ++i) {
    const double ratio =
        std::sqrt(mine.calibration->estimate.P_beta_rad2(i, i) / gsol->estimate.P_beta_rad2(i, i));
    EXPECT_GT(ratio, 0.5) << i;
    EXPECT_LT(ratio, 2.0) << i;
  }
  // Same stand geometry: the §6 eigenvalues agree closely.
  for (int i = 0; i < 3; ++i)
    EXPECT_NEAR(mine.condition.eigenvalues[i], gcal->condition().eigenvalues[i], 0.005);
}

}  // namespace
}  // namespace astrocal::sim
