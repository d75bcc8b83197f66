#include "report.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace astrocal::cli {

namespace {

using nlohmann::json;

const char* kColours[] = {"#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"};

struct Series {
  std::string name, colour;
  std::vector<double> x, y;
  bool points = true;        // markers, else a line
  std::vector<double> band;  // ± band half-width per point (drawn as a shaded area), optional
};

std::string Escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '<')
      out += "&lt;";
    else if (c == '>')
      out += "&gt;";
    else if (c == '&')
      out += "&amp;";
    else
      out += c;
  }
  return out;
}

// A plot with axes, ticks, labels and a legend; data ranges from the series (and their bands).
std::string Plot(const std::string& id, const std::string& title, const std::string& x_label,
                 const std::string& y_label, const std::vector<Series>& series, bool equal_axes = false) {
  const double W = 720, H = 300, L = 70, R = 150, T = 30, B = 45;
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  for (const Series& s : series)
    for (size_t i = 0; i < s.x.size(); ++i) {
      const double b = s.band.empty() ? 0.0 : s.band[i];
      x0 = std::min(x0, s.x[i]), x1 = std::max(x1, s.x[i]);
      y0 = std::min(y0, s.y[i] - b), y1 = std::max(y1, s.y[i] + b);
    }
  if (x0 > x1) x0 = 0, x1 = 1, y0 = 0, y1 = 1;
  if (x1 - x0 < 1e-12) x0 -= 1, x1 += 1;
  if (y1 - y0 < 1e-12) y0 -= 1, y1 += 1;
  const double pad = 0.05 * (y1 - y0);
  y0 -= pad, y1 += pad;
  if (equal_axes) {
    const double m = std::max({std::abs(x0), std::abs(x1), std::abs(y0), std::abs(y1)});
    x0 = y0 = -m, x1 = y1 = m;
  }
  const auto X = [&](double x) { return L + (x - x0) / (x1 - x0) * (W - L - R); };
  const auto Y = [&](double y) { return H - B - (y - y0) / (y1 - y0) * (H - T - B); };
  std::string svg = fmt::format(
      "<svg id=\"{}\" class=\"figure\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{}\" "
      "viewBox=\"0 0 {} {}\">"
      "<text x=\"{}\" y=\"18\" class=\"title\">{}</text>"
      "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#999\"/>",
      id, W, H, W, H, L, Escape(title), L, T, W - L - R, H - T - B);
  for (int i = 0; i <= 4; ++i) {  // ticks
    const double xv = x0 + (x1 - x0) * i / 4, yv = y0 + (y1 - y0) * i / 4;
    svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"tick\" text-anchor=\"middle\">{:.3g}</text>",
                       X(xv), H - B + 15, xv);
    svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"tick\" text-anchor=\"end\">{:.3g}</text>",
                       L - 5, Y(yv) + 4, yv);
    svg += fmt::format("<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"#eee\"/>", L,
                       W - R, Y(yv), Y(yv));
  }
  if (y0 < 0 && y1 > 0)
    svg += fmt::format("<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"#666\"/>", L,
                       W - R, Y(0), Y(0));
  svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"label\" text-anchor=\"middle\">{}</text>",
                     (L + W - R) / 2, H - 8, Escape(x_label));
  svg += fmt::format(
      "<text x=\"14\" y=\"{:.1f}\" class=\"label\" transform=\"rotate(-90 14 {:.1f})\" "
      "text-anchor=\"middle\">{}</text>",
      (T + H - B) / 2, (T + H - B) / 2, Escape(y_label));
  int legend = 0;
  for (const Series& s : series) {
    if (!s.band.empty()) {  // the band as a polygon: upper edge forward, lower edge back
      std::string pts;
      for (size_t i = 0; i < s.x.size(); ++i)
        pts += fmt::format("{:.1f},{:.1f} ", X(s.x[i]), Y(s.y[i] + s.band[i]));
      for (size_t i = s.x.size(); i-- > 0;)
        pts += fmt::format("{:.1f},{:.1f} ", X(s.x[i]), Y(s.y[i] - s.band[i]));
      svg += fmt::format("<polygon points=\"{}\" fill=\"{}\" fill-opacity=\"0.15\" stroke=\"none\"/>", pts,
                         s.colour);
    }
    if (s.points) {
      for (size_t i = 0; i < s.x.size(); ++i)
        svg += fmt::format("<circle class=\"datum\" cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"3\" fill=\"{}\"/>",
                           X(s.x[i]), Y(s.y[i]), s.colour);
    } else {
      std::string pts;
      for (size_t i = 0; i < s.x.size(); ++i) pts += fmt::format("{:.1f},{:.1f} ", X(s.x[i]), Y(s.y[i]));
      svg += fmt::format(
          "<polyline class=\"datum\" points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"1.5\"/>", pts,
          s.colour);
    }
    svg += fmt::format(
        "<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"10\" height=\"10\" fill=\"{}\"/>"
        "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"tick\">{}</text>",
        W - R + 10, T + 5 + 16 * legend, s.colour, W - R + 25, T + 14 + 16 * legend, Escape(s.name));
    ++legend;
  }
  return svg + "</svg>\n";
}

