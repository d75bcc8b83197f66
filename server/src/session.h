// One session in memory (issue 24; docs/DESIGN.md "Threads and locks"): what only its strand touches, and its
// published progress, which any thread reads without waiting for the strand.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/v1/calibration.pb.h"
#include "open_places.h"
#include "session_job.h"
#include "storage.h"
#include "strand.h"

namespace astrocal::server {

template <typename T>
using Reply = std::function<void(Result<T>)>;

// The latest progress of a session, immutable once published, with its version (1, 2, …): readers take the
// pointer and never see it change under them.
// A progress to publish, made by `fill`: immutable once made, the whole message on one arena, so that it is
// one allocation where a message of its own is ≈ 25 (strings, estimates, the plan); a packet's
// acknowledgement makes one (docs/PERFORMANCE.md, issue 24).
std::shared_ptr<const v1::Progress> MakeSharedProgress(const std::function<void(v1::Progress*)>& fill);

struct PublishedProgress {
  std::shared_ptr<const v1::Progress> progress;
  uint64_t version = 0;
};

class Session {
 public:
  using Clock = std::chrono::steady_clock;
  // A watcher's listener: called with every new progress published, on the publishing thread and outside the
  // session's locks (so it must not block: a gRPC StartWrite, a flag), and with `last` when the watch ends
  // (the session ended, or the server stops). A listener removed may still be called once, by a publication
  // already under way: it keeps what it needs alive itself.
  using Listener = std::function<void(const PublishedProgress&, bool last)>;

  Session(std::string id, std::string owner, std::string created_utc, int64_t position, WorkerPool& workers)
      : id_(std::move(id)),
        owner_(std::move(owner)),
        created_utc_(std::move(created_utc)),
        position_(position),
        strand_(std::make_shared<Strand>(workers)) {}

  // Constant once the session is known.
  const std::string& id() const { return id_; }
  const std::string& owner() const { return owner_; }  // the token that opened it (audit.opened_by.token)
  const std::string& created_utc() const { return created_utc_; }
  int64_t position() const { return position_; }
  Strand& strand() { return *strand_; }

  // --- the strand's alone -------------------------------------------------------------------------------
  // The one writer of the session's state (issue 24, item 7): record.state and its reason, and the session's
  // place among the open ones, which it holds exactly while it is OPEN and held here (`place`: the one an
  // OPEN session held here takes; it is given back when the session leaves OPEN or this server lets it go).
  // The other writes of `record` copy another server's stored record of a session not held here.
  void Become(const std::string& state, const std::string& reason, OpenPlaces::Place place = {});
  bool has_place() const { return static_cast<bool>(place_); }
  SessionRecord record;
  v1::Audit audit;  // record.audit, parsed
  DeviceDescription device;
  std::unique_ptr<SessionJob> job;             // while OPEN and held here
  v1::Progress summary;                        // counts and condition once the job has left memory
  std::optional<LiveEstimate> final_estimate;  // CALIBRATED: the stored calibration's
  Clock::time_point last_activity;             // the last packet, or the open
  // last_activity as the background reads it, and whether it has asked the strand to abandon the session.
  std::atomic<int64_t> last_activity_ns{0};
  std::atomic<bool> abandon_asked{false};
  // When its last packet was acknowledged, by the wall clock (Progress.last_packet_utc; 0: none yet).
  std::atomic<int64_t> last_packet_unix_s{0};
  // Whether the background has asked the strand to publish it as STALLED (SPEC §17) since its last packet.
  std::atomic<bool> stalled_asked{false};
  Clock::time_point next_abandon_try;  // after a failed attempt to store ABANDONED
  bool condition_reported = false;
  // The estimates so far, oldest first: one per refresh that reached a new epoch or increment, the stored
  // calibration's last (SPEC §17; GetSessionHistory). At most kHistoryKept: beyond, every other one of them
  // is dropped (the curve keeps its shape). history_note says what is missing when the earlier ones were not
  // kept (the job made again from stored packets by a restart).
  // Written by the strand, read by any thread (GetSessionHistory never waits for the strand) under
  // history_mutex, a leaf. A point with its condition and plan is ≈ 1.4 kB of JSON: 512 of them keep a stored
  // document under 1 MB (gRPC's default message limit is 4 MB) and a chart's curve whole.
  static constexpr size_t kHistoryKept = 512;
  mutable std::mutex history_mutex;
  std::vector<v1::Estimate> history;  // SessionJob::HistoryPoint: with the condition and the plan
  std::string history_note;
  void RecordEstimate(v1::Estimate estimate);
  bool summary_tried = false;  // EnsureSummary ran (once is enough, whatever came of it)
  // This server holds the session (always, unless the storage is shared with other servers: then only once it
  // has created or claimed it, and until another server takes it over). Held and OPEN: it has its job.
  bool held = true;
  // The final solve running (FinishSession), and the finishes that wait for it (joined): under finish_mutex.
  std::mutex finish_mutex;
  std::atomic<bool> finishing{false};
  std::vector<Reply<v1::Calibration>> finish_waiters;
  // The live estimate (SPEC §7, §13, §16): one refresh running at a time, and one due when data came
  // meanwhile.
  bool refreshing = false;
  bool refresh_due = false;

  // --- published: any thread ------------------------------------------------------------------------------
  // Publishes `p` as the session's progress (from the strand), wakes its waiters and calls its listeners.
  void Publish(std::shared_ptr<const v1::Progress> p, bool last = false);
  PublishedProgress published() const;
  // Whether it is OPEN and held here, as last published (for the registry's eviction and the background).
  bool open_here() const { return open_here_.load(); }
  void set_open_here(bool v) { open_here_ = v; }
  // Until the published version passes *seen or the timeout; true when it did (*seen and *out updated).
  bool WaitNewer(uint64_t* seen, std::chrono::milliseconds timeout, PublishedProgress* out,
                 const std::function<bool()>& stop);
  int AddListener(Listener listener);
  void RemoveListener(int token);
  // Wakes every waiter and ends every listener (the server stops).
  void EndWatches();

 private:
  const std::string id_, owner_, created_utc_;
  const int64_t position_;
  std::shared_ptr<Strand> strand_;
  OpenPlaces::Place place_;
  std::atomic<bool> open_here_{false};
  mutable std::mutex published_mutex_;  // leaf but for the listeners' lock below
  std::condition_variable changed_;
  PublishedProgress published_;
  std::mutex listeners_mutex_;  // taken without published_mutex_ held
  std::map<int, Listener> listeners_;
  int next_listener_ = 1;
};

}  // namespace astrocal::server
