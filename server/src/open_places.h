// The places among the open sessions: limits.max_open_sessions for the server and, when callers are named by
// tokens, limits.max_open_sessions_per_caller for each of them (issue 23, item 9), so that one token cannot
// take every place for an hour. A place is taken when a session becomes OPEN here (opened, opened again,
// replayed at start, taken over) and given back when it leaves OPEN or this server lets it go: one type keeps
// both counts, so that they cannot drift apart. A place is a value (OpenPlaces::Place) that gives itself back
// when it goes: the session holds it, and only Session::Become (the one writer of a session's state, issue
// 24) takes it in or lets it go, so no count is kept by hand.
#pragma once

#include <fmt/format.h>

#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <utility>

#include "astrocal/core/status.h"
#include "reasons.h"

namespace astrocal::server {

class OpenPlaces {
  // The counts, shared with the places: a place that outlives its OpenPlaces (a session still referenced by a
  // storage callback at shutdown) gives itself back to them, and no longer to the metric.
  struct Counts {
    std::mutex mutex;
    int open = 0;
    std::map<std::string, int> by_owner;
    std::atomic<int64_t>* gauge = nullptr;  // under mutex; null once the OpenPlaces is gone
    void Publish() {
      if (gauge) *gauge = open;
    }
    void Give(const std::string& owner) {
      std::lock_guard<std::mutex> lock(mutex);
      auto it = by_owner.find(owner);
      if (it != by_owner.end() && --it->second <= 0) by_owner.erase(it);
      --open;
      Publish();
    }
  };

 public:
  // One place, given back when destroyed (or moved from and reset). Empty: no place.
  class Place {
   public:
    Place() = default;
    Place(Place&& o) noexcept = default;
    Place& operator=(Place&& o) noexcept {
      if (this != &o) {
        Reset();
        counts_ = std::move(o.counts_);
        owner_ = std::move(o.owner_);
      }
      return *this;
    }
    Place(const Place&) = delete;
    Place& operator=(const Place&) = delete;
    ~Place() { Reset(); }
    explicit operator bool() const { return counts_ != nullptr; }
    void Reset() {
      if (counts_) std::exchange(counts_, nullptr)->Give(owner_);
    }

   private:
    friend class OpenPlaces;
    Place(std::shared_ptr<Counts> counts, std::string owner)
        : counts_(std::move(counts)), owner_(std::move(owner)) {}
    std::shared_ptr<Counts> counts_;
    std::string owner_;
  };

  // per_caller: whether callers are told apart (a tokens file); gauge: the metric that shows the count.
  OpenPlaces(int limit, int per_caller_limit, bool per_caller, double abandon_after_s,
             std::atomic<int64_t>* gauge)
      : limit_(limit),
        per_caller_limit_(per_caller_limit),
        per_caller_(per_caller),
        abandon_after_s_(abandon_after_s),
        counts_(std::make_shared<Counts>()) {
    counts_->gauge = gauge;
  }
  ~OpenPlaces() {
    std::lock_guard<std::mutex> lock(counts_->mutex);
    counts_->gauge = nullptr;
  }
  OpenPlaces(const OpenPlaces&) = delete;
  OpenPlaces& operator=(const OpenPlaces&) = delete;

  // A place for a session of `owner`, or RESOURCE_EXHAUSTED naming the limit that is full.
  Result<Place> Take(const std::string& owner) {
    std::lock_guard<std::mutex> lock(counts_->mutex);
    if (counts_->open >= limit_)
      return Status(
                 StatusCode::kResourceExhausted,
                 fmt::format("{} sessions are open, the limit (limits.max_open_sessions): finish or cancel "
                             "one, or wait until an idle one is abandoned (limits.abandon_after_s = {:g} s)",
                             limit_, abandon_after_s_))
          .WithReason(reason::kOverloaded, 5.0);
    int& mine = counts_->by_owner[owner];
    if (per_caller_ && mine >= per_caller_limit_)
      return Status(StatusCode::kResourceExhausted,
                    fmt::format("token {} has {} sessions open, the limit of one caller "
                                "(limits.max_open_sessions_per_caller): finish or cancel one of them",
                                Quoted(owner), per_caller_limit_))
          .WithReason(reason::kOverloaded, 5.0);
    ++mine;
    ++counts_->open;
    counts_->Publish();
    return Place(counts_, owner);
  }
  // At start: the sessions that were open before, whatever the limits are today.
  Place TakeAnyway(const std::string& owner) {
    std::lock_guard<std::mutex> lock(counts_->mutex);
    ++counts_->by_owner[owner];
    ++counts_->open;
    counts_->Publish();
    return Place(counts_, owner);
  }
  int open() const {
    std::lock_guard<std::mutex> lock(counts_->mutex);
    return counts_->open;
  }
  int open_of(const std::string& owner) const {
    std::lock_guard<std::mutex> lock(counts_->mutex);
    auto it = counts_->by_owner.find(owner);
    return it == counts_->by_owner.end() ? 0 : it->second;
  }

 private:
  const int limit_, per_caller_limit_;
  const bool per_caller_;
  const double abandon_after_s_;
  std::shared_ptr<Counts> counts_;
};

}  // namespace astrocal::server