double Dot(const json& a, const json& b) {
  return a[0].get<double>() * b[0].get<double>() + a[1].get<double>() * b[1].get<double>() +
         a[2].get<double>() * b[2].get<double>();
}

std::string Matrix(const json& m, double scale, const char* fmt_spec) {
  std::string out = "<table class=\"m\">";
  for (const auto& row : m) {
    out += "<tr>";
    for (const auto& v : row)
      out += "<td>" + fmt::format(fmt::runtime(fmt_spec), v.get<double>() * scale) + "</td>";
    out += "</tr>";
  }
  return out + "</table>";
}

}  // namespace

std::string RenderReportHtml(const json& c) {
  const double rad2_to_arcsec2 = std::pow(180.0 * 3600.0 / 3.14159265358979323846, 2);
  // Fig. 1b: the increments' axes in VF (x–y of the unit axis, sign as the bundle's), coloured by bundle.
  std::vector<Series> axes;
  const json& bundles = c["condition"]["bundles"];
  for (size_t b = 0; b < bundles.size(); ++b)
    axes.push_back({fmt::format("bundle {} ({} incr.)", b + 1, bundles[b]["increments"].get<int>()),
                    kColours[b % 6],
                    {},
                    {},
                    true,
                    {}});
  Series small{"below φ_min", "#aaa", {}, {}, true, {}};
  const double phi_min_rad = 0.5 * 3.14159265358979323846 / 180.0;
  if (c.contains("artefacts")) {
    for (const auto& inc : c["artefacts"]["increments"]) {
      const json& e = inc["axis_vf"];
      int best = -1;
      double best_dot = 0.0;
      for (size_t b = 0; b < bundles.size(); ++b) {
        const double d = std::abs(Dot(e, bundles[b]["axis_vf"]));
        if (d > best_dot) best_dot = d, best = static_cast<int>(b);
      }
      const double sign = best >= 0 && Dot(e, bundles[static_cast<size_t>(best)]["axis_vf"]) < 0 ? -1.0 : 1.0;
      Series& s = (inc["phi_avu_rad"].get<double>() < phi_min_rad || best < 0)
                      ? small
                      : axes[static_cast<size_t>(best)];
      s.x.push_back(sign * e[0].get<double>());
      s.y.push_back(sign * e[1].get<double>());
    }
  }
  axes.push_back(small);
  // Fig. 2a: φ_avu − φ_imu with ±σ_Σ, before calibration.
  Series diff{"φ_avu − φ_imu ± σ_Σ", kColours[0], {}, {}, true, {}};
  for (const auto& p : c["validation"]["before_calibration"]) {
    diff.x.push_back(p["t_s"].get<double>() / 60.0);
    diff.y.push_back(p["phi_difference_arcsec"].get<double>());
    diff.band.push_back(p["sigma_sum_arcsec"].get<double>());
  }
  // Fig. 2b: the final residuals per MF axis.
  std::vector<Series> residuals = {{"f_x", kColours[0], {}, {}, true, {}},
                                   {"f_y", kColours[1], {}, {}, true, {}},
                                   {"f_z", kColours[2], {}, {}, true, {}}};
  int n = 0;
  for (const auto& r : c["validation"]["residuals"]) {
    for (int a = 0; a < 3; ++a) {
      residuals[static_cast<size_t>(a)].x.push_back(n);
      residuals[static_cast<size_t>(a)].y.push_back(r["f_arcsec"][a].get<double>());
    }
    ++n;
  }
  // Fig. 3: dead-reckoning differences with ±3σ bands, one figure per MF axis.
  std::string fig3;
  const char* axis_names[3] = {"x", "y", "z"};
  for (int a = 0; a < 3; ++a) {
    Series dr{fmt::format("θ_diff,{} ± 3σ", axis_names[a]), kColours[a], {}, {}, false, {}};
    for (const auto& p : c["validation"]["dead_reckoning"]) {
      dr.x.push_back(p["t_s"].get<double>() / 60.0);
      dr.y.push_back(p["theta_difference_arcsec"][a].get<double>());
      dr.band.push_back(3.0 * p["sigma_arcsec"][a].get<double>());
    }
    fig3 +=
        Plot(fmt::format("fig3{}", axis_names[a]),
             fmt::format("Fig. 3{}: dead reckoning, MF {} (inside ±3σ: {:.0f} %)", "abc"[a], axis_names[a],
                         100.0 * c["validation"]["dead_reckoning_fraction_inside_3sigma"][a].get<double>()),
             "time, min", "arcsec", {dr});
  }

  const json& beta = c["beta_deg"];
  const json& sigma = c["sigma_beta_arcsec"];
  std::string html =
      "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>astrocal calibration " +
      Escape(c.value("serial", "")) +
      "</title><style>"
      "body{font-family:sans-serif;margin:24px;color:#222}h1{font-size:22px}h2{font-size:17px;margin-top:"
      "28px}"
      "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
      "table.m td{font-family:monospace}.title{font-size:14px;font-weight:bold}.tick{font-size:11px}"
      ".label{font-size:12px}.figure{display:block;margin:8px 0}"
      "</style></head><body>";
  html += fmt::format("<h1>Calibration of unit {}</h1><p>estimator <b>{}</b>{}{}</p>",
                      Escape(c.value("serial", "")), Escape(c.value("estimator", "")),
                      c.contains("version") && !c["version"].is_null()
                          ? fmt::format(", version {}", c["version"].dump())
                          : "",
                      c.contains("created_utc") ? ", " + Escape(c["created_utc"].get<std::string>()) : "");
  html +=
      "<h2>β of VF relative to MF (C_vf_to_mf = Rz(ψ)·Rx(ϑ)·Ry(γ))</h2><table><tr><th>angle</th><th>β, "
      "deg</th><th>σ (estimator's P_β), arcsec</th><th>σ total (SPEC §13), arcsec</th><th>paper's β, "
      "deg</th><th>paper's σ total, arcsec</th><th>Cramér–Rao σ, arcsec</th></tr>";
  const char* names[3] = {"ψ (yaw)", "ϑ (pitch)", "γ (roll)"};
  // Keys added by issue 6 may be missing from documents stored before it.
  const auto at = [&](const json& obj, const char* key, int i) -> std::string {
    if (!obj.is_object() || !obj.contains(key) || !obj[key].is_array() ||
        obj[key].size() <= static_cast<size_t>(i))
      return "—";
    return fmt::format("{:.3f}", obj[key][static_cast<size_t>(i)].get<double>());
  };
  const json none = json::object();
  const json& paper = c.contains("paper") && c["paper"].is_object() ? c["paper"] : none;
  const json& crb = c.contains("cramer_rao") && c["cramer_rao"].is_object() ? c["cramer_rao"] : none;
  for (int i = 0; i < 3; ++i) {
    const std::string paper_beta =
        paper.contains("beta_deg")
            ? fmt::format("{:+.6f}", paper["beta_deg"][static_cast<size_t>(i)].get<double>())
            : std::string("—");
    html += fmt::format(
        "<tr><td>{}</td><td>{:+.9f}</td><td>{:.3f}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
        names[i], beta[i].get<double>(), sigma[i].get<double>(), at(c, "sigma_beta_total_arcsec", i),
        paper_beta, at(paper, "sigma_beta_total_arcsec", i), at(crb, "sigma_unknown_systematics_arcsec", i));
  }
  html += "</table>";
  if (c.contains("outliers") && c["outliers"].is_array() && !c["outliers"].empty()) {
    html += "<p>Outlying increments (left out):";
    for (const json& o : c["outliers"])
      html += fmt::format(" {}→{}", o["from_epoch"].get<int64_t>(), o["to_epoch"].get<int64_t>());
    html += "</p>";
  }
  html += "<h2>P_β (arcsec²)</h2>" + Matrix(c["P_beta_rad2"], rad2_to_arcsec2, "{:.4f}");
  html += "<h2>P_clb (arcsec², MF)</h2>" + Matrix(c["P_clb_rad2"], rad2_to_arcsec2, "{:.4f}");
  const json& cond = c["condition"];
  html += fmt::format(
      "<h2>Two-distinct-axes condition</h2><p>{} — eigenvalues of Σ HₙᵀHₙ {:.5f}, {:.5f}, {:.5f}; {} "
      "bundle(s); {} increments used, {} rejected.</p><p>{}</p>",
      cond["holds"].get<bool>() ? "holds" : "FAILS", cond["eigenvalues"][0].get<double>(),
      cond["eigenvalues"][1].get<double>(), cond["eigenvalues"][2].get<double>(), bundles.size(),
      c["increments"]["used"].get<int>(), c["increments"]["rejected"].get<int>(),
      Escape(cond["advice"].get<std::string>()));
  html += "<h2>Figures</h2>";
  html += Plot("fig1b", "Fig. 1b: increments' axes in VF (x, y of the unit axis), by bundle", "e_x", "e_y",
               axes, true);
  html +=
      Plot("fig2a", "Fig. 2a: φ_avu − φ_imu before calibration, with ±σ_Σ", "time, min", "arcsec", {diff});
  html += Plot("fig2b", "Fig. 2b: final residuals f_n per MF axis", "increment", "arcsec", residuals);
  html += fig3;
  html +=
      "<p style=\"color:#777;font-size:12px\">astrocal — SPEC §9 validation figures; paper: Giroskopiya i "
      "Navigatsiya 2024, 32(3).</p></body></html>\n";
  return html;
}

}  // namespace astrocal::cli
