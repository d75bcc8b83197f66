// One owner per session (issue 24; docs/DESIGN.md "Threads and locks"): a WorkerPool of a few threads runs
// Strands, each a queue of one session's tasks run one at a time, in the order they were posted. A task that
// waits for something (its packet's commit, its final solve) holds its strand rather than its thread: the
// strand runs nothing more until the completion resumes it with the task that continues, which runs first.
#pragma once

#include <condition_variable>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace astrocal::server {

class WorkerPool {
 public:
  // threads: at least 1; name: for the threads' names (top, gdb); nice: each thread's nice value (Linux
  // schedules threads by their own), 0 for the process's.
  WorkerPool(int threads, const std::string& name, int nice = 0);
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  // Runs the task on one of the threads, in the order posted (FIFO).
  void Post(std::function<void()> task);
  // Runs what was posted, then the threads end; later posts are dropped.
  void Stop();
  // Tasks posted and not yet started.
  size_t queued() const;
  int threads() const { return static_cast<int>(threads_.size()); }

 private:
  void Run();
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> queue_;
  bool stopping_ = false;
  std::vector<std::thread> threads_;
};

class Strand : public std::enable_shared_from_this<Strand> {
 public:
  explicit Strand(WorkerPool& pool) : pool_(pool) {}
  Strand(const Strand&) = delete;
  Strand& operator=(const Strand&) = delete;

  // Runs the task after every task posted before it, never beside another of this strand's.
  void Post(std::function<void()> task);
  // The same, but when the strand is idle the task runs now, on the calling thread (no hand-off to the pool:
  // what a packet arriving on a request thread does). For short tasks only; what it posts or resumes
  // meanwhile runs on the pool after it.
  void Dispatch(std::function<void()> task);
  // Called from within a task of this strand: once the task returns, the strand runs nothing more until
  // Resume.
  void Hold();
  // Ends the hold: the continuation runs first, then the tasks that waited. (It may come before the holding
  // task has returned: it then runs right after it.)
  void Resume(std::function<void()> continuation);
  // Whether a task of this strand is running or due, or it is held (for tests and eviction).
  bool busy() const;

 private:
  void Schedule();  // under mutex_: a turn on the pool unless one is running
  void Turn();
  WorkerPool& pool_;
  mutable std::mutex mutex_;
  std::deque<std::function<void()>> tasks_;
  bool running_ = false;  // a turn is on the pool or running
  bool held_ = false;
};

}  // namespace astrocal::server
