#include "model_sessions.h"

#include <fmt/format.h>

#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/packets.h"
#include "synthetic_session.h"

namespace astrocal::testing {

ScriptedSession MakeScriptedSession(const std::string& serial, const std::string& key, bool two_axis,
                                    unsigned seed, int samples_per_packet, double duration_s) {
  SyntheticOptions o;
  o.seed = seed;
  o.duration_s = duration_s;
  o.period_s = 0.01;
  o.star_sigma_rad = 2.0 / 206264.806;
  o.gyro_white_rad = 1e-7;
  o.beta_rad = Vector3d(0.3 + 0.01 * seed, -0.2, 0.4);
  const double q = duration_s / 10.0;
  if (two_axis)
    o.turns = {{1 * q, 0.5 * q, Vector3d::UnitZ(), 0.25},
               {3 * q, 0.5 * q, Vector3d::UnitX(), 0.20},
               {5 * q, 0.5 * q, Vector3d::UnitY(), 0.22},
               {7 * q, 0.5 * q, Vector3d::UnitZ(), -0.25}};
  else
    o.turns = {{1 * q, 0.5 * q, Vector3d::UnitZ(), 0.25},
               {3 * q, 0.5 * q, Vector3d::UnitZ(), 0.20},
               {5 * q, 0.5 * q, Vector3d::UnitZ(), -0.22},
               {7 * q, 0.5 * q, Vector3d::UnitZ(), 0.25}};
  SyntheticSession made = SyntheticStation(o).Generate();
  made.file.device.serial = serial;
  ScriptedSession s;
  s.serial = serial;
  s.key = key;
  s.two_axis = two_axis;
  s.device = made.file.device;
  s.header = adapter::ToProto(s.device);
  s.packets = adapter::BuildPackets(made.file.device, made.file.epochs, made.file.imu, samples_per_packet);
  return s;
}

Status FeedPacket(const v1::IngestRequest& p, IncrementalCalibration& job) {
  for (int i = 0; i < p.epochs_size(); ++i) {
    auto epoch = adapter::FromProto(p.epochs(i), job.device(), fmt::format("epochs[{}]", i));
    if (!epoch.ok()) return epoch.status();
    if (Status st = job.AddEpoch(*epoch); !st.ok()) return st;
  }
  if (p.imu().rho_rad_size() > 0) {
    auto block = adapter::FromProto(p.imu());
    if (!block.ok()) return block.status();
    if (Status st = job.AddImu(block->first_k, block->rho_rad); !st.ok()) return st;
  }
  return Status::Ok();
}

const PrefixResult& Oracle::At(const std::vector<ScriptedSession>& sessions, size_t index, int64_t prefix) {
  auto& slot = cache_[{index, prefix}];
  if (slot) return *slot;
  slot = std::make_unique<PrefixResult>();
  const ScriptedSession& s = sessions.at(index);
  auto job = IncrementalCalibration::Create(s.device);
  if (!job.ok()) {
    slot->solve_status = job.status();
    return *slot;
  }
  for (int64_t i = 0; i < prefix && i < static_cast<int64_t>(s.packets.size()); ++i)
    if (Status st = FeedPacket(s.packets[static_cast<size_t>(i)], *job); !st.ok()) {
      slot->solve_status = st;
      return *slot;
    }
  slot->epochs = static_cast<int64_t>(job->epochs().size());
  slot->samples = job->samples_integrated();
  slot->increments_used = static_cast<int>(job->increments().size());
  slot->condition_holds = job->condition().holds;
  auto cal = job->Solve();
  if (cal.ok())
    slot->calibration = std::move(cal).value();
  else
    slot->solve_status = cal.status();
  return *slot;
}

std::string BitsDiffer(const nlohmann::json& doc, const Calibration& truth) {
  if (!doc.is_object()) return "the document is not a JSON object";
  std::string out;
  for (size_t i = 0; i < 3; ++i)
    if (doc["beta_rad"][i].get<double>() != truth.estimate.beta_rad[static_cast<int>(i)])
      out += fmt::format("beta_rad[{}] {:.17g} ≠ {:.17g}; ", i, doc["beta_rad"][i].get<double>(),
                         truth.estimate.beta_rad[static_cast<int>(i)]);
  for (size_t r = 0; r < 3; ++r)
    for (size_t k = 0; k < 3; ++k)
      if (doc["P_beta_total_rad2"][r][k].get<double>() !=
          truth.estimate.P_beta_total_rad2(static_cast<int>(r), static_cast<int>(k)))
        out += fmt::format("P_beta_total_rad2[{}][{}] differs; ", r, k);
  return out;
}

}  // namespace astrocal::testing
