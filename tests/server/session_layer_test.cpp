// The session layer in process (issue 11, 13), on the in-memory Storage: a session's life (cancel, abandon,
// open again), the open-session limit, exactly-once with content, the live estimate, memory given back,
// watchers, and the bounds of a header. The same layer runs behind the real server in the process tests.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <condition_variable>
#include <future>
#include <mutex>
#include <set>
#include <thread>

#include "astrocal/core/covariance.h"
#include "astrocal/core/estimators.h"
#include "astrocal/core/so3.h"
#include "session_layer_fixture.h"

namespace astrocal::server {
namespace {

TEST_F(SessionLayer, ACancelledSessionKeepsItsDataAndTakesNoMore) {
  Start();
  const ScriptedSession s = MakeScriptedSession("LIFE-1", "life", true, 1);
  const std::string id = Open(s, "life-1");
  ASSERT_EQ(Send(s, id, 0, 5).ToString(), "OK");
  auto cancelled = manager_->Cancel(kCaller, id, "the unit fell off the stand");
  ASSERT_TRUE(cancelled.ok()) << cancelled.status().message();
  EXPECT_EQ(cancelled->state(), v1::CANCELLED);
  EXPECT_EQ(cancelled->state_reason(), "the unit fell off the stand");
  EXPECT_EQ(cancelled->last_acknowledged_sequence(), 5);
  EXPECT_GT(cancelled->samples(), 0);  // the progress it ended with
  // Again: the same answer. More data, a finish: refused, saying why.
  EXPECT_EQ(manager_->Cancel(kCaller, id, "again")->state_reason(), "the unit fell off the stand");
  v1::IngestRequest more = s.packets[5];
  more.set_session_id(id);
  auto refused = manager_->Ingest(kCaller, more);
  EXPECT_EQ(refused.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(refused.status().message().find("cancelled"), std::string::npos) << refused.status().message();
  EXPECT_EQ(manager_->Finish(kCaller, id).status().code(), StatusCode::kFailedPrecondition);
  // Its packets are still stored; its key answers with its state.
  int stored = 0;
  ASSERT_TRUE(storage_
                  .ForEachPacket(id,
                                 [&](int64_t, const std::string&) {
                                   ++stored;
                                   return Status::Ok();
                                 })
                  .ok());
  EXPECT_EQ(stored, 5);
  v1::OpenSessionRequest again;
  *again.mutable_header() = s.header;
  again.set_session_key("life-1");
  EXPECT_EQ(manager_->Open(kCaller, again)->state(), v1::CANCELLED);
  // A calibrated session is never withdrawn by cancelling it.
  const std::string id2 = Open(s, "life-2");
  ASSERT_EQ(Send(s, id2, 0, s.packets.size()).ToString(), "OK");
  ASSERT_TRUE(manager_->Finish(kCaller, id2).ok());
  EXPECT_EQ(manager_->Cancel(kCaller, id2, "").status().code(), StatusCode::kFailedPrecondition);
  EXPECT_EQ(manager_->Cancel(kCaller, "s-nobody", "").status().code(), StatusCode::kNotFound);
  EXPECT_EQ(manager_->Cancel(kCaller, id2, std::string(300, 'x')).status().code(),
            StatusCode::kInvalidArgument);
}

TEST_F(SessionLayer, AnIdleSessionIsAbandonedAndItsKeyOpensItAgain) {
  Limits limits;
  limits.abandon_after_s = 1.0;
  Start(limits);
  const ScriptedSession s = MakeScriptedSession("IDLE-1", "idle", true, 2);
  const std::string id = Open(s, "idle-1");
  ASSERT_EQ(Send(s, id, 0, 6).ToString(), "OK");
  EXPECT_EQ(manager_->jobs_in_memory(), 1);
  for (int i = 0; i < 40 && manager_->Get(kCaller, id)->state() != v1::ABANDONED; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  const v1::Progress abandoned = *manager_->Get(kCaller, id);
  ASSERT_EQ(abandoned.state(), v1::ABANDONED);
  EXPECT_NE(abandoned.state_reason().find("no packet for"), std::string::npos) << abandoned.state_reason();
  EXPECT_EQ(manager_->jobs_in_memory(), 0);  // its job has left memory
  EXPECT_EQ(storage_.GetSession(id)->state, kStateAbandoned);
  v1::IngestRequest next = s.packets[6];
  next.set_session_id(id);
  auto refused = manager_->Ingest(kCaller, next);
  EXPECT_EQ(refused.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(refused.status().message().find("open it again"), std::string::npos)
      << refused.status().message();
  // OpenSession with its key: OPEN again, its job rebuilt from storage, resumed where it stopped.
  v1::OpenSessionRequest req;
  *req.mutable_header() = s.header;
  req.set_session_key("idle-1");
  auto reopened = manager_->Open(kCaller, req);
  ASSERT_TRUE(reopened.ok()) << reopened.status().message();
  EXPECT_EQ(reopened->session_id(), id);
  EXPECT_FALSE(reopened->created());
  EXPECT_EQ(reopened->state(), v1::OPEN);
  EXPECT_EQ(reopened->last_acknowledged_sequence(), 6);
  ASSERT_TRUE(reopened->has_last_sample_k());
  ASSERT_EQ(Send(s, id, 6, s.packets.size()).ToString(), "OK");
  auto cal = manager_->Finish(kCaller, id);
  ASSERT_TRUE(cal.ok()) << cal.status().message();
  // The same β as the uninterrupted session.
  testing::Oracle oracle;
  const std::vector<ScriptedSession> one = {s};
  const auto& truth = oracle.At(one, 0, static_cast<int64_t>(s.packets.size()));
  ASSERT_TRUE(truth.calibration);
  for (int i = 0; i < 3; ++i)
    EXPECT_DOUBLE_EQ(cal->beta_deg(i), truth.calibration->estimate.beta_rad[i] * so3::kRadToDeg);
}

TEST_F(SessionLayer, ASessionIdleAcrossARestartIsAbandonedAtStartNotReplayed) {
  Limits limits;
  limits.abandon_after_s = 1.0;
  Start(limits);
  const ScriptedSession s = MakeScriptedSession("IDLE-2", "idle2", true, 12);
  const std::string id = Open(s, "idle2-1");
  ASSERT_EQ(Send(s, id, 0, 3).ToString(), "OK");
  manager_ = nullptr;  // the server stops; time passes
  std::this_thread::sleep_for(std::chrono::milliseconds(2100));
  Start(limits);
  const v1::Progress p = *manager_->Get(kCaller, id);
  EXPECT_EQ(p.state(), v1::ABANDONED);
  EXPECT_NE(p.state_reason().find("found when the server started"), std::string::npos) << p.state_reason();
  EXPECT_EQ(p.last_acknowledged_sequence(), 3);
  EXPECT_EQ(manager_->jobs_in_memory(), 0);
}

TEST_F(SessionLayer, OnlyOpenSessionsCountTowardTheLimitAndAKnownKeyIsAlwaysAnswered) {
  Limits limits;
  limits.max_open_sessions = 2;
  Start(limits);
  const ScriptedSession s = MakeScriptedSession("LIMIT-1", "limit", true, 3);
  const std::string a = Open(s, "limit-a");
  const std::string b = Open(s, "limit-b");
  Open(s, "limit-c", StatusCode::kResourceExhausted);
  EXPECT_EQ(Open(s, "limit-a"), a);  // a retry at the limit is answered
  ASSERT_TRUE(manager_->Cancel(kCaller, b, "").ok());
  const std::string c = Open(s, "limit-c");  // a cancelled session frees its place
  ASSERT_FALSE(c.empty());
  ASSERT_EQ(Send(s, a, 0, s.packets.size()).ToString(), "OK");
  ASSERT_TRUE(manager_->Finish(kCaller, a).ok());
  EXPECT_FALSE(Open(s, "limit-d").empty());  // so does a finished one
  Open(s, "limit-e", StatusCode::kResourceExhausted);
  EXPECT_EQ(Open(s, "limit-b"), b);  // a cancelled one's key is answered too
}

TEST_F(SessionLayer, ARepeatIsAcknowledgedOnlyWithTheSameContent) {
  Start();
  const ScriptedSession s = MakeScriptedSession("REPEAT-1", "repeat", true, 4);
  const std::string id = Open(s, "repeat-1");
  ASSERT_EQ(Send(s, id, 0, 4).ToString(), "OK");
  v1::IngestRequest same = s.packets[2];
  same.set_session_id(id);
  auto acked = manager_->Ingest(kCaller, same);
  ASSERT_TRUE(acked.ok());
  EXPECT_EQ(acked->acknowledged_sequence(), 4);
  v1::IngestRequest other = same;
  other.mutable_imu()->set_rho_rad(5, other.imu().rho_rad(5) * (1 + 1e-12));
  auto refused = manager_->Ingest(kCaller, other);
  EXPECT_EQ(refused.status().code(), StatusCode::kAlreadyExists);
  EXPECT_NE(refused.status().message().find("packet 3 was acknowledged with other content"),
            std::string::npos)
      << refused.status().message();
  EXPECT_NE(refused.status().message().find("send new data as 5"), std::string::npos);
  // The same holds after the job was rebuilt from storage (a restart).
  manager_ = nullptr;
  Start();
  EXPECT_EQ(manager_->Ingest(kCaller, other).status().code(), StatusCode::kAlreadyExists);
  EXPECT_TRUE(manager_->Ingest(kCaller, same).ok());
}

// Issue 24: the live estimate is the configured estimator on every increment received (the numbers that will
// be stored), with the paper's beside it, both current once the last packet's refresh is done; after the
// finish it is the stored calibration's.
TEST_F(SessionLayer, TheProgressAfterAFastStreamIsTheConfiguredEstimatorOnAllItsDataAndThePapersBeside) {
  Start();
  const ScriptedSession s = MakeScriptedSession("LIVE-1", "live", true, 5);
  const std::string id = Open(s, "live-1");
  ASSERT_EQ(Send(s, id, 0, s.packets.size()).ToString(), "OK");
  manager_->WaitUntilIdle();  // the last packet's refresh, off the strand
  const v1::Progress p = *manager_->Get(kCaller, id);
  // The same increments in the core, computed here.
  CalibrationOptions options;
  options.estimator.kind = ServerConfig{}.estimator;
  auto truth = IncrementalCalibration::Create(s.device, options);
  ASSERT_TRUE(truth.ok());
  for (const v1::IngestRequest& packet : s.packets) ASSERT_TRUE(testing::FeedPacket(packet, *truth).ok());
  const SessionView view{&truth->device(), truth->epochs(), truth->increments()};
  auto batch = Estimate(view, options.estimator);
  ASSERT_TRUE(batch.ok()) << batch.status().message();
  auto paper = EstimatePaper(truth->increments(), options.estimator.gauss_newton);
  ASSERT_TRUE(paper.ok());
  AddPaperSystematics(view, *paper);
  ASSERT_EQ(p.estimate().beta_deg_size(), 3);
  EXPECT_EQ(p.estimate().estimator(), EstimatorKindName(options.estimator.kind));
  EXPECT_EQ(p.estimate().increments(), static_cast<int>(truth->increments().size()));
  EXPECT_EQ(p.estimate().increments(), p.increments_used());
  EXPECT_EQ(p.paper_estimate().estimator(), "paper");
  EXPECT_EQ(p.paper_estimate().increments(), p.increments_used());
  for (int i = 0; i < 3; ++i) {
    // The configured estimator bit for bit (the same data, the same code); the paper's Gauss–Newton
    // warm-started from its last estimate, to its own tolerance.
    EXPECT_EQ(p.estimate().beta_deg(i), batch->beta_rad[i] * so3::kRadToDeg) << i;
    EXPECT_EQ(p.estimate().sigma_beta_total_arcsec(i),
              SigmaOf(batch->P_beta_total_rad2)[i] * so3::kRadToArcsec);
    EXPECT_NEAR(p.paper_estimate().beta_deg(i), paper->beta_rad[i] * so3::kRadToDeg, 1e-6 / 3600.0) << i;
    EXPECT_NEAR(p.paper_estimate().sigma_beta_total_arcsec(i),
                SigmaOf(paper->P_beta_total_rad2)[i] * so3::kRadToArcsec, 1e-6);
  }
  EXPECT_GT(p.estimate().epoch_n(), 0);
  EXPECT_EQ(p.estimate().computed_utc().size(), 20u);
  auto cal = manager_->Finish(kCaller, id);
  ASSERT_TRUE(cal.ok());
  const v1::Progress done = *manager_->Get(kCaller, id);
  EXPECT_EQ(done.state(), v1::CALIBRATED);
  EXPECT_FALSE(done.solving());
  EXPECT_EQ(done.estimate().estimator(), cal->estimator());
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(done.estimate().beta_deg(i), cal->beta_deg(i));
    EXPECT_EQ(done.estimate().sigma_beta_total_arcsec(i), cal->sigma_beta_total_arcsec(i));
    EXPECT_EQ(cal->beta_deg(i), p.estimate().beta_deg(i)) << "the live numbers are those stored";
  }
  // A restart reads the same from storage.
  manager_ = nullptr;
  Start();
  const v1::Progress after = *manager_->Get(kCaller, id);
  EXPECT_EQ(after.estimate().beta_deg(0), cal->beta_deg(0));
  EXPECT_EQ(after.increments_used(), done.increments_used());
}

TEST_F(SessionLayer, TheLiveEstimateFollowsTheDataDuringAFastStream) {
  Start();
  const ScriptedSession s = MakeScriptedSession("FAST-1", "fast", true, 11, 500);
  const std::string id = Open(s, "fast-1");
  std::set<int> seen;  // the increments the estimate came from, as the packets go
  int before = 0;      // increments used after the packet before this one
  for (size_t i = 0; i < s.packets.size(); ++i) {
    v1::IngestRequest p = s.packets[i];
    p.set_session_id(id);
    auto r = manager_->Ingest(kCaller, p);
    ASSERT_TRUE(r.ok()) << r.status().message();
    // Never more than one refresh behind: soon after a packet the estimate has at least the increments of
    // the packet before it (however slow the machine: the wait is a guard of 60 s, not a measured time).
    v1::Progress now = r->progress();
    for (int k = 0; k < 6000 && now.condition().holds() && now.estimate_failure().empty() &&
                    now.estimate().increments() < before;
         ++k) {
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
      now = *manager_->Get(kCaller, id);
    }
    if (now.condition().holds() && now.estimate_failure().empty()) {
      EXPECT_GE(now.estimate().increments(), before) << "packet " << i + 1;
    }
    if (now.has_estimate()) seen.insert(now.estimate().increments());
    before = r->progress().increments_used();
  }
  EXPECT_GE(seen.size(), 3u) << "the estimate froze while the packets came";
}

TEST_F(SessionLayer, WatchersGetAnEventOnlyWhenTheProgressChangedAndAFinalOneAtShutdown) {
  Start();
  const ScriptedSession s = MakeScriptedSession("WATCH-1", "watch", true, 6);
  const std::string id = Open(s, "watch-1");
  uint64_t seen = 0;
  v1::Progress p;
  ASSERT_EQ(*manager_->WaitForProgress(kCaller, id, &seen, std::chrono::milliseconds(10), &p),
            SessionManager::WaitResult::kChanged);
  // Nothing new: the wait times out without an event.
  EXPECT_EQ(*manager_->WaitForProgress(kCaller, id, &seen, std::chrono::milliseconds(50), &p),
            SessionManager::WaitResult::kTimeout);
  ASSERT_EQ(Send(s, id, 0, 1).ToString(), "OK");
  EXPECT_EQ(*manager_->WaitForProgress(kCaller, id, &seen, std::chrono::milliseconds(50), &p),
            SessionManager::WaitResult::kChanged);
  EXPECT_EQ(p.last_acknowledged_sequence(), 1);
  std::thread stopper([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    manager_->Shutdown();
  });
  const auto t0 = std::chrono::steady_clock::now();
  auto r = manager_->WaitForProgress(kCaller, id, &seen, std::chrono::seconds(20), &p);
  stopper.join();
  // Woken by the shutdown, not by the timeout (an event arriving meanwhile is an acceptable answer too).
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(20));
  EXPECT_NE(*r, SessionManager::WaitResult::kTimeout);
  EXPECT_EQ(*manager_->WaitForProgress(kCaller, id, &seen, std::chrono::seconds(20), &p),
            SessionManager::WaitResult::kStopping);
}

TEST_F(SessionLayer, AHeaderOutsideItsBoundsIsRefusedQuicklyAndSaysWhichBound) {
  Start();
  const ScriptedSession s = MakeScriptedSession("BOUND-1", "bound", true, 7);
  const auto open = [&](v1::SessionHeader header, const std::string& key) {
    v1::OpenSessionRequest req;
    *req.mutable_header() = std::move(header);
    req.set_session_key(key);
    return manager_->Open(kCaller, req);
  };
  struct Case {
    std::string what, serial, key, fragment;
  };
  const std::vector<Case> cases = {
      {"a serial with a slash", "LINE/3", "k1", "\"serial\" must be 1 to 64 characters"},
      {"a serial with a newline", "UNIT-1\nFAKE LOG LINE", "k2", "UNIT-1\\nFAKE"},
      {"a serial of 65 characters", std::string(65, 'A'), "k3", "must be 1 to 64"},
      {"an empty serial", "", "k4", "must be 1 to 64"},
      {"a 1 MiB serial", std::string(1 << 20, 'B'), "k5", "(1048576 bytes)"},
      {"a key of 129 bytes", "BOUND-1", std::string(129, 'k'), "1 to 128 printable ASCII"},
      {"a key with a control character", "BOUND-1", "key\x01", "printable ASCII"},
      {"an empty key", "BOUND-1", "", "session_key is empty"},
  };
  for (const Case& c : cases) {
    v1::SessionHeader h = s.header;
    h.set_serial(c.serial);
    auto r = open(h, c.key);
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument) << c.what;
    EXPECT_NE(r.status().message().find(c.fragment), std::string::npos)
        << c.what << ": " << r.status().message();
    EXPECT_LT(r.status().message().size(), 400u) << c.what << ": the message quotes too much";
  }
  // 60 001 cameras: refused at once by their number (the duplicate check is linear, never reached here).
  v1::SessionHeader many = s.header;
  for (int i = 0; i < 60000; ++i) *many.add_cameras() = s.header.cameras(1);
  const auto t0 = std::chrono::steady_clock::now();
  auto r = open(many, "many-cameras");
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("at most 16"), std::string::npos) << r.status().message();
  // Twice the same camera id.
  v1::SessionHeader twice = s.header;
  twice.mutable_cameras(2)->set_id(twice.cameras(1).id());
  EXPECT_NE(open(twice, "twice").status().message().find("\"id\" is used twice"), std::string::npos);
  EXPECT_LT(std::chrono::steady_clock::now() - t0,
            std::chrono::seconds(30));       // a bound on a hang, not a speed
  EXPECT_EQ(manager_->jobs_in_memory(), 0);  // nothing was opened
}

TEST_F(SessionLayer, FinishedSessionsLeaveMemoryAndAreStillRead) {
  Start();
  const ScriptedSession s = MakeScriptedSession("MEM-1", "mem", true, 8);
  std::vector<std::string> ids;
  for (int i = 0; i < 5; ++i) {
    ids.push_back(Open(s, fmt::format("mem-{}", i)));
    ASSERT_EQ(Send(s, ids.back(), 0, s.packets.size()).ToString(), "OK");
    ASSERT_TRUE(manager_->Finish(kCaller, ids.back()).ok());
  }
  EXPECT_EQ(manager_->jobs_in_memory(), 0);
  for (const std::string& id : ids) {
    const v1::Progress p = *manager_->Get(kCaller, id);
    EXPECT_EQ(p.state(), v1::CALIBRATED);
    EXPECT_GT(p.increments_used(), 0);
    EXPECT_TRUE(p.condition().holds());
    EXPECT_TRUE(manager_->Finish(kCaller, id).ok());  // the stored calibration, from storage
  }
}

// Issue 24: while one session's final solve runs (held here on purpose), the rest of the server answers: that
// session shows it is being solved, another session takes packets, is read and watched, and a second finish
// of the first joins the same solve (one calibration).
TEST_F(SessionLayer, ReadsWatchesAndPacketsOfOthersAnswerWhileASolveRuns) {
  Start();
  std::mutex mutex;
  std::condition_variable cv;
  bool solving = false, release = false;
  int solves = 0;
  manager_->set_before_final_solve([&](const std::string&) {
    std::unique_lock<std::mutex> lock(mutex);
    ++solves;
    solving = true;
    cv.notify_all();
    cv.wait(lock, [&] { return release; });
  });
  const ScriptedSession a = MakeScriptedSession("SOLVE-A", "solve-a", true, 21);
  const ScriptedSession b = MakeScriptedSession("SOLVE-B", "solve-b", true, 22);
  const std::string ida = Open(a, "solve-a-1"), idb = Open(b, "solve-b-1");
  ASSERT_EQ(Send(a, ida, 0, a.packets.size()).ToString(), "OK");
  ASSERT_EQ(Send(b, idb, 0, 5).ToString(), "OK");
  auto first = std::async(std::launch::async, [&] { return manager_->Finish(kCaller, ida); });
  {
    std::unique_lock<std::mutex> lock(mutex);
    ASSERT_TRUE(cv.wait_for(lock, std::chrono::seconds(30), [&] { return solving; }));
  }
  auto second = std::async(std::launch::async, [&] { return manager_->Finish(kCaller, ida); });
  // Meanwhile: A says it is being solved, B is read, fed and watched.
  const v1::Progress pa = *manager_->Get(kCaller, ida);
  EXPECT_TRUE(pa.solving());
  EXPECT_EQ(pa.state(), v1::OPEN);
  EXPECT_EQ(manager_->Get(kCaller, idb)->last_acknowledged_sequence(), 5);
  ASSERT_EQ(Send(b, idb, 5, 8).ToString(), "OK");
  uint64_t seen = 0;
  v1::Progress watched;
  EXPECT_EQ(*manager_->WaitForProgress(kCaller, idb, &seen, std::chrono::seconds(5), &watched),
            SessionManager::WaitResult::kChanged);
  EXPECT_EQ(watched.last_acknowledged_sequence(), 8);
  EXPECT_EQ(first.wait_for(std::chrono::milliseconds(50)), std::future_status::timeout)
      << "the solve was held";
  {
    std::lock_guard<std::mutex> lock(mutex);
    release = true;
  }
  cv.notify_all();
  auto one = first.get(), two = second.get();
  ASSERT_TRUE(one.ok()) << one.status().message();
  ASSERT_TRUE(two.ok()) << two.status().message();
  EXPECT_EQ(one->version(), 1);
  EXPECT_EQ(two->version(), 1);  // the same calibration: the second finish joined the first
  EXPECT_EQ(solves, 1);
  EXPECT_FALSE(manager_->Get(kCaller, ida)->solving());
}

// What is stored and digested of a packet is the packet without its session id (the row's key): cut off the
// front of the packet's serialization, it is byte for byte the serialization of a copy with the id cleared,
// for packets of samples, of epochs, and ids of every length.
TEST(StoredPayload, IsThePacketWithoutItsSessionIdByteForByte) {
  const ScriptedSession script = MakeScriptedSession("PAYLOAD-1", "payload-key", true, 7);
  int with_epochs = 0;
  for (const std::string& id :
       {std::string(), std::string("s"), std::string(36, 'a'), std::string(200, 'b')}) {
    for (const v1::IngestRequest& original : script.packets) {
      v1::IngestRequest p = original;
      p.set_session_id(id);
      v1::IngestRequest cleared = p;
      cleared.clear_session_id();
      ASSERT_EQ(StoredPayload(p), cleared.SerializeAsString()) << "id of " << id.size() << " characters";
      v1::IngestRequest back;
      ASSERT_TRUE(back.ParseFromString(StoredPayload(p)));
      EXPECT_TRUE(back.session_id().empty());
      EXPECT_EQ(back.sequence(), p.sequence());
      with_epochs += p.epochs_size() > 0;
    }
  }
  EXPECT_GT(with_epochs, 0);
}

}  // namespace
}  // namespace astrocal::server
