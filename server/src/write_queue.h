// The waiting writes of a storage's group commit (issue 24, item 6; docs/DESIGN.md "Threads and locks"):
// bounded in count and in bytes, so that a node that cannot keep up says so at once (UNAVAILABLE, reason
// OVERLOADED, with a retry hint) instead of letting stations wait without bound; taken by the storage's
// writer thread(s) a batch at a time. A writer is woken only when it sleeps, or when the writes it gathers
// fill a batch: not once per write.
#pragma once

#include <fmt/format.h>

#include <chrono>
#include <condition_variable>
#include <deque>
#include <memory>
#include <mutex>

#include "astrocal/core/status.h"
#include "reasons.h"

namespace astrocal::server {

template <class Item>
class WriteQueue {
 public:
  using Batch = std::deque<std::unique_ptr<Item>>;
  WriteQueue(size_t max_items, int64_t max_bytes) : max_items_(max_items), max_bytes_(max_bytes) {}

  // Queues the item (of `bytes` payload), or leaves it with the caller and says why not.
  Status Push(std::unique_ptr<Item>& item, int64_t bytes) {
    std::unique_lock<std::mutex> lock(mutex_);
    if (stopping_) return Status(StatusCode::kUnavailable, "the storage is shutting down");
    if (items_.size() >= max_items_ || bytes_ + bytes > max_bytes_)
      return Status(StatusCode::kUnavailable,
                    fmt::format("the database's writer has {} writes waiting, more than it keeps "
                                "(astrocal-server cannot keep up): not stored; send it again in a moment",
                                items_.size()))
          .WithReason(reason::kOverloaded, 1.0);
    bytes_ += bytes;
    items_.push_back({std::move(item), bytes});
    const bool wake = sleepers_ > 0 || (gatherers_ > 0 && items_.size() == gather_items_);
    lock.unlock();
    if (wake) cv_.notify_one();
    return Status::Ok();
  }

  // Waits up to `idle` for a write: false when none came (nothing to take), or when stopping with none left.
  bool WaitForWrites(std::chrono::steady_clock::duration idle) {
    std::unique_lock<std::mutex> lock(mutex_);
    ++sleepers_;
    cv_.wait_for(lock, idle, [&] { return stopping_ || !items_.empty(); });
    --sleepers_;
    return !items_.empty();
  }

  // Up to `max_items` writes and `max_bytes` of payload (at least one write when there is one). With a
  // gather window, the writer first waits up to it for `gather_items` writes (a commit then serves many).
  Batch Take(size_t max_items, int64_t max_bytes,
             std::chrono::steady_clock::duration gather = std::chrono::steady_clock::duration::zero(),
             size_t gather_items = 0) {
    std::unique_lock<std::mutex> lock(mutex_);
    if (gather > gather.zero() && items_.size() < gather_items && !stopping_) {
      ++gatherers_;
      gather_items_ = gather_items;
      cv_.wait_for(lock, gather, [&] { return stopping_ || items_.size() >= gather_items; });
      --gatherers_;
    }
    Batch batch;
    int64_t bytes = 0;
    while (!items_.empty() && batch.size() < max_items &&
           (batch.empty() || bytes + items_.front().bytes <= max_bytes)) {
      bytes += items_.front().bytes;
      batch.push_back(std::move(items_.front().item));
      items_.pop_front();
    }
    bytes_ -= bytes;
    return batch;
  }

  // Later pushes are refused; the writers take what is queued, then WaitForWrites says false.
  void Stop() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stopping_ = true;
    }
    cv_.notify_all();
  }
  bool stopping() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return stopping_;
  }

 private:
  struct Entry {
    std::unique_ptr<Item> item;
    int64_t bytes;
  };
  const size_t max_items_;
  const int64_t max_bytes_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<Entry> items_;
  int64_t bytes_ = 0;
  int sleepers_ = 0, gatherers_ = 0;  // writers waiting for a write / gathering a batch
  size_t gather_items_ = 0;
  bool stopping_ = false;
};

}  // namespace astrocal::server
