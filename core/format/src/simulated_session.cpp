#include "astrocal/format/simulated_session.h"

#include <nlohmann/json.hpp>

#include "astrocal/core/so3.h"

namespace astrocal::format {

namespace {
// The truth record's [x, y, z] and [[row], [row], [row]].
nlohmann::ordered_json JsonVector(const Vector3d& v) {
  return nlohmann::ordered_json::array({v.x(), v.y(), v.z()});
}
nlohmann::ordered_json JsonMatrix(const Matrix3d& m) {
  return nlohmann::ordered_json::array({JsonVector(m.row(0)), JsonVector(m.row(1)), JsonVector(m.row(2))});
}
}  // namespace

SessionFile ToSessionFile(const sim::SimulatedSession& s, const sim::SimulationOptions& o) {
  using ordered = nlohmann::ordered_json;  // the truth record keeps its keys in order
  SessionFile f;
  f.device = s.device;
  f.epochs = s.epochs;
  f.imu = s.imu;
  const sim::SimulationTruth& t = s.truth;
  ordered alpha = ordered::array();
  for (const Vector3d& a : t.alpha_true_rad) alpha.push_back(JsonVector(a * so3::kRadToDeg));
  ordered epochs = ordered::array();
  for (const sim::EpochTruth& e : t.epochs)
    epochs.push_back(
        {{"n", e.n}, {"t_s", e.t_s}, {"C_vf_gcrs", JsonMatrix(e.C_vf_to_gcrs)}, {"nstars", e.star_count}});
  ordered record = {{"type", "truth"},
                    {"scenario", sim::ScenarioName(o.scenario)},
                    {"seed", o.seed},
                    {"beta_deg", JsonVector(t.beta_rad * so3::kRadToDeg)},
                    {"C_vf_mf", JsonMatrix(t.C_vf_to_mf)},
                    {"alpha_true_deg", alpha},
                    {"MG", JsonMatrix(t.M_G)},
                    {"db", JsonVector(t.db_rad)},
                    {"turn_times", t.turn_times_s},
                    {"epochs", epochs}};
  // Only when the unit's errors differ from the header's σ (SPEC §15), so that other files stay as they were.
  if (const sim::SimulationOptions::ErrorScale& k = o.true_error_scale; !k.IsDeclared())
    record["true_error_scale"] = {{"gyro_misalignment", k.gyro_misalignment},
                                  {"gyro_scale_factor", k.gyro_scale_factor},
                                  {"gyro_bias", k.gyro_bias},
                                  {"camera_alpha", k.camera_alpha},
                                  {"star_noise", k.star_noise},
                                  {"gyro_noise", k.gyro_noise}};
  f.truth = SessionTruth{t.beta_rad, t.C_vf_to_mf, record.dump()};
  return f;
}

}  // namespace astrocal::format
