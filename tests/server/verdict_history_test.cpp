// A session's verdict and history (SPEC §17, issue 25) in the session layer: in progress while it streams,
// failing when its rotations stay about one axis, stalled when its station is silent (its watchers told), a
// cancelled one's reason, the calibration's verdict against the acceptance limits (stored, and the same in
// its progress and its document), and the estimates over the session, whole after a restart.
#include <gtest/gtest.h>

#include <chrono>
#include <ctime>
#include <nlohmann/json.hpp>
#include <thread>

#include "astrocal/core/so3.h"
#include "session_layer_fixture.h"

namespace astrocal::server {
namespace {

bool Has(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

TEST_F(SessionLayer, AStreamingSessionIsInProgressAndItsCalibrationCarriesItsVerdict) {
  Start();
  const ScriptedSession s = MakeScriptedSession("VERDICT-1", "verdict", true, 21);
  const std::string id = Open(s, "verdict-1");
  v1::Progress p = *manager_->Get(kCaller, id);
  EXPECT_EQ(p.verdict(), v1::Verdict::IN_PROGRESS);
  EXPECT_TRUE(Has(p.verdict_reason(), "waiting for increments")) << p.verdict_reason();
  EXPECT_TRUE(p.last_packet_utc().empty());
  ASSERT_EQ(Send(s, id, 0, s.packets.size()).ToString(), "OK");
  manager_->WaitUntilIdle();
  p = *manager_->Get(kCaller, id);
  ASSERT_TRUE(p.condition().holds());
  EXPECT_EQ(p.verdict(), v1::Verdict::IN_PROGRESS);
  EXPECT_TRUE(Has(p.verdict_reason(), "σ total now ψ")) << p.verdict_reason();
  EXPECT_EQ(p.last_packet_utc().size(), 20u) << p.last_packet_utc();
  auto cal = manager_->Finish(kCaller, id);
  ASSERT_TRUE(cal.ok()) << cal.status().message();
  EXPECT_EQ(cal->verdict(), v1::Verdict::ACCEPTED) << cal->verdict_reason();
  const v1::Progress done = *manager_->Get(kCaller, id);
  EXPECT_EQ(done.verdict(), cal->verdict());
  EXPECT_EQ(done.verdict_reason(), cal->verdict_reason());
  EXPECT_FALSE(done.has_plan()) << "no advice for an ended session";
  const auto doc = nlohmann::json::parse(cal->calibration_json());
  EXPECT_EQ(doc["verdict"], "ACCEPTED");
  EXPECT_EQ(doc["verdict_reason"], cal->verdict_reason());
  // After a restart the stored progress keeps it.
  manager_ = nullptr;
  Start();
  EXPECT_EQ(manager_->Get(kCaller, id)->verdict(), v1::Verdict::ACCEPTED);
}

TEST_F(SessionLayer, ACalibrationOutsideTheAcceptanceLimitsIsStoredAndSaysWhichLimit) {
  AcceptanceLimits strict;
  strict.sigma_total_rad = Vector3d(0.01, 0.0, 0.0) * so3::kArcsecToRad;  // ψ only: no unit reaches it
  Start({}, strict);
  const ScriptedSession s = MakeScriptedSession("VERDICT-2", "limits", true, 22);
  const std::string id = Open(s, "limits-2");
  ASSERT_EQ(Send(s, id, 0, s.packets.size()).ToString(), "OK");
  auto cal = manager_->Finish(kCaller, id);
  ASSERT_TRUE(cal.ok()) << cal.status().message();
  EXPECT_EQ(cal->version(), 1) << "stored all the same";
  EXPECT_EQ(cal->verdict(), v1::Verdict::OUTSIDE_LIMITS);
  EXPECT_TRUE(Has(cal->verdict_reason(), "σ total ψ")) << cal->verdict_reason();
  EXPECT_TRUE(Has(cal->verdict_reason(), "is above the limit 0.01″")) << cal->verdict_reason();
  EXPECT_FALSE(Has(cal->verdict_reason(), "ϑ")) << "ϑ has no limit: " << cal->verdict_reason();
  ASSERT_EQ(cal->acceptance().sigma_total_arcsec_size(), 3);
  EXPECT_NEAR(cal->acceptance().sigma_total_arcsec(0), 0.01, 1e-12);
  EXPECT_EQ(cal->acceptance().sigma_total_arcsec(1), 0.0);
  EXPECT_EQ(manager_->Get(kCaller, id)->verdict(), v1::Verdict::OUTSIDE_LIMITS);
  // The latest of the unit, as a line's MES reads it, says so too.
  auto latest = manager_->GetCalibration(kCaller, "VERDICT-2", 0);
  ASSERT_TRUE(latest.ok());
  EXPECT_EQ(latest->verdict(), v1::Verdict::OUTSIDE_LIMITS);
  const auto doc = nlohmann::json::parse(latest->calibration_json());
  EXPECT_EQ(doc["acceptance"]["sigma_total_arcsec"][1], nullptr);
}

TEST_F(SessionLayer, ASessionTurnedAboutOneAxisIsFailingOnceTheConditionIsDue) {
  Limits limits;
  limits.condition_due_increments = 5;
  Start(limits);
  const ScriptedSession s = MakeScriptedSession("VERDICT-3", "one-axis", false, 23, 500);
  const std::string id = Open(s, "one-axis-3");
  bool in_progress_first = false;
  v1::Progress p;
  for (size_t i = 0; i < s.packets.size(); ++i) {
    ASSERT_EQ(Send(s, id, i, i + 1).ToString(), "OK");
    p = *manager_->Get(kCaller, id);
    ASSERT_FALSE(p.condition().holds());
    if (p.increments_used() < 5) {
      EXPECT_EQ(p.verdict(), v1::Verdict::IN_PROGRESS) << p.verdict_reason();
      in_progress_first = true;
    } else {
      EXPECT_EQ(p.verdict(), v1::Verdict::FAILING) << p.verdict_reason();
    }
  }
  EXPECT_TRUE(in_progress_first);
  ASSERT_GE(p.increments_used(), 5);
  EXPECT_TRUE(Has(p.verdict_reason(), "two-distinct-axes condition still fails")) << p.verdict_reason();
  EXPECT_TRUE(Has(p.verdict_reason(), p.condition().advice())) << "what to do: " << p.verdict_reason();
}

TEST_F(SessionLayer, ASilentStationsSessionIsStalledItsWatchersAreToldAfterARestartTooAndAPacketResumesIt) {
  Limits limits;
  limits.stalled_after_s = 1.0;
  Start(limits);
  const ScriptedSession s = MakeScriptedSession("VERDICT-4", "stalled", true, 24);
  const std::string id = Open(s, "stalled-4");
  ASSERT_EQ(Send(s, id, 0, 3).ToString(), "OK");
  const auto acknowledged = std::chrono::steady_clock::now();
  manager_->WaitUntilIdle();
  uint64_t seen = 0;
  v1::Progress p;
  ASSERT_EQ(*manager_->WaitForProgress(kCaller, id, &seen, std::chrono::milliseconds(10), &p),
            SessionManager::WaitResult::kChanged);
  EXPECT_EQ(p.verdict(), v1::Verdict::IN_PROGRESS);
  // No packet for a second: the watcher hears of it without asking (a guard of 10 s, not a measured time).
  bool stalled = false;
  for (int i = 0; i < 100 && !stalled; ++i) {
    (void)manager_->WaitForProgress(kCaller, id, &seen, std::chrono::milliseconds(100), &p);
    stalled = p.verdict() == v1::Verdict::STALLED;
  }
  ASSERT_TRUE(stalled) << p.verdict_reason();
  EXPECT_TRUE(Has(p.verdict_reason(), "no packet for")) << p.verdict_reason();
  EXPECT_TRUE(Has(p.verdict_reason(), "limits.stalled_after_s = 1 s")) << p.verdict_reason();
  EXPECT_EQ(p.state(), v1::OPEN) << "stalled is a verdict, not a state";
  const std::string last_packet_utc = p.last_packet_utc();
  EXPECT_FALSE(last_packet_utc.empty());
  // A restart while it is stalled, 3.5 s after the last packet: the session comes back OPEN and, still
  // silent,
  // stalled again; its last packet's time is the stored one's — when the packet's row was written, which is
  // before its acknowledgement (a moment before on a loaded machine; both in whole seconds), not the
  // restart's.
  std::this_thread::sleep_until(acknowledged + std::chrono::milliseconds(3500));
  manager_ = nullptr;
  Start(limits);
  stalled = false;
  seen = 0;
  for (int i = 0; i < 100 && !stalled; ++i) {
    (void)manager_->WaitForProgress(kCaller, id, &seen, std::chrono::milliseconds(100), &p);
    stalled = p.verdict() == v1::Verdict::STALLED;
  }
  ASSERT_TRUE(stalled) << p.verdict_reason();
  EXPECT_EQ(p.state(), v1::OPEN);
  ASSERT_FALSE(p.last_packet_utc().empty());
  const auto unix_s = [](const std::string& utc) {
    std::tm tm{};
    EXPECT_NE(strptime(utc.c_str(), "%Y-%m-%dT%H:%M:%SZ", &tm), nullptr) << utc;
    return static_cast<int64_t>(timegm(&tm));
  };
  const int64_t stored_after_live_s = unix_s(p.last_packet_utc()) - unix_s(last_packet_utc);
  EXPECT_LE(stored_after_live_s, 1) << p.last_packet_utc() << " vs " << last_packet_utc
                                    << " (the restart's?)";
  EXPECT_GE(stored_after_live_s, -2) << p.last_packet_utc() << " vs " << last_packet_utc;
  ASSERT_EQ(Send(s, id, 3, 4).ToString(), "OK");
  EXPECT_EQ(manager_->Get(kCaller, id)->verdict(), v1::Verdict::IN_PROGRESS);
}

TEST_F(SessionLayer, ACancelledSessionsVerdictCarriesItsReasonAndWho) {
  Start();
  const ScriptedSession s = MakeScriptedSession("VERDICT-5", "cancel", true, 25);
  const std::string id = Open(s, "cancel-5");
  ASSERT_EQ(Send(s, id, 0, 2).ToString(), "OK");
  auto p = manager_->Cancel(kCaller, id, "the stand's tilt axis jammed");
  ASSERT_TRUE(p.ok());
  EXPECT_EQ(p->verdict(), v1::Verdict::CANCELLED);
  EXPECT_EQ(p->verdict_reason(), "cancelled by anonymous: the stand's tilt axis jammed");
  EXPECT_FALSE(p->has_plan());
}

TEST_F(SessionLayer,
       TheHistoryHasAnEstimatePerNewEpochWithItsConditionEndsWithTheStoredOneAndSurvivesARestart) {
  Start();
  const ScriptedSession s = MakeScriptedSession("HISTORY-1", "history", true, 26, 500);
  const std::string id = Open(s, "history-1");
  for (size_t i = 0; i < s.packets.size(); ++i) {
    ASSERT_EQ(Send(s, id, i, i + 1).ToString(), "OK");
    manager_->WaitUntilIdle();  // each packet's refresh lands before the next (a real station's pace)
  }
  const v1::SessionHistory live = *manager_->History(kCaller, id);
  EXPECT_EQ(live.session_id(), id);
  EXPECT_TRUE(live.note().empty()) << live.note();
  const v1::Progress p = *manager_->Get(kCaller, id);
  ASSERT_GE(live.estimates_size(), 3);
  for (int i = 1; i < live.estimates_size(); ++i)
    EXPECT_GT(live.estimates(i).increments(), live.estimates(i - 1).increments()) << i;
  EXPECT_EQ(live.estimates(live.estimates_size() - 1).increments(), p.increments_used());
  EXPECT_EQ(live.estimates(live.estimates_size() - 1).beta_deg(0), p.estimate().beta_deg(0));
  // Each point has the §6 condition as it was: Σ HₙᵀHₙ gains a positive semi-definite term with each
  // increment, so no eigenvalue falls from one point to the next (Weyl), and the last is the session's now.
  for (int k = 0; k < live.estimates_size(); ++k) {
    const v1::Condition& c = live.estimates(k).condition();
    ASSERT_EQ(c.eigenvalues_size(), 3) << k;
    EXPECT_TRUE(c.holds()) << k << ": an estimate is made once the condition holds";
    EXPECT_LE(c.eigenvalues(0), c.eigenvalues(1)) << k;
    EXPECT_EQ(c.bundles_size(), 0) << k;
    EXPECT_FALSE(live.estimates(k).has_plan()) << "no stand, no plan";
    if (k == 0) continue;
    for (int i = 0; i < 3; ++i)
      EXPECT_GE(c.eigenvalues(i), live.estimates(k - 1).condition().eigenvalues(i) * (1 - 1e-12))
          << k << " " << i;
  }
  const v1::Condition& last = live.estimates(live.estimates_size() - 1).condition();
  for (int i = 0; i < 3; ++i) EXPECT_EQ(last.eigenvalues(i), p.condition().eigenvalues(i)) << i;
  auto cal = manager_->Finish(kCaller, id);
  ASSERT_TRUE(cal.ok());
  const v1::SessionHistory done = *manager_->History(kCaller, id);
  ASSERT_GE(done.estimates_size(), live.estimates_size());
  for (int i = 0; i < 3; ++i)
    EXPECT_EQ(done.estimates(done.estimates_size() - 1).beta_deg(i), cal->beta_deg(i)) << "the stored one";
  // A restart: the stored document has the same history.
  manager_ = nullptr;
  Start();
  const v1::SessionHistory stored = *manager_->History(kCaller, id);
  ASSERT_EQ(stored.estimates_size(), done.estimates_size());
  for (int k = 0; k < stored.estimates_size(); ++k) {
    EXPECT_EQ(stored.estimates(k).epoch_n(), done.estimates(k).epoch_n());
    for (int i = 0; i < 3; ++i) EXPECT_EQ(stored.estimates(k).beta_deg(i), done.estimates(k).beta_deg(i));
    ASSERT_EQ(stored.estimates(k).condition().eigenvalues_size(), 3) << k;
    EXPECT_EQ(stored.estimates(k).condition().eigenvalues(0), done.estimates(k).condition().eigenvalues(0))
        << k;
  }
  EXPECT_EQ(manager_->History(kCaller, "no-such-session").status().code(), StatusCode::kNotFound);
}

}  // namespace
}  // namespace astrocal::server
