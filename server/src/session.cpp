#include "session.h"

#include <spdlog/spdlog.h>

namespace astrocal::server {

namespace {

// The arena's first block is part of the same allocation; a progress larger than it (many rejection reasons)
// takes more blocks from the arena.
struct ArenaProgress {
  static constexpr size_t kFirstBlockBytes = 6144;
  alignas(16) char first_block[kFirstBlockBytes];
  google::protobuf::Arena arena{FirstBlock(first_block)};
  static google::protobuf::ArenaOptions FirstBlock(char* block) {
    google::protobuf::ArenaOptions o;
    o.initial_block = block;
    o.initial_block_size = kFirstBlockBytes;
    return o;
  }
};

}  // namespace

std::shared_ptr<const v1::Progress> MakeSharedProgress(const std::function<void(v1::Progress*)>& fill) {
  auto holder = std::make_shared<ArenaProgress>();
  v1::Progress* p = google::protobuf::Arena::CreateMessage<v1::Progress>(&holder->arena);
  fill(p);
  // The progress lives as long as its arena.
  return std::shared_ptr<const v1::Progress>(std::move(holder), p);
}

void Session::Become(const std::string& state, const std::string& reason, OpenPlaces::Place place) {
  record.state = state;
  record.state_reason = reason;
  if (state == kStateOpen && held) {
    if (place) place_ = std::move(place);
    if (!place_)  // a bug of the session layer, not of the station: said, and the session goes on
      spdlog::error("session {}: OPEN here without a place among the open sessions (please report)", id_);
  } else {
    place_.Reset();
  }
}

void Session::RecordEstimate(v1::Estimate e) {
  std::lock_guard<std::mutex> lock(history_mutex);
  if (!history.empty() && history.back().epoch_n() == e.epoch_n() &&
      history.back().increments() == e.increments() && history.back().estimator() == e.estimator()) {
    // The same data solved again (the stored calibration after the last live one), or its plan made since.
    history.back() = std::move(e);
    return;
  }
  if (history.size() >= kHistoryKept) {
    size_t kept = 0;
    for (size_t i = 0; i < history.size(); i += 2) history[kept++] = std::move(history[i]);
    history.resize(kept);
  }
  history.push_back(std::move(e));
}

void Session::Publish(std::shared_ptr<const v1::Progress> p, bool last) {
  PublishedProgress now;
  {
    std::lock_guard<std::mutex> lock(published_mutex_);
    published_.progress = std::move(p);
    ++published_.version;
    now = published_;
  }
  changed_.notify_all();
  std::vector<Listener> listeners;
  {
    std::lock_guard<std::mutex> lock(listeners_mutex_);
    for (auto& [token, l] : listeners_) listeners.push_back(l);
    if (last) listeners_.clear();
  }
  for (Listener& l : listeners) l(now, last);
}

PublishedProgress Session::published() const {
  std::lock_guard<std::mutex> lock(published_mutex_);
  return published_;
}

bool Session::WaitNewer(uint64_t* seen, std::chrono::milliseconds timeout, PublishedProgress* out,
                        const std::function<bool()>& stop) {
  std::unique_lock<std::mutex> lock(published_mutex_);
  changed_.wait_for(lock, timeout, [&] { return published_.version > *seen || stop(); });
  if (published_.version <= *seen) return false;
  *seen = published_.version;
  *out = published_;
  return true;
}

int Session::AddListener(Listener listener) {
  std::lock_guard<std::mutex> lock(listeners_mutex_);
  const int token = next_listener_++;
  listeners_[token] = std::move(listener);
  return token;
}

void Session::RemoveListener(int token) {
  std::lock_guard<std::mutex> lock(listeners_mutex_);
  listeners_.erase(token);
}

void Session::EndWatches() {
  {
    std::lock_guard<std::mutex> lock(published_mutex_);  // no waiter misses the wake-up
  }
  changed_.notify_all();
  std::vector<Listener> listeners;
  {
    std::lock_guard<std::mutex> lock(listeners_mutex_);
    for (auto& [token, l] : listeners_) listeners.push_back(std::move(l));
    listeners_.clear();
  }
  const PublishedProgress now = published();
  for (Listener& l : listeners) l(now, true);
}

}  // namespace astrocal::server
