// The session layer's executors (issue 24, docs/DESIGN.md "Threads and locks"): a strand runs its session's
// tasks one at a time and in order, a held strand runs nothing until its completion, Dispatch runs on the
// caller's thread only when the strand is idle; the storage's write queue is bounded and says so.
#include "strand.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <future>
#include <thread>
#include <vector>

#include "open_places.h"
#include "reasons.h"
#include "write_queue.h"

namespace astrocal::server {
namespace {

using namespace std::chrono_literals;

// Waits until `done` or 30 s (a test that would hang fails instead).
template <class F>
bool Eventually(F done) {
  for (int i = 0; i < 3000; ++i) {
    if (done()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return done();
}

TEST(Strand, TasksOfOneStrandRunOneAtATimeInTheOrderPostedWhileStrandsShareThePool) {
  WorkerPool pool(4, "test-strand");
  constexpr int kStrands = 16, kProducers = 3, kTasks = 400;
  struct Sessionish {
    std::shared_ptr<Strand> strand;
    std::atomic<int> inside{0};
    std::atomic<int> overlaps{0};
    std::vector<int> last_of_producer = std::vector<int>(kProducers, -1);
    std::atomic<int> out_of_order{0};
    std::atomic<int> ran{0};
  };
  std::vector<std::unique_ptr<Sessionish>> sessions;
  for (int s = 0; s < kStrands; ++s) {
    sessions.push_back(std::make_unique<Sessionish>());
    sessions.back()->strand = std::make_shared<Strand>(pool);
  }
  std::vector<std::thread> producers;
  for (int p = 0; p < kProducers; ++p)
    producers.emplace_back([&, p] {
      for (int i = 0; i < kTasks; ++i)
        for (auto& s : sessions) {
          Sessionish* x = s.get();
          auto task = [x, p, i] {
            if (x->inside.fetch_add(1) != 0) x->overlaps++;
            // Only this strand's tasks touch last_of_producer: no lock, which ThreadSanitizer checks.
            if (x->last_of_producer[p] != i - 1) x->out_of_order++;
            x->last_of_producer[p] = i;
            x->ran++;
            x->inside.fetch_sub(1);
          };
          if (i % 2)
            x->strand->Post(task);
          else
            x->strand->Dispatch(task);
        }
    });
  for (auto& t : producers) t.join();
  ASSERT_TRUE(Eventually([&] {
    for (auto& s : sessions)
      if (s->ran.load() != kProducers * kTasks || s->strand->busy()) return false;
    return true;
  }));
  for (auto& s : sessions) {
    EXPECT_EQ(s->overlaps.load(), 0);
    EXPECT_EQ(s->out_of_order.load(), 0);
  }
}

TEST(Strand, AHeldStrandRunsNothingUntilItsCompletionWhichRunsFirst) {
  WorkerPool pool(2, "test-strand");
  auto strand = std::make_shared<Strand>(pool);
  std::mutex mutex;
  std::vector<std::string> order;
  auto note = [&](std::string what) {
    std::lock_guard<std::mutex> lock(mutex);
    order.push_back(std::move(what));
  };
  std::promise<void> held;
  strand->Post([&] {
    note("packet 1 prepared");
    strand->Hold();  // its commit is under way
    held.set_value();
  });
  held.get_future().wait();
  strand->Post([&] { note("packet 2"); });
  strand->Post([&] { note("packet 3"); });
  std::this_thread::sleep_for(100ms);
  EXPECT_TRUE(strand->busy());
  {
    std::lock_guard<std::mutex> lock(mutex);
    EXPECT_EQ(order.size(), 1u) << "nothing runs while the strand is held";
  }
  strand->Resume([&] { note("packet 1 committed"); });  // from the writer's thread, as the storage calls back
  ASSERT_TRUE(Eventually([&] { return !strand->busy(); }));
  const std::vector<std::string> expected = {"packet 1 prepared", "packet 1 committed", "packet 2",
                                             "packet 3"};
  EXPECT_EQ(order, expected);

  // A completion that comes before the holding task has returned (a commit faster than the task's end) runs
  // right after it, not beside it.
  std::atomic<int> inside{0}, overlaps{0};
  std::promise<void> second;
  strand->Post([&] {
    inside++;
    strand->Hold();
    std::thread([&] {
      strand->Resume([&] {
        if (inside.fetch_add(1) != 0) overlaps++;
        inside--;
      });
    }).join();
    std::this_thread::sleep_for(50ms);
    inside--;
    second.set_value();
  });
  second.get_future().wait();
  ASSERT_TRUE(Eventually([&] { return !strand->busy(); }));
  EXPECT_EQ(overlaps.load(), 0);
}

TEST(Strand, DispatchRunsOnTheCallersThreadOnlyWhenTheStrandIsIdle) {
  WorkerPool pool(1, "test-strand");
  auto strand = std::make_shared<Strand>(pool);
  std::thread::id ran_on;
  strand->Dispatch([&] { ran_on = std::this_thread::get_id(); });
  EXPECT_EQ(ran_on, std::this_thread::get_id()) << "idle: no hand-off";
  // Busy (a task on the pool): the dispatched task waits its turn on the pool.
  std::promise<void> release;
  std::shared_future<void> released = release.get_future().share();
  strand->Post([released] { released.wait(); });
  std::promise<std::thread::id> later;
  strand->Dispatch([&] { later.set_value(std::this_thread::get_id()); });
  release.set_value();
  EXPECT_NE(later.get_future().get(), std::this_thread::get_id());
}

struct Write {
  int n = 0;
};

TEST(WriteQueue, IsBoundedInWritesAndBytesAndSaysOverloadedWithARetryHint) {
  WriteQueue<Write> queue(3, 1000);
  for (int n = 0; n < 3; ++n) {
    auto w = std::make_unique<Write>(Write{n});
    ASSERT_TRUE(queue.Push(w, 100).ok());
    EXPECT_EQ(w, nullptr) << "taken";
  }
  auto fourth = std::make_unique<Write>(Write{3});
  const Status full = queue.Push(fourth, 100);
  EXPECT_EQ(full.code(), StatusCode::kUnavailable);
  EXPECT_EQ(full.reason(), reason::kOverloaded);
  EXPECT_DOUBLE_EQ(full.retry_after_s(), 1.0);
  EXPECT_NE(full.message().find("3 writes waiting"), std::string::npos) << full.message();
  ASSERT_NE(fourth, nullptr) << "a refused write stays with its caller";
  // Taken in order, at most max_items and max_bytes a batch (but always one).
  auto batch = queue.Take(2, 10'000);
  ASSERT_EQ(batch.size(), 2u);
  EXPECT_EQ(batch[0]->n, 0);
  EXPECT_EQ(batch[1]->n, 1);
  // Bytes: one of 950 does not fit beside the 100 waiting.
  auto big = std::make_unique<Write>(Write{9});
  EXPECT_EQ(queue.Push(big, 950).code(), StatusCode::kUnavailable);
  ASSERT_TRUE(queue.Push(fourth, 100).ok());
  batch = queue.Take(10, 50);  // over the bytes: still one write
  ASSERT_EQ(batch.size(), 1u);
  EXPECT_EQ(batch[0]->n, 2);
  batch = queue.Take(10, 10'000);
  ASSERT_EQ(batch.size(), 1u);
  EXPECT_EQ(batch[0]->n, 3);
  EXPECT_TRUE(queue.Take(10, 10'000).empty());
}

TEST(WriteQueue, AGatheringWriterTakesItsBatchAsSoonAsItIsFullAndStopDrains) {
  WriteQueue<Write> queue(1000, 1 << 20);
  auto first = std::make_unique<Write>(Write{0});
  ASSERT_TRUE(queue.Push(first, 1).ok());
  // The writer gathers for up to 30 s or 8 writes: the 8th write, pushed from another thread, ends the wait.
  std::thread stations([&] {
    for (int n = 1; n < 8; ++n) {
      auto w = std::make_unique<Write>(Write{n});
      ASSERT_TRUE(queue.Push(w, 1).ok());
    }
  });
  const auto started = std::chrono::steady_clock::now();
  auto batch = queue.Take(100, 1 << 20, 30s, 8);
  stations.join();
  EXPECT_LT(std::chrono::steady_clock::now() - started, 20s) << "woken by the full batch, not by the window";
  ASSERT_EQ(batch.size(), 8u);
  for (int n = 0; n < 8; ++n) EXPECT_EQ(batch[n]->n, n);
  // A writer asleep is woken by a write; after Stop, pushes are refused and what waits is still taken.
  std::thread late([&] {
    std::this_thread::sleep_for(50ms);
    auto w = std::make_unique<Write>(Write{8});
    ASSERT_TRUE(queue.Push(w, 1).ok());
  });
  EXPECT_TRUE(queue.WaitForWrites(30s));
  late.join();
  queue.Stop();
  auto refused = std::make_unique<Write>(Write{9});
  EXPECT_EQ(queue.Push(refused, 1).code(), StatusCode::kUnavailable);
  batch = queue.Take(100, 1 << 20, 30s, 50);  // stopping: no gathering
  ASSERT_EQ(batch.size(), 1u);
  EXPECT_EQ(batch[0]->n, 8);
  EXPECT_FALSE(queue.WaitForWrites(30s));
}

// A session's place among the open ones is a value (issue 24, item 7): it counts while it lives, gives itself
// back once, moves without counting twice, and one that outlives its OpenPlaces (a session still referenced
// at shutdown) gives itself back to the counts and no longer touches the metric.
TEST(OpenPlaces, APlaceCountsWhileItLivesAndGivesItselfBackOnce) {
  std::atomic<int64_t> gauge{0};
  OpenPlaces::Place survivor;
  {
    OpenPlaces places(2, 1, /*per_caller=*/true, 3600.0, &gauge);
    auto a = places.Take("token-a");
    ASSERT_TRUE(a.ok());
    EXPECT_EQ(places.Take("token-a").status().code(), StatusCode::kResourceExhausted) << "one per caller";
    auto b = places.Take("token-b");
    ASSERT_TRUE(b.ok());
    EXPECT_EQ(gauge.load(), 2);
    const Status full = places.Take("token-c").status();
    EXPECT_EQ(full.code(), StatusCode::kResourceExhausted);
    EXPECT_EQ(full.reason(), reason::kOverloaded);
    EXPECT_NE(full.message().find("limits.max_open_sessions"), std::string::npos) << full.message();
    OpenPlaces::Place moved = std::move(a).value();
    OpenPlaces::Place again = std::move(moved);  // moved twice: still one place
    EXPECT_EQ(places.open(), 2);
    again.Reset();
    again.Reset();  // given back once
    EXPECT_EQ(places.open(), 1);
    EXPECT_EQ(places.open_of("token-a"), 0);
    EXPECT_EQ(gauge.load(), 1);
    survivor = std::move(b).value();
    EXPECT_EQ(places.open_of("token-b"), 1);
    OpenPlaces::Place anyway = places.TakeAnyway("token-b");  // at start, over the caller's limit
    EXPECT_EQ(places.open_of("token-b"), 2);
  }
  EXPECT_EQ(gauge.load(), 1) << "the place taken at start went back while its OpenPlaces lived";
  gauge = 7;
  survivor.Reset();  // after its OpenPlaces: to the counts, not to the metric
  EXPECT_EQ(gauge.load(), 7);
  EXPECT_FALSE(survivor);
}

}  // namespace
}  // namespace astrocal::server
