#include "strand.h"

#include <pthread.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

namespace astrocal::server {

WorkerPool::WorkerPool(int threads, const std::string& name, int nice) {
  for (int i = 0; i < std::max(1, threads); ++i) {
    threads_.emplace_back([this, nice] {
      if (nice != 0) (void)setpriority(PRIO_PROCESS, static_cast<id_t>(syscall(SYS_gettid)), nice);
      Run();
    });
    const std::string thread_name = (name + "-" + std::to_string(i)).substr(0, 15);
    pthread_setname_np(threads_.back().native_handle(), thread_name.c_str());
  }
}

WorkerPool::~WorkerPool() {
  Stop();
}

void WorkerPool::Post(std::function<void()> task) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (stopping_) return;
    queue_.push_back(std::move(task));
  }
  cv_.notify_one();
}

void WorkerPool::Stop() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
  }
  cv_.notify_all();
  for (std::thread& t : threads_)
    if (t.joinable() && t.get_id() != std::this_thread::get_id()) t.join();
}

size_t WorkerPool::queued() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return queue_.size();
}

void WorkerPool::Run() {
  std::unique_lock<std::mutex> lock(mutex_);
  for (;;) {
    cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
    if (queue_.empty()) return;  // stopping, nothing left
    std::function<void()> task = std::move(queue_.front());
    queue_.pop_front();
    lock.unlock();
    task();
    lock.lock();
  }
}

void Strand::Post(std::function<void()> task) {
  std::lock_guard<std::mutex> lock(mutex_);
  tasks_.push_back(std::move(task));
  Schedule();
}

void Strand::Dispatch(std::function<void()> task) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (running_ || held_ || !tasks_.empty()) {
      tasks_.push_back(std::move(task));
      Schedule();
      return;
    }
    running_ = true;  // this thread's turn
  }
  task();
  std::lock_guard<std::mutex> lock(mutex_);
  running_ = false;
  Schedule();
}

void Strand::Hold() {
  std::lock_guard<std::mutex> lock(mutex_);
  held_ = true;
}

void Strand::Resume(std::function<void()> continuation) {
  std::lock_guard<std::mutex> lock(mutex_);
  held_ = false;
  tasks_.push_front(std::move(continuation));
  Schedule();
}

bool Strand::busy() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return running_ || held_ || !tasks_.empty();
}

void Strand::Schedule() {
  if (running_ || held_ || tasks_.empty()) return;
  running_ = true;
  pool_.Post([self = shared_from_this()] { self->Turn(); });
}

void Strand::Turn() {
  // A few tasks a turn, then the pool's other strands get theirs (a busy session does not starve the rest).
  constexpr int kTasksPerTurn = 16;
  std::unique_lock<std::mutex> lock(mutex_);
  for (int n = 0; n < kTasksPerTurn && !held_ && !tasks_.empty(); ++n) {
    std::function<void()> task = std::move(tasks_.front());
    tasks_.pop_front();
    lock.unlock();
    task();
    lock.lock();
  }
  running_ = false;
  Schedule();
}

}  // namespace astrocal::server
