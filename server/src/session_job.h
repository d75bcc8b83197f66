// A session's calibration job while it is OPEN (README "The service"): the core's IncrementalCalibration fed
// one packet at a time, the digests of its latest packets (exactly once, content included), and the live
// estimate. A packet is checked against the job as it is (Prepare: every refusal found, nothing changed),
// stored by the caller, and only then applied in place (Apply): a refused packet changes nothing, and no
// packet copies the job, so a packet costs the same at the end of a session as at its start (issue 24).
#pragma once

#include <array>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "astrocal/core/calibration.h"
#include "astrocal/core/planner.h"
#include "astrocal/v1/calibration.pb.h"
#include "config.h"

namespace astrocal::server {

// The proto's name of a stored state ("OPEN" → v1::OPEN …).
v1::SessionState ToProtoState(const std::string& stored_state);

// SHA-256 of a packet as stored: its serialization without the session id.
using PacketDigest = std::array<unsigned char, 32>;
std::string StoredPayload(const v1::IngestRequest& packet);
PacketDigest DigestOf(const std::string& stored_payload);

// The live estimate while packets come, or the stored calibration's once the session is CALIBRATED.
struct LiveEstimate {
  std::string estimator;
  Vector3d beta_rad = Vector3d::Zero();
  Vector3d sigma_rad = Vector3d::Zero();
  Vector3d sigma_total_rad = Vector3d::Zero();
  int increments = 0;
  int64_t epoch_n = 0;
  std::string computed_utc;
};
void ToProto(const LiveEstimate& estimate, v1::Estimate* out);

class SessionJob {
 public:
  // target_sigma_rad: the planner's (SPEC §16), per angle, 0: none.
  static Result<std::unique_ptr<SessionJob>> Create(const DeviceDescription& device,
                                                    const CalibrationOptions& options,
                                                    const Vector3d& target_sigma_rad = Vector3d::Zero());

  // A packet checked against the limits and the job as it is, not applied yet: its data converted once, the
  // core's checks passed, its epochs' attitudes solved, and where the session's data will end once it is.
  class PreparedPacket {
   public:
    PreparedPacket() = default;
    PreparedPacket(PreparedPacket&&) = default;  // the samples' buffer moves with it: never copied
    PreparedPacket& operator=(PreparedPacket&&) = default;
    PreparedPacket(const PreparedPacket&) = delete;
    PreparedPacket& operator=(const PreparedPacket&) = delete;
    std::optional<int64_t> last_sample_k() const { return last_sample_k_; }
    std::optional<int64_t> last_epoch_n() const { return last_epoch_n_; }

   private:
    friend class SessionJob;
    std::vector<EpochMeasurement> epochs_;
    ImuBlock imu_;  // the core's prepared data point into it: it moves with its buffer
    IncrementalCalibration::Prepared prepared_;
    PacketDigest digest_{};
    std::optional<int64_t> last_sample_k_, last_epoch_n_;
  };
  // INVALID_ARGUMENT or RESOURCE_EXHAUSTED naming the field and the index, or the packet ready to apply.
  Result<PreparedPacket> Prepare(const v1::IngestRequest& packet, const PacketDigest& digest,
                                 const Limits& limits) const;
  // Applies a packet Prepare accepted, once it is stored (it cannot fail); nothing else may change the job in
  // between.
  void Apply(PreparedPacket packet);

  // A packet read back from storage (a restart, a reopened session): prepared without the limits of today
  // (they may have been lowered since it was acknowledged) and applied.
  Status ApplyStored(const v1::IngestRequest& packet, const PacketDigest& digest);

  // The live estimate (issue 24): the configured estimator (`estimator`, batch by default) on every increment
  // so far, as the final solve will compute it (without the earlier units of an IMU type), and the paper's
  // Gauss–Newton beside it (SPEC §7.2–§7.3), warm-started, each with its §13 total; nothing while the
  // condition fails. With a stand in the header, the plan of the next hold (SPEC §16) at the estimate just
  // made. It runs off the session's strand (issue 24): RefreshInputNow copies what it reads (epochs,
  // increments, the plan's state), ComputeRefresh works on the copy anywhere, TakeRefresh puts the result in
  // the job.
  struct RefreshInput;
  struct RefreshResult;
  std::shared_ptr<const RefreshInput> RefreshInputNow(const std::string& now_utc) const;
  // `estimated`, when given, is called with the estimates alone before the planner runs (it takes longer),
  // when a plan is to follow: the estimates can be published a plan earlier.
  static RefreshResult ComputeRefresh(const RefreshInput& input,
                                      const std::function<void(const RefreshResult&)>& estimated = {});
  void TakeRefresh(RefreshResult result);
  // All three at once, here (a replay, tests).
  void RefreshEstimate(const std::string& now_utc);
  // Whether data came that the live estimate or the plan has not seen: a new epoch or increment.
  bool refresh_wanted() const;
  const std::optional<HoldPlan>& plan() const { return plan_; }
  // imu_type: earlier units of the same IMU type for the model check to pool (SPEC §15), none: alone.
  Result<Calibration> Solve(std::optional<ImuTypeEvidence> imu_type = std::nullopt) const {
    EstimatorOptions o = calibration_.options().estimator;
    o.model_check.imu_type_evidence = std::move(imu_type);
    return calibration_.Solve(o);
  }

