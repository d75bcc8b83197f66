// The bytes of request bodies in flight, over REST and gRPC together (limits.max_inflight_body_bytes; issue
// 23, item 2): a request takes its share before its body is read (REST, by its Content-Length, or chunk by
// chunk) or as soon as its message has arrived (gRPC), keeps it while the body is parsed and handled, and
// gives it back when it is answered. A request that would pass the budget is refused at once, with a retry
// hint, so that a burst of large bodies cannot take the machine's memory.
#pragma once

#include <malloc.h>

#include <atomic>
#include <cstdint>
#include <utility>

namespace astrocal::server {

class BodyBudget {
 public:
  static constexpr int64_t kTrimAfterBytes = 1 << 20;  // a body this large is followed by malloc_trim
  // gauge (when given) shows the bytes in use (the metric astrocal_request_body_bytes_in_flight).
  explicit BodyBudget(int64_t limit_bytes, std::atomic<int64_t>* gauge = nullptr)
      : limit_(limit_bytes), gauge_(gauge) {}
  BodyBudget(const BodyBudget&) = delete;
  BodyBudget& operator=(const BodyBudget&) = delete;

  // A share of the budget, given back when it goes out of scope.
  class Share {
   public:
    Share() = default;
    explicit Share(BodyBudget* budget) : budget_(budget) {}
    Share(Share&& other) noexcept : budget_(std::exchange(other.budget_, nullptr)), bytes_(other.bytes_) {}
    Share& operator=(Share&& other) noexcept {
      if (this != &other) {
        Release();
        budget_ = std::exchange(other.budget_, nullptr);
        bytes_ = other.bytes_;
      }
      return *this;
    }
    ~Share() { Release(); }
    // `bytes` more, or false (and nothing taken) when the budget cannot give them.
    bool Grow(int64_t bytes) {
      if (budget_ == nullptr || !budget_->Take(bytes)) return false;
      bytes_ += bytes;
      return true;
    }
    int64_t bytes() const { return bytes_; }

   private:
    void Release() {
      if (budget_ != nullptr && bytes_ > 0) {
        budget_->Publish(budget_->in_use_ -= bytes_);
        // What parsing a large body left in the allocator's arenas goes back to the kernel.
        if (bytes_ >= kTrimAfterBytes) malloc_trim(0);
      }
      bytes_ = 0;
    }
    BodyBudget* budget_ = nullptr;
    int64_t bytes_ = 0;
  };

  // An empty share to grow.
  Share Open() { return Share(this); }
  int64_t limit() const { return limit_; }
  int64_t in_use() const { return in_use_.load(); }

 private:
  bool Take(int64_t bytes) {
    int64_t now = in_use_.load();
    do {
      if (now + bytes > limit_) return false;
    } while (!in_use_.compare_exchange_weak(now, now + bytes));
    Publish(now + bytes);
    return true;
  }
  void Publish(int64_t in_use) {
    if (gauge_) *gauge_ = in_use;
  }
  const int64_t limit_;
  std::atomic<int64_t>* gauge_;
  std::atomic<int64_t> in_use_{0};
};

}  // namespace astrocal::server
