#include "report_figures.h"

#include <fmt/format.h>

#include <cmath>

#include "report_svg.h"

namespace astrocal::report {

using nlohmann::json;

const char* const kBundleColours[6] = {"#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"};

namespace {

Axis3 AxisOf(const json& v) {
  return {v[0].get<double>(), v[1].get<double>(), v[2].get<double>()};
}

const json& Member(const json& c, const char* key) {
  static const json empty = json::array();
  return c.is_object() && c.contains(key) && !c[key].is_null() ? c[key] : empty;
}

std::string Figure(const std::string& svg, const std::string& caption) {
  return "<figure>" + svg + "<figcaption>" + caption + "</figcaption></figure>\n";
}

// Fig. 1b: each increment's VF axis joins the bundle it lies nearest (as a line), with that bundle's sign.
std::string Figure1b(const json& c) {
  const json& cond = c["condition"];
  SphereOptions o{.id = "fig1b",
                  .title = "Fig. 1b: the increments' rotation axes in VF, by axis bundle (§6)",
                  .condition_holds = cond["holds"].get<bool>()};
  const json& bundles = Member(cond, "bundles");
  for (size_t b = 0; b < bundles.size(); ++b) {
    const json& bj = bundles[b];
    o.bundles.push_back({AxisOf(bj["axis_vf"]), kBundleColours[b % 6],
                         fmt::format("#{} VF [{:+.3f}, {:+.3f}, {:+.3f}]: {} incr., {:.1f}°", b + 1,
                                     bj["axis_vf"][0].get<double>(), bj["axis_vf"][1].get<double>(),
                                     bj["axis_vf"][2].get<double>(), bj["increments"].get<int>(),
                                     bj["total_angle_deg"].get<double>())});
  }
  const double phi_min_rad = 0.5 * 3.14159265358979323846 / 180.0;
  for (const json& inc : Member(Member(c, "artefacts"), "increments")) {
    Axis3 e = AxisOf(inc["axis_vf"]);
    int best = -1;
    double best_dot = 0.0;
    for (size_t b = 0; b < o.bundles.size(); ++b)
      if (const double d = std::abs(Dot(e, o.bundles[b].axis)); d > best_dot)
        best_dot = d, best = static_cast<int>(b);
    if (inc["phi_avu_rad"].get<double>() < phi_min_rad) best = -1;
    if (best >= 0 && Dot(e, o.bundles[static_cast<size_t>(best)].axis) < 0) e = {-e[0], -e[1], -e[2]};
    o.axes.push_back({e, best});
  }
  if (cond.contains("worst_axis_vf")) o.worst_axis = AxisOf(cond["worst_axis_vf"]);
  return Figure(SpherePlot(o),
                "Two orthographic views of the unit sphere, equal in scale: left from +z<sub>VF</sub> (the "
                "boresight), right from +x<sub>VF</sub>. An axis is a line, so each view shows the end that "
                "faces it (a bundle as a whole; hollow markers lie just beyond the rim). Rings: the bundles' "
                "mean axes. ✕: the worst-determined axis of Σ HₙᵀHₙ (when the condition fails, the missing "
                "one: the rotation about it is not determined); the dashed great circle holds the axes "
                "perpendicular to it, about which a new turn tells most.");
}

}  // namespace

std::string FiguresHtml(const json& c) {
  std::string html = Figure1b(c);
  const json& v = Member(c, "validation");
  // Fig. 2a: φ_avu − φ_imu with ±3σ_Σ about zero, before calibration (needs no β).
  Series diff{"φ_avu − φ_imu", kBundleColours[0], {}, {}, true, {}};
  Series band{"±3σ_Σ about zero", kBundleColours[0], {}, {}, false, {}};
  for (const json& p : Member(v, "before_calibration")) {
    diff.x.push_back(p["t_s"].get<double>() / 60.0);
    diff.y.push_back(p["phi_difference_arcsec"].get<double>());
    band.band.push_back(3.0 * p["sigma_sum_arcsec"].get<double>());
  }
  band.x = diff.x;
  if (!diff.x.empty()) {
    html += Figure(
        Plot({.id = "fig2a",
              .title = fmt::format("Fig. 2a: φ_avu − φ_imu before calibration ({} of {} beyond ±3σ_Σ)",
                                   v.value("increments_beyond_3sigma_before", 0), diff.x.size()),
              .x_label = "time since the first epoch, min",
              .y_label = "φ_avu − φ_imu, arcsec"},
             {band, diff}),
        "Rotation angles are frame-independent, so this needs no β (§9); σ_Σ = √(σ_imu² + σ_avu²). Large "
        "excursions mark suspect increments (time-sync faults, blur).");
  }
  if (!c.contains("beta_deg")) {
    return html + "<p class=\"note\">Fig. 2b and Fig. 3 need β: there is none for this session.</p>\n";
  }
  // Fig. 2b: the final residuals per MF axis, against the increment's number.
  std::vector<Series> residuals = {{"f_x", kBundleColours[0], {}, {}, true, {}},
                                   {"f_y", kBundleColours[1], {}, {}, true, {}},
                                   {"f_z", kBundleColours[2], {}, {}, true, {}}};
  int n = 0;
  for (const json& r : Member(v, "residuals")) {
    ++n;
    for (size_t a = 0; a < 3; ++a) {
      residuals[a].x.push_back(n);
      residuals[a].y.push_back(r["f_arcsec"][a].get<double>());
    }
  }
  html += Figure(Plot({.id = "fig2b",
                       .title = "Fig. 2b: final residuals fₙ per MF axis",
                       .x_label = "increment n (count)",
                       .y_label = "fₙ, arcsec"},
                      residuals),
                 "After calibration the residuals should show no visible bias (§9).");
  // Fig. 3: dead-reckoning differences, one figure per MF axis, with their ±3σ bands about zero.
  const char* axis_names[3] = {"x", "y", "z"};
  for (size_t a = 0; a < 3; ++a) {
    Series dr{fmt::format("θ_diff,{}", axis_names[a]), kBundleColours[a], {}, {}, false, {}};
    Series sigma{"±3σ about zero", kBundleColours[a], {}, {}, false, {}};
    for (const json& p : Member(v, "dead_reckoning")) {
      dr.x.push_back(p["t_s"].get<double>() / 60.0);
      dr.y.push_back(p["theta_difference_arcsec"][a].get<double>());
      sigma.band.push_back(3.0 * p["sigma_arcsec"][a].get<double>());
    }
    sigma.x = dr.x;
    const double inside = Member(v, "dead_reckoning_fraction_inside_3sigma").size() == 3
                              ? v["dead_reckoning_fraction_inside_3sigma"][a].get<double>()
                              : 0.0;
    html +=
        Figure(Plot({.id = fmt::format("fig3{}", axis_names[a]),
                     .title = fmt::format("Fig. 3{}: dead reckoning, MF {} ({:.0f} % inside ±3σ)", "abc"[a],
                                          axis_names[a], 100.0 * inside),
                     .x_label = "time since the first epoch, min",
                     .y_label = fmt::format("θ_diff,{}, arcsec", axis_names[a]),
                     .height = 280},
                    {sigma, dr}),
               a < 2 ? std::string()
                     : "C_MF^GCRS of the first epoch of each chain, carried by the gyros, against the stars' "
                       "(§9); the band is ±3σ of the propagated covariance, about zero.");
  }
  return html;
}

}  // namespace astrocal::report