  const IncrementalCalibration& calibration() const { return calibration_; }
  const std::optional<LiveEstimate>& estimate() const { return estimate_; }
  const std::optional<LiveEstimate>& paper_estimate() const { return paper_estimate_; }
  // Whether packets came since the last refresh.
  bool estimate_stale() const { return estimate_stale_; }
  int64_t packets() const { return packets_; }
  // Unique to this job among every job the server makes: a refresh computed from one job is not taken into
  // another (the session abandoned and opened again while it ran).
  uint64_t generation() const { return generation_; }
  // The digest of an applied packet among the latest kDigestsKept (older ones: none, and the caller compares
  // with the stored packet), so that a session's memory does not grow with its packets.
  static constexpr int64_t kDigestsKept = 1024;
  std::optional<PacketDigest> digest(int64_t sequence) const;
  std::optional<int64_t> last_epoch_n() const { return last_epoch_n_; }
  std::optional<int64_t> last_sample_k() const { return calibration_.last_sample_index(); }
  // Counts, condition, why increments were rejected, the estimate.
  void FillProgress(v1::Progress* progress) const;
  void FillPlan(v1::Plan* plan) const;  // Progress.plan, with a stand
  // A point of the session's history (SPEC §17): `estimate` (the live one when not given) with the condition
  // as it is and, with a stand and `with_plan`, the plan made since.
  v1::Estimate HistoryPoint(const std::optional<LiveEstimate>& estimate = std::nullopt,
                            bool with_plan = true) const;

 private:
  explicit SessionJob(IncrementalCalibration calibration);
  SessionJob(const SessionJob&) = delete;
  SessionJob& operator=(const SessionJob&) = delete;
  Result<PreparedPacket> PrepareData(const v1::IngestRequest& packet, const PacketDigest& digest) const;

  IncrementalCalibration calibration_;
  const uint64_t generation_;
  std::deque<PacketDigest> digests_;  // of packets packets_ − size + 1 … packets_
  int64_t packets_ = 0;
  std::optional<LiveEstimate> estimate_, paper_estimate_;
  std::string estimate_failure_;  // why the configured estimator failed at the last refresh ("": it did not)
  bool estimate_stale_ = false;
  // What the last refresh saw: the epochs (dropped ones too) and the increments then.
  std::pair<size_t, size_t> refreshed_at_{0, 0};
  Vector3d target_sigma_rad_ = Vector3d::Zero();
  std::optional<HoldPlan> plan_;
  std::string plan_unavailable_;  // why there is no plan, when the header has a stand
  int64_t plan_epoch_n_ = 0;      // the last epoch the plan was made after
  // What the plan was made from: the last epoch and the increments then (the increment into the last epoch
  // comes with the samples after it, often in a later packet).
  std::optional<std::pair<int64_t, size_t>> plan_made_from_;
  Matrix3d plan_C_ = Matrix3d::Identity();  // the linearisation point: the last estimate, else hand-eye
  std::optional<int64_t> last_epoch_n_;     // of every epoch taken, dropped ones too
};

struct SessionJob::RefreshInput {
  DeviceDescription device;
  CalibrationOptions options;
  std::vector<EpochAttitude> epochs;
  std::vector<Increment> increments;
  bool condition_holds = false;
  std::pair<size_t, size_t> seen{0, 0};
  std::optional<LiveEstimate> estimate, paper_estimate;  // the warm starts
  std::string now_utc;
  Vector3d target_sigma_rad = Vector3d::Zero();
  std::optional<std::pair<int64_t, size_t>> plan_made_from;
  Matrix3d plan_C = Matrix3d::Identity();
};

struct SessionJob::RefreshResult {
  std::pair<size_t, size_t> seen{0, 0};
  std::optional<LiveEstimate> estimate, paper_estimate;
  std::string estimate_failure;
  bool planned = false;  // the plan below was made (else the job's stays)
  std::optional<HoldPlan> plan;
  std::string plan_unavailable;
  int64_t plan_epoch_n = 0;
  std::optional<std::pair<int64_t, size_t>> plan_made_from;
  Matrix3d plan_C = Matrix3d::Identity();
};

}  // namespace astrocal::server
