// A session's calibration job while it is OPEN (README "The service"): the core's IncrementalCalibration fed
// one packet at a time, the digest of every packet it has taken (exactly once, content included), and the
// live estimate. A packet is applied to a copy (WithPacket), so a refused packet changes nothing.
#pragma once

#include <array>
#include <cstdint>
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

  // The packet checked against the limits and the session so far, applied to a copy of this job: the copy,
  // or why the packet is refused (INVALID_ARGUMENT or RESOURCE_EXHAUSTED, naming the field and the index).
  Result<std::unique_ptr<SessionJob>> WithPacket(const v1::IngestRequest& packet, const PacketDigest& digest,
                                                 const Limits& limits) const;

  // A packet read back from storage (a restart, a reopened session): applied in place, without the limits of
  // today (they may have been lowered since it was acknowledged).
  Status ApplyStored(const v1::IngestRequest& packet, const PacketDigest& digest);

  // The paper's Gauss–Newton (SPEC §7.2–§7.3), warm-started from the last estimate, with its §13 total; a
  // display, never stored. Does nothing while the condition fails. With a stand in the header, the plan of
  // the next hold (SPEC §16) is made again after every new epoch.
  void RefreshEstimate(const std::string& now_utc);
  const std::optional<HoldPlan>& plan() const { return plan_; }
  // imu_type: earlier units of the same IMU type for the model check to pool (SPEC §15), none: alone.
  Result<Calibration> Solve(std::optional<ImuTypeEvidence> imu_type = std::nullopt) const {
    EstimatorOptions o = calibration_.options().estimator;
    o.model_check.imu_type_evidence = std::move(imu_type);
    return calibration_.Solve(o);
  }

  const IncrementalCalibration& calibration() const { return calibration_; }
  const std::optional<LiveEstimate>& estimate() const { return estimate_; }
  // Whether packets came since the last refresh.
  bool estimate_stale() const { return estimate_stale_; }
  int64_t packets() const { return static_cast<int64_t>(digests_.size()); }
  const PacketDigest& digest(int64_t sequence) const {
    return digests_.at(static_cast<size_t>(sequence - 1));
  }
  std::optional<int64_t> last_epoch_n() const { return last_epoch_n_; }
  std::optional<int64_t> last_sample_k() const { return calibration_.last_sample_index(); }
  // Counts, condition, why increments were rejected, the estimate.
  void FillProgress(v1::Progress* progress) const;

 private:
  explicit SessionJob(IncrementalCalibration calibration) : calibration_(std::move(calibration)) {}
  Status Apply(const v1::IngestRequest& packet);

  IncrementalCalibration calibration_;
  std::vector<PacketDigest> digests_;
  std::optional<LiveEstimate> estimate_;
  bool estimate_stale_ = false;
  void RefreshPlan();
  Vector3d target_sigma_rad_ = Vector3d::Zero();
  std::optional<HoldPlan> plan_;
  void RefreshLiveEstimate(const std::string& now_utc);
  std::string plan_unavailable_;  // why there is no plan, when the header has a stand
  int64_t plan_epoch_n_ = 0;      // the last epoch the plan was made after
  // What the plan was made from: the last epoch and the increments then (the increment into the last epoch
  // comes with the samples after it, often in a later packet).
  std::optional<std::pair<int64_t, size_t>> plan_made_from_;
  Matrix3d plan_C_ = Matrix3d::Identity();  // the linearisation point: the last estimate, else hand-eye
  std::optional<int64_t> last_epoch_n_;     // of every epoch taken, dropped ones too
};

}  // namespace astrocal::server
