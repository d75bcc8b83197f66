#include "simulated_file.h"

#include <nlohmann/json.hpp>

#include "astrocal/core/so3.h"
#include "astrocal/format/calibration_json.h"

namespace astrocal::cli {

namespace {
using json = nlohmann::ordered_json;
json Vec(const Vector3d& v) {
  return json::array({v.x(), v.y(), v.z()});
}
json Mat(const Matrix3d& m) {
  return json::array({Vec(m.row(0)), Vec(m.row(1)), Vec(m.row(2))});
}
}  // namespace

format::SessionFile ToSessionFile(const sim::SimulatedSession& s, const sim::SimulationOptions& o) {
  format::SessionFile f;
  f.device = s.device;
  f.epochs = s.epochs;
  f.imu = s.imu;
  const sim::SimulationTruth& t = s.truth;
  json alpha = json::array();
  for (const Vector3d& a : t.alpha_true_rad) alpha.push_back(Vec(a * so3::kRadToDeg));
  json epochs = json::array();
  for (const sim::EpochTruth& e : t.epochs)
    epochs.push_back(
        {{"n", e.n}, {"t_s", e.t_s}, {"C_vf_gcrs", Mat(e.C_vf_to_gcrs)}, {"nstars", e.star_count}});
  const json record = {{"type", "truth"},
                       {"scenario", sim::ScenarioName(o.scenario)},
                       {"seed", o.seed},
                       {"beta_deg", Vec(t.beta_rad * so3::kRadToDeg)},
                       {"C_vf_mf", Mat(t.C_vf_to_mf)},
                       {"alpha_true_deg", alpha},
                       {"MG", Mat(t.M_G)},
                       {"db", Vec(t.db_rad)},
                       {"turn_times", t.turn_times_s},
                       {"epochs", epochs}};
  f.truth = format::SessionTruth{t.beta_rad, t.C_vf_to_mf, record.dump()};
  return f;
}

const sim::SkyIndex& BuiltInSky() {
  static const sim::SkyIndex sky = [] {
    auto stars = sim::ParseCatalogCsv(sim::EmbeddedHipparcosCsv());
    return sim::SkyIndex(stars.ok() ? std::move(stars).value() : std::vector<sim::CatalogStar>{});
  }();
  return sky;
}

}  // namespace astrocal::cli
