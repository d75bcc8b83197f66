// The whole offline method on synthetic sessions with known truth (SPEC §4–§9), and the incremental API.
#include "astrocal/core/calibration.h"

#include <gtest/gtest.h>

#include <random>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimator.h"
#include "astrocal/core/so3.h"
#include "synthetic_session.h"

namespace astrocal {
namespace {

using so3::kArcsecToRad;
using so3::kDegToRad;

Result<Calibration> SolveSynthetic(const format::SessionFile& f, CalibrationOptions options = {}) {
  auto cal = IncrementalCalibration::Create(f.device, options);
  if (!cal.ok()) return cal.status();
  if (Status s = ReplaySession(f.epochs, f.imu, *cal); !s.ok()) return s;
  return cal->Solve();
}

TEST(Calibration, NoiselessSessionsRecoverBetaToOneNanoradian) {
  for (const Vector3d& beta_deg : {Vector3d(30, -30, 30), Vector3d(-12, 25, -30), Vector3d(0.5, 0.2, -0.1)}) {
    for (double n : {1.0, 1.000272}) {
      testing::SyntheticOptions o;
      o.beta_rad = beta_deg * kDegToRad;
      o.refractive_index = n;
      const auto session = testing::SyntheticStation(o).Generate();
      const auto cal = SolveSynthetic(session.file);
      ASSERT_TRUE(cal.ok()) << cal.status().ToString();
      EXPECT_LT(BetaErrorRad(cal->estimate.C_vf_to_mf, o.beta_rad).cwiseAbs().maxCoeff(), 1e-9)
          << beta_deg.transpose() << " n = " << n;
      EXPECT_TRUE(cal->condition.holds);
      EXPECT_EQ(cal->increments.size(), session.file.epochs.size() - 1);
    }
  }
}

TEST(Calibration, RefractionLeftInWouldBiasTheResult) {
  // The same refracted session solved without §5.2 is off by arcseconds: the correction matters.
  testing::SyntheticOptions o;
  o.refractive_index = 1.000272;
  const auto session = testing::SyntheticStation(o).Generate();
  CalibrationOptions no_refraction;
  no_refraction.star_unit.correct_refraction = false;
  const auto cal = SolveSynthetic(session.file, no_refraction);
  ASSERT_TRUE(cal.ok()) << cal.status().message();
  EXPECT_GT(BetaErrorRad(cal->estimate.C_vf_to_mf, o.beta_rad).cwiseAbs().maxCoeff(), 1e-7);
}

TEST(Calibration, CalibrationCovarianceMatchesSampledBetaErrors) {
  // P_clb = J P_β Jᵀ (§8): sample δβ ~ N(0, P_β) and compare with θ_clb = Log(C(β + δβ) C(β)ᵀ).
  const Vector3d beta(0.5, -0.3, 0.8);
  Matrix3d P_beta;
  P_beta << 4, 1, 0.5, 1, 3, -0.2, 0.5, -0.2, 2;
  P_beta *= 1e-10;
  const Matrix3d P_clb = CalibrationCovariance(beta, P_beta);
  std::mt19937_64 rng(9);
  std::normal_distribution<double> n01(0, 1);
  const Eigen::LLT<Matrix3d> llt(P_beta);
  Matrix3d sum = Matrix3d::Zero();
  const int runs = 20000;
  for (int i = 0; i < runs; ++i) {
    const Vector3d d = llt.matrixL() * Vector3d(n01(rng), n01(rng), n01(rng));
    const Vector3d theta = so3::Log(so3::EulerToMatrix(beta + d) * so3::EulerToMatrix(beta).transpose());
    sum += theta * theta.transpose();
  }
  const Matrix3d sample = sum / runs;
  EXPECT_LT((sample - P_clb).norm() / P_clb.norm(), 0.03);
  // P_mfa = C P_avu Cᵀ + P_clb (8).
  const Matrix3d C = so3::EulerToMatrix(beta);
  const Matrix3d P_avu = Vector3d(1e-11, 2e-11, 9e-11).asDiagonal();
  EXPECT_LT((MfAttitudeCovariance(C, P_avu, P_clb) - (C * P_avu * C.transpose() + P_clb)).norm(), 1e-25);
}

TEST(Calibration, NoisySessionIsConsistentWithItsCovariance) {
  // White star and gyro noise only: the paper's σ is of the right size (errors inside 4σ over a few seeds)
  // and the validation figures behave (dead reckoning mostly inside ±3σ, small residual mean).
  int inside = 0, total = 0;
  for (unsigned seed = 1; seed <= 4; ++seed) {
    testing::SyntheticOptions o;
    o.seed = seed;
    o.star_sigma_rad = 2.0 * kArcsecToRad;
    o.gyro_white_rad = 0.0012 * kDegToRad / 60.0 * std::sqrt(0.005);
    o.refractive_index = 1.000272;
    const auto session = testing::SyntheticStation(o).Generate();
    const auto cal = SolveSynthetic(session.file);
    ASSERT_TRUE(cal.ok()) << cal.status().ToString();
    const Vector3d err = BetaErrorRad(cal->estimate.C_vf_to_mf, o.beta_rad);
    for (int i = 0; i < 3; ++i) {
      const double s = SigmaOf(cal->estimate.P_beta_rad2)[i];
      EXPECT_LT(std::abs(err[i]), 4.0 * s) << "seed " << seed << " angle " << i;
      EXPECT_GT(s, 0.01 * kArcsecToRad);
      EXPECT_LT(s, 30 * kArcsecToRad);
      inside += std::abs(err[i]) <= 3.0 * s;
      ++total;
    }
    EXPECT_GT(cal->validation.fraction_inside_3sigma_all, 0.85);
    EXPECT_EQ(cal->validation.dead_reckoning.size(), cal->increments.size());
    EXPECT_EQ(cal->P_mfa_rad2.size(), cal->epochs.size());
    EXPECT_EQ(cal->estimate.residuals_rad.size(), cal->increments.size());
  }
  EXPECT_GE(inside, total - 2);
}

TEST(IncrementalCalibration, ConditionGrowsLiveAndPacketSizeDoesNotMatter) {
  testing::SyntheticOptions o;
  const auto session = testing::SyntheticStation(o).Generate();
  const format::SessionFile& f = session.file;
  auto whole = IncrementalCalibration::Create(f.device);
  ASSERT_TRUE(whole.ok());
  ASSERT_TRUE(ReplaySession(f.epochs, f.imu, *whole).ok());

  // The same session as a station would send it: each epoch, then IMU packets of random size.
  auto live = IncrementalCalibration::Create(f.device);
  ASSERT_TRUE(live.ok());
  std::mt19937_64 rng(3);
  std::uniform_int_distribution<int> packet(1, 700);
  const ImuBlock& imu = f.imu[0];
  size_t next_epoch = 0, i = 0;
  bool held_before_second_axis = true;
  while (i < imu.rho_rad.size()) {
    const int64_t k = imu.first_k + static_cast<int64_t>(i);
    while (next_epoch < f.epochs.size() && f.epochs[next_epoch].t_s < f.device.imu.SampleTime(k + 700))
      ASSERT_TRUE(live->AddEpoch(f.epochs[next_epoch++]).ok());
    const size_t count = std::min<size_t>(packet(rng), imu.rho_rad.size() - i);
    ASSERT_TRUE(live->AddImu(k, std::span(imu.rho_rad).subspan(i, count)).ok());
    i += count;
    // Before the second turn ends (t < 160 s) all turns are about one axis: the condition must fail.
    if (f.device.imu.SampleTime(k) < 150.0 && live->condition().holds) held_before_second_axis = false;
  }
  EXPECT_TRUE(held_before_second_axis);
  EXPECT_TRUE(live->condition().holds);
  ASSERT_EQ(live->increments().size(), whole->increments().size());
  for (size_t n = 0; n < whole->increments().size(); ++n) {
    EXPECT_LT(so3::AngleBetween(live->increments()[n].A_imu, whole->increments()[n].A_imu), 1e-15);
    EXPECT_LT((live->increments()[n].E_imu_rad2 - whole->increments()[n].E_imu_rad2).norm(), 1e-25);
  }
  EXPECT_EQ(live->samples_integrated(), f.sample_count());
}

// Issue 24: a service checks a whole packet (its epochs, then its samples) against the session as it is,
// stores it, then applies it in place. Prepare must advance the session's order through the packet exactly as
// one AddEpoch or AddImu after another would (the independent computation here: the items added one by one to
// a copy), refuse at the same item with the same words, and change nothing when it refuses.
TEST(IncrementalCalibration, APacketPreparedThenAppliedIsItsItemsAddedOneByOne) {
  testing::SyntheticOptions o;
  o.star_sigma_rad = 5e-6;
  o.gyro_white_rad = 1e-7;
  const auto session = testing::SyntheticStation(o).Generate();
  const format::SessionFile& f = session.file;
  const ImuBlock& imu = f.imu[0];
  auto applied = IncrementalCalibration::Create(f.device);
  auto one_by_one = IncrementalCalibration::Create(f.device);
  ASSERT_TRUE(applied.ok() && one_by_one.ok());
  std::mt19937_64 rng(24);
  std::uniform_int_distribution<int> samples(1, 900), spoil(0, 9);
  size_t next_epoch = 0, i = 0;
  int refused = 0, packets = 0;
  while (i < imu.rho_rad.size()) {
    ASSERT_LT(packets, 2000) << "a packet refused for ever: " << i << " samples taken";
    const int64_t k = imu.first_k + static_cast<int64_t>(i);
    const size_t count = std::min<size_t>(samples(rng), imu.rho_rad.size() - i);
    std::vector<EpochMeasurement> epochs;
    for (size_t e = next_epoch; e < f.epochs.size() && f.epochs[e].t_s < f.device.imu.SampleTime(k + 900);
         ++e)
      epochs.push_back(f.epochs[e]);
    std::vector<Vector3d> rho(imu.rho_rad.begin() + static_cast<std::ptrdiff_t>(i),
                              imu.rho_rad.begin() + static_cast<std::ptrdiff_t>(i + count));
    int64_t first_k = k;
    // One packet in ten is spoiled the way a station gets it wrong: an epoch twice, the samples again from
    // before the last one, a NaN sample, an epoch with one star (dropped, not refused).
    const int how = spoil(rng);
    const size_t fresh_epochs = epochs.size();
    if (how == 0 && !epochs.empty()) epochs.push_back(epochs.back());
    if (how == 1 && i > 0) first_k = k - 1;
    if (how == 2) rho[count / 2].y() = std::nan("");
    if (how == 3 && !epochs.empty()) epochs.front().stars.resize(1);
    ++packets;
    // The independent way: each item added in turn to a copy of the session.
    IncrementalCalibration copy = *one_by_one;
    Status sequential = Status::Ok();
    int sequential_failed = -2;
    for (size_t e = 0; e < epochs.size() && sequential.ok(); ++e) {
      sequential = copy.AddEpoch(epochs[e]);
      if (!sequential.ok()) sequential_failed = static_cast<int>(e);
    }
    if (sequential.ok()) {
      sequential = copy.AddImu(first_k, rho);
      if (!sequential.ok()) sequential_failed = -1;
    }
    int failed = -2;
    const size_t epochs_before = applied->epochs().size();
    const int64_t samples_before = applied->samples_integrated();
    auto prepared = applied->Prepare(epochs, first_k, rho, &failed);
    ASSERT_EQ(prepared.ok(), sequential.ok())
        << "packet " << packets << " (spoiled " << how
        << "): " << (prepared.ok() ? sequential : prepared.status()).message();
    if (!prepared.ok()) {
      ++refused;
      if (how > 3 || (how == 0 && fresh_epochs == 0))
        ADD_FAILURE() << "an unspoiled packet refused: " << prepared.status().message();
      EXPECT_EQ(failed, sequential_failed) << prepared.status().message();
      EXPECT_EQ(prepared.status().message(), sequential.message());
      EXPECT_EQ(applied->epochs().size(), epochs_before);  // a refusal changes nothing
      EXPECT_EQ(applied->samples_integrated(), samples_before);
      continue;  // the station sends the packet again, right this time
    }
    applied->Apply(std::move(prepared).value());
    *one_by_one = std::move(copy);
    next_epoch += fresh_epochs;
    i += count;
  }
  EXPECT_GT(refused, 10) << "the spoiled packets were refused";
  ASSERT_EQ(applied->epochs().size(), one_by_one->epochs().size());
  ASSERT_EQ(applied->dropped_epochs().size(), one_by_one->dropped_epochs().size());
  EXPECT_GT(applied->dropped_epochs().size(), 0u);
  ASSERT_EQ(applied->increments().size(), one_by_one->increments().size());
  for (size_t n = 0; n < applied->increments().size(); ++n)
    EXPECT_EQ(so3::AngleBetween(applied->increments()[n].A_imu, one_by_one->increments()[n].A_imu), 0.0) << n;
  EXPECT_EQ(applied->samples_integrated(), f.sample_count());
  const auto a = applied->Solve(), b = one_by_one->Solve();
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(so3::AngleBetween(a->estimate.C_vf_to_mf, b->estimate.C_vf_to_mf), 0.0);
  EXPECT_LT(BetaErrorRad(a->estimate.C_vf_to_mf, o.beta_rad).cwiseAbs().maxCoeff(), 10 * so3::kArcsecToRad);
}

TEST(IncrementalCalibration, EpochWithTooFewStarsIsDroppedAndBridged) {
  testing::SyntheticOptions o;
  auto session = testing::SyntheticStation(o).Generate();
  session.file.epochs[5].stars.resize(1);
  const auto cal = SolveSynthetic(session.file);
  ASSERT_TRUE(cal.ok());
  ASSERT_EQ(cal->dropped_epochs.size(), 1u);
  EXPECT_EQ(cal->dropped_epochs[0].n, session.file.epochs[5].n);
  EXPECT_NE(cal->dropped_epochs[0].reason.find("1 star"), std::string::npos);
  EXPECT_EQ(cal->increments.size(), session.file.epochs.size() - 2);  // 5 → 7 is one increment
  EXPECT_LT(BetaErrorRad(cal->estimate.C_vf_to_mf, o.beta_rad).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(IncrementalCalibration, BadDataAreRefusedAtTheEdgeAndInOrderAndChangeNothing) {
  testing::SyntheticOptions o;
  const auto session = testing::SyntheticStation(o).Generate();
  auto cal = IncrementalCalibration::Create(session.file.device);
  ASSERT_TRUE(cal.ok());
  // The edge's check of an epoch (the file reader's, the adapter's), in each caller's vocabulary.
  EpochMeasurement e = session.file.epochs[0];
  e.stars[3].b_cf *= 0.71;
  const Status s = ValidateEpoch(session.file.device, e);
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("epoch 1: star 3: \"b\" is not a unit vector (|b| = 0.71"), std::string::npos)
      << s.message();
  EpochMeasurement noisy = session.file.epochs[0];
  noisy.stars[0].sigma_rad = 1.0;
  EXPECT_NE(ValidateEpoch(session.file.device, noisy)
                .message()
                .find("\"sigma_rad\" is 1: a star's σ must be in [2e-08, 0.01) rad"),
            std::string::npos)
      << ValidateEpoch(session.file.device, noisy).message();
  EXPECT_NE(ValidateEpoch(session.file.device, noisy, kSessionFileFields).message().find("\"sigma_arcsec\""),
            std::string::npos);
  // The core's own checks: order, and samples that are not gyro increments.
  ASSERT_TRUE(cal->AddEpoch(session.file.epochs[1]).ok());
  const Status back = cal->AddEpoch(session.file.epochs[0]);
  EXPECT_NE(back.message().find("\"n\" does not follow the previous epoch 2"), std::string::npos)
      << back.message();
  EXPECT_EQ(cal->epochs().size(), 1u);
  std::vector<Vector3d> rho = {Vector3d(0, 0, 0), Vector3d(0, std::nan(""), 0)};
  const Status nan = cal->AddImu(0, rho);
  EXPECT_NE(nan.message().find("k=1"), std::string::npos);
  EXPECT_EQ(cal->samples_integrated(), 0);
  // Too few increments, then a device that makes no sense: each vocabulary names its own field and unit.
  EXPECT_EQ(cal->Solve().status().code(), StatusCode::kInvalidArgument);
  DeviceDescription bad = session.file.device;
  bad.site.latitude_rad = 2.0;
  EXPECT_NE(ValidateDevice(bad).message().find("\"site.latitude_rad\" must be in [-1.5708, 1.5708] rad"),
            std::string::npos)
      << ValidateDevice(bad).message();
  EXPECT_NE(
      ValidateDevice(bad, kSessionFileFields).message().find("\"site.latitude_deg\" must be in [-90, 90]°"),
      std::string::npos)
      << ValidateDevice(bad, kSessionFileFields).message();
}

TEST(IncrementalCalibration, AGapAfterTheFirstEpochIsRefusedOrRejectsItsIncrementsByThePolicy) {
  testing::SyntheticOptions o;
  const auto session = testing::SyntheticStation(o).Generate();
  format::SessionFile gap = session.file;
  ImuBlock tail;
  tail.first_k = 30010;
  tail.rho_rad.assign(gap.imu[0].rho_rad.begin() + 30010, gap.imu[0].rho_rad.end());
  gap.imu[0].rho_rad.resize(30000);
  gap.imu.push_back(tail);
  auto refuse = IncrementalCalibration::Create(gap.device);
  const Status st = ReplaySession(gap.epochs, gap.imu, *refuse);
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("IMU samples k=30000..30009 are missing inside an epoch interval"),
            std::string::npos)
      << st.message();
  CalibrationOptions allow;
  allow.gaps = GapPolicy::kRejectIncrements;
  auto reject = IncrementalCalibration::Create(gap.device, allow);
  ASSERT_TRUE(ReplaySession(gap.epochs, gap.imu, *reject).ok());
  ASSERT_EQ(reject->rejected().size(), 1u);
  EXPECT_NE(reject->rejected()[0].reason.find("k=30000..30009"), std::string::npos)
      << reject->rejected()[0].reason;
}

TEST(IncrementalCalibration, SingleAxisSessionIsRefusedWithTheMissingAxis) {
  testing::SyntheticOptions o;
  o.turns = {{60.0, 20.0, Vector3d::UnitZ(), 0.25},
             {200.0, 20.0, Vector3d::UnitZ(), -0.2},
             {340.0, 20.0, Vector3d::UnitZ(), 0.3}};
  const auto session = testing::SyntheticStation(o).Generate();
  const auto cal = SolveSynthetic(session.file);
  EXPECT_EQ(cal.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(cal.status().message().find("missing axis"), std::string::npos) << cal.status().message();
}

}  // namespace
}  // namespace astrocal
